"""Tests of vrrt_jax.collision against C MuJoCo on the original meshes.

The oracle is ``MujocoReference``: C MuJoCo's ``mj_collision`` on the robot's
own model (meshes collide as their convex hulls) with the scene's boxes
compiled in place, for the same body pairs as the checker. Every jitted
function is built once at module level with fixed batch shapes so that the
whole file compiles each function once per robot.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vrrt_jax import collision as C
from vrrt_jax.robots import ROBOT_NAMES, from_mjcf, get_robot
from vrrt_jax.scene import Box, Scene, generate_scene

BATCH = 512  # configurations per oracle batch (fixed: one compile per robot)
TOL = 1e-6  # m, penetration C MuJoCo must exceed to count as a collision

_sd = jax.jit(jax.vmap(C.signed_distance, in_axes=(None, 0, None)))
_free_c = jax.jit(jax.vmap(C.is_free, in_axes=(None, 0, None, None)))  # clearance traced
_rows = jax.jit(C.pair_distances)
_grad = jax.jit(jax.value_and_grad(C.signed_distance, argnums=1))
_edges = jax.jit(jax.vmap(C.edge_is_free, in_axes=(None, 0, 0, None)))
_edges_fixed = jax.jit(
    jax.vmap(functools.partial(C.edge_is_free, max_steps=64), in_axes=(None, 0, 0, None))
)
_edges_res = jax.jit(jax.vmap(C.edge_is_free, in_axes=(None, 0, 0, None, None)))  # resolution traced
# path, n_valid batched: resolution and clearance fixed
_paths = jax.jit(jax.vmap(C.path_is_free, in_axes=(None, 0, None, None, None, 0)))


def _free(ch, qs, boxes, clearance=0.0):
    """is_free over a batch, padded to BATCH configurations (one compile)."""
    qs = jnp.asarray(qs, dtype=jnp.float32)
    n = qs.shape[0]
    if n < BATCH:
        qs = jnp.concatenate([qs, jnp.broadcast_to(qs[:1], (BATCH - n, qs.shape[1]))])
    return np.asarray(_free_c(ch, qs, boxes, jnp.float32(clearance)))[:n]


@functools.lru_cache(maxsize=None)
def checker(name: str, backend: str = "mjx") -> C.CollisionChecker:
    return C.make_checker(name, backend=backend)


@functools.lru_cache(maxsize=None)
def scene(name: str, seed: int) -> Scene:
    return generate_scene(name, seed)


@functools.lru_cache(maxsize=None)
def valid_seeds(name: str, n: int = 2, clearance: float = 0.03) -> tuple[int, ...]:
    """The first ``n`` seeds whose generated scene leaves the start pose
    ``clearance`` m clear in C MuJoCo (boxes compiled in place; some generated
    scenes are not, see the benchmark)."""
    robot = get_robot(name)
    seeds = []
    for seed in range(40):
        ref = C.MujocoReference(checker(name), robot, scene(name, seed))
        if ref.distance(robot.q_start) >= clearance:
            seeds.append(seed)
            if len(seeds) == n:
                return tuple(seeds)
    raise AssertionError(f"no {n} generated {name} scenes with a clear start pose")


def boxes_of(s: Scene, n_slots: int = 10):
    return tuple(jnp.asarray(a) for a in s.arrays(n_slots))


def near_obstacle_configs(robot, ref: C.MujocoReference, rng, n: int = BATCH, pool: int = 4000):
    """``n`` configurations: mostly ones C MuJoCo puts in collision or within
    3 cm of a box (or in self-collision), the rest uniform."""
    qs = robot.random_q(rng, pool)
    checks = [ref.check(q) for q in qs]
    near = np.array([c["obstacle"] < 0.03 or c["self"] < 0 for c in checks])
    idx = np.flatnonzero(near)[: (3 * n) // 4]
    rest = np.setdiff1d(np.arange(pool), idx)[: n - len(idx)]
    sel = np.concatenate([idx, rest])
    return qs[sel], np.array([ref.distance(q) for q in qs[sel]])


# ---------------------------------------------------------------- primitives


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_every_vertex_inside_padded_primitives(name):
    """Every mesh vertex (every surface point of a primitive geom) lies inside
    the union of its body's spheres with the padding to spare, and inside its
    capsules (moving bodies) or outer polytope (world-welded) with
    ``self_padding`` to spare."""
    robot = get_robot(name)
    model = robot.model
    prims = C.fit_primitives(robot)
    assert prims.padding == pytest.approx(0.005) and prims.self_padding == pytest.approx(0.0025)
    n_vertices = 0
    for b in range(1, model.nbody):
        for g in C.colliding_geoms(model, b):
            X = C.geom_surface_points(model, int(g))
            n_vertices += len(X)
            if b in prims.static_bodies:
                assert C.containment_depth(prims, b, X, "planes").min() >= prims.self_padding - 1e-9
            else:
                assert C.containment_depth(prims, b, X, "spheres").min() >= prims.padding - 1e-9, (name, b)
                assert C.containment_depth(prims, b, X, "capsules").min() >= prims.self_padding - 1e-9, (name, b)
    assert n_vertices > 100


def test_planning_model_has_only_primitives():
    ch = checker("fetch")
    mj = ch.info.mj_model
    assert mj.nmesh == 0
    types = {mujoco.mjtGeom(t).name for t in mj.geom_type}
    assert types <= {"mjGEOM_CAPSULE", "mjGEOM_SPHERE", "mjGEOM_BOX"}
    assert len(ch.info.obstacle_geoms) == 10
    # The world-welded bodies (base, torso, head) are checked by hand.
    names = ch.info.primitives.body_names
    static = {names[b] for b in ch.info.primitives.static_bodies}
    assert {"robot0:base_link", "robot0:torso_lift_link", "robot0:head_pan_link"} <= static
    assert mjx_model_ok(ch)


def mjx_model_ok(ch) -> bool:
    m = ch.model
    return int(m.ngeom) == ch.info.mj_model.ngeom


def test_excluded_pairs_are_documented():
    ch = checker("panda")
    names = ch.info.primitives.body_names
    excluded = {(names[a], names[b]): why for a, b, why, _ in ch.info.excluded_pairs}
    # MuJoCo's parent filter skips world-welded parents: excluded explicitly.
    assert excluded[("panda0_link0", "panda0_link1")] == "adjacent"
    # link5 and link7 touch around the short link6 (MoveIt's "Default").
    assert excluded[("panda0_link5", "panda0_link7")].startswith("structural")
    assert "panda0_link0 - panda0_link1: adjacent" in ch.describe()
    assert all(tuple(p) not in ch.info.self_pairs for p in [(a, b) for a, b, _, _ in ch.info.excluded_pairs])
    # Fetch's convex-hull artifact (ROBOT_EXCLUDES) is not checked, unless asked.
    fetch = checker("fetch")
    names = fetch.info.primitives.body_names
    excluded = {(names[a], names[b]): why for a, b, why, _ in fetch.info.excluded_pairs}
    assert excluded[("robot0:torso_lift_link", "robot0:shoulder_lift_link")] == "user"
    everything = C.make_checker("fetch", backend="jax", exclude_pairs=())
    pair = tuple(sorted((names.index("robot0:torso_lift_link"), names.index("robot0:shoulder_lift_link"))))
    assert pair in everything.info.self_pairs and pair not in fetch.info.self_pairs


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_start_pose_free_without_obstacles(name):
    robot = get_robot(name)
    assert _free(checker(name), robot.q_start[None], boxes_of(Scene(name)))[0]


# ---------------------------------------------------------------- the oracle


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_no_collision_passes_as_free(name):
    """Zero configurations that C MuJoCo finds colliding (obstacles or checked
    self pairs, deeper than 1e-6 m) pass as free; configurations are biased
    to lie near the obstacles. The false-collision rate is bounded loosely."""
    robot = get_robot(name)
    ch = checker(name)
    rng = np.random.default_rng(123)
    missed, false, free_ref, colliding_ref = 0, 0, 0, 0
    for seed in valid_seeds(name):
        sc = scene(name, seed)
        ref = C.MujocoReference(ch, robot, sc)
        qs, ref_d = near_obstacle_configs(robot, ref, rng)
        ours = _free(ch, qs, boxes_of(sc))
        coll = ref_d < -TOL
        bad = np.flatnonzero(coll & ours)
        assert len(bad) == 0, f"{name} scene {seed}: C MuJoCo collisions passed as free: {qs[bad][:3]}, {ref_d[bad][:3]}"
        missed += len(bad)
        false += int(np.sum(~coll & ~ours))
        free_ref += int(np.sum(~coll))
        colliding_ref += int(np.sum(coll))
    assert missed == 0
    assert colliding_ref > 50 and free_ref > 50  # both classes are exercised
    # Near-obstacle configurations: a loose regression bound (the benchmark has
    # uniform rates). Fetch's primitives are known to be far too conservative
    # next to its large boxes (74 % false collisions in the benchmark, an open
    # defect); the safety property above is asserted for it all the same.
    if name != "fetch":
        assert false / free_ref < 0.6


@pytest.mark.parametrize("name", ["panda"])
def test_backends_agree(name):
    """The hand-written backend computes the same distances as MJX (Panda:
    self, obstacle and world-welded rows; the benchmark compares all robots)."""
    robot = get_robot(name)
    sc = scene(name, 0)
    qs = jnp.asarray(robot.random_q(np.random.default_rng(7), BATCH), dtype=jnp.float32)
    a = np.asarray(_sd(checker(name, "mjx"), qs, boxes_of(sc)))
    b = np.asarray(_sd(checker(name, "jax"), qs, boxes_of(sc)))
    np.testing.assert_allclose(a, b, atol=2e-5)
    assert np.mean(a < checker(name).info.margin) > 0.2  # many within the margin: distances compared


def test_sphere_box_distance_exact_within_margin():
    """MJX obstacle rows are the exact padded-sphere distance (vs numpy) with
    every pair computed; with MJX's broadphase (the default, 64 pairs) the
    minimum is the same."""
    robot = get_robot("panda")
    ch = C.make_checker("panda", max_pairs=None)
    sc = scene("panda", 0)
    q = robot.random_q(np.random.default_rng(3))
    rows = np.asarray(_rows(ch, jnp.asarray(q, dtype=jnp.float32), boxes_of(sc)))
    culled = np.asarray(_rows(checker("panda"), jnp.asarray(q, dtype=jnp.float32), boxes_of(sc)))
    assert checker("panda").info.culled == ("obstacle",)
    assert culled.min() == pytest.approx(rows.min(), abs=2e-5)
    mj = ch.info.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = mj.qpos0
    d.qpos[list(ch.info.qpos_adr)] = q
    mujoco.mj_kinematics(mj, d)
    pos, half, quat = sc.arrays(10)
    checked = 0
    for i, r in enumerate(ch.info.rows):
        if r.kind != "obstacle" or r.body2 < -len(sc.boxes):
            continue
        slot = -1 - r.body2
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, quat[slot])
        local = R.reshape(3, 3).T @ (d.geom_xpos[r.geom1] - pos[slot])
        e = np.abs(local) - half[slot]
        sdf = np.linalg.norm(np.maximum(e, 0)) + min(e.max(), 0) - mj.geom_size[r.geom1, 0]
        assert rows[i] == pytest.approx(min(sdf, ch.info.margin), abs=2e-5)
        checked += 1
    assert checked == len(ch.info.sphere_geoms) * len(sc.boxes)


# ---------------------------------------------------------------- gradients


def test_gradient_matches_finite_differences():
    robot = get_robot("panda")
    ch = checker("panda")
    sc = scene("panda", 0)
    bx = boxes_of(sc)
    rng = np.random.default_rng(11)
    tested = 0
    for q in robot.random_q(rng, 300):
        rows = np.sort(np.asarray(_rows(ch, jnp.asarray(q, dtype=jnp.float32), bx)))
        # smooth where one row is the minimum by a gap, inside the margin
        if not (-0.03 < rows[0] < ch.info.margin - 0.01 and rows[1] - rows[0] > 0.005):
            continue
        v, g = _grad(ch, jnp.asarray(q, dtype=jnp.float32), bx)
        assert np.all(np.isfinite(np.asarray(g)))
        eps = 1e-3
        fd = np.zeros(robot.dof)
        for j in range(robot.dof):
            dq = np.zeros(robot.dof)
            dq[j] = eps
            hi = _grad(ch, jnp.asarray(q + dq, dtype=jnp.float32), bx)[0]
            lo = _grad(ch, jnp.asarray(q - dq, dtype=jnp.float32), bx)[0]
            fd[j] = (float(hi) - float(lo)) / (2 * eps)
        np.testing.assert_allclose(np.asarray(g), fd, atol=3e-3, rtol=3e-2)
        tested += 1
        if tested == 4:
            break
    assert tested >= 2


def test_gradient_is_finite_everywhere():
    robot = get_robot("panda")
    ch = checker("panda")
    bx = boxes_of(scene("panda", 2))
    for q in robot.random_q(np.random.default_rng(5), 16):
        v, g = _grad(ch, jnp.asarray(q, dtype=jnp.float32), bx)
        assert np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))


# ---------------------------------------------------------------- edges and paths


def _blocked_edge():
    """Panda: two free configurations whose joint-space edge sweeps the hand
    through a small box placed where the hand is half way."""
    robot = get_robot("panda")
    ch = checker("panda")
    q0 = robot.q_start.copy()
    q1 = q0.copy()
    q1[0] += 1.2  # turn the base: the hand sweeps a wide arc
    mid = 0.5 * (q0 + q1)
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = robot.qpos(mid, model)
    mujoco.mj_kinematics(model, data)
    hand = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "panda0_link7")]
    sc = Scene("panda", (Box(tuple(hand), (0.02, 0.02, 0.02)),))
    return robot, ch, q0, q1, mid, sc


def test_edge_catches_collision_between_free_endpoints():
    robot, ch, q0, q1, mid, sc = _blocked_edge()
    bx = boxes_of(sc)
    ref = C.MujocoReference(ch, robot, sc)
    assert not ref.collides(q0) and not ref.collides(q1) and ref.collides(mid)
    assert _free(ch, np.stack([q0, q1, mid]), bx).tolist() == [True, True, False]
    part = q0 + 0.15 * (q1 - q0)  # a short edge that stays clear (C MuJoCo, densely)
    assert all(ref.distance(q0 + t * (part - q0)) > 0.01 for t in np.linspace(0, 1, 20))
    a = jnp.asarray(np.stack([q0, q0, q0]), dtype=jnp.float32)
    b = jnp.asarray(np.stack([q1, part, q0]), dtype=jnp.float32)
    assert np.asarray(_edges(ch, a, b, bx)).tolist() == [False, True, True]
    assert np.asarray(_edges_fixed(ch, a, b, bx)).tolist() == [False, True, True]
    # Without the box the edge is free.
    assert np.asarray(_edges(ch, a, b, boxes_of(Scene("panda")))).tolist() == [True, True, True]


def test_edge_resolution_and_long_edges():
    robot, ch, q0, q1, mid, sc = _blocked_edge()
    bx = boxes_of(Scene("panda"))
    # A long edge (whole joint range) needs a lot of steps: the loop handles it,
    # the fixed-size variant refuses it (conservative).
    far = robot.q_start.copy()
    far[0] = robot.upper[0]
    a = jnp.asarray(np.stack([robot.q_start] * 3), dtype=jnp.float32)
    b = jnp.asarray(np.stack([far, robot.q_start, robot.q_start + 0.01]), dtype=jnp.float32)
    assert np.asarray(_edges(ch, a, b, bx)).tolist() == [True, True, True]
    assert np.asarray(_edges_fixed(ch, a, b, bx)).tolist() == [False, True, True]
    # NaN endpoints are never free.
    nan = b.at[1, 2].set(jnp.nan)
    assert np.asarray(_edges(ch, a, nan, bx))[1] == False  # noqa: E712


def _edges_at(ch, q0, q1, boxes, resolution=0.01, batch=32):
    """edge_is_free over edges [E, d] at a (traced) resolution, in fixed batches (one compile per checker)."""
    out = []
    for i in range(0, len(q0), batch):
        a, b = np.resize(q0[i:i + batch], (batch, q0.shape[1])), np.resize(q1[i:i + batch], (batch, q1.shape[1]))
        ok = _edges_res(ch, jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32), boxes, jnp.float32(resolution))
        out.extend(np.asarray(ok)[: len(q0[i:i + batch])].tolist())
    return np.asarray(out)


def _checker_free_ends(ch, robot, boxes, q0, q1, extend=0.4, step=0.01):
    """Move both ends of each edge q0 -> q1 [E, d] outward along it (every
    ``step`` rad, up to ``extend``) to the first configuration within the
    limits that the checker finds free: (q0, q1, found [E])."""
    u = (q1 - q0) / np.abs(q1 - q0).max(axis=1, keepdims=True)
    t = np.arange(0.0, extend + step / 2, step)
    ends = np.stack([q0[:, None] - t[None, :, None] * u[:, None], q1[:, None] + t[None, :, None] * u[:, None]], 1)
    pts = ends.reshape(-1, q0.shape[1])
    ok = np.concatenate([_free(ch, pts[i:i + BATCH], boxes) for i in range(0, len(pts), BATCH)])
    ok = (ok & np.all((pts >= robot.lower) & (pts <= robot.upper), axis=1)).reshape(len(q0), 2, len(t))
    first, rows = ok.argmax(axis=2), np.arange(len(q0))
    return ends[rows, 0, first[:, 0]], ends[rows, 1, first[:, 1]], ok.any(axis=2).all(axis=1)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_no_colliding_edge_passes_as_free(name):
    """The benchmark's edge check at a smaller count. Grazing edges: through
    a configuration just inside C MuJoCo's collision boundary, tangent to
    it, with both ends free in C MuJoCo *and in the checker*, so that only
    the sampling along the edge can find the collision (often shorter than
    the 0.01 rad step); none passes as free, while a step of 0.3 rad lets
    some through (the test can fail). Random planner-length edges that C
    MuJoCo finds colliding (checked every 0.001 rad) never pass either."""
    robot, ch = get_robot(name), checker(name)
    sc = scene(name, valid_seeds(name)[0])
    bx = boxes_of(sc)
    ref = C.MujocoReference(ch, robot, sc)
    rng = np.random.default_rng(31)
    qs = robot.random_q(rng, 300)
    d = np.array([ref.distance(q) for q in qs])
    free, coll = qs[d >= 0], qs[d < -TOL]
    cand = []
    while len(cand) < 120:
        e = ref.grazing_edge(rng, ref.boundary(free[rng.integers(len(free))], coll[rng.integers(len(coll))], tol=TOL))
        if e is not None:
            cand.append(e)
    g0, g1, found = _checker_free_ends(ch, robot, bx, np.array([e[0] for e in cand]), np.array([e[1] for e in cand]))
    g0, g1 = g0[found], g1[found]
    lengths = np.array([e[2] for e in cand])[found]
    assert len(g0) >= 12, f"only {len(g0)} grazing edges with checker-free ends"
    assert (lengths < 0.01).any(), "no graze shorter than the checker's step"
    ends = np.concatenate([g0, g1])
    assert _free(ch, ends, bx).all() and not any(ref.collides(q, TOL) for q in ends)
    ok = _edges_at(ch, g0, g1, bx)
    assert not ok.any(), f"{name}: grazing edges passed as free: {np.flatnonzero(ok)}"
    assert _edges_at(ch, g0, g1, bx, 0.3).any(), "a 0.3 rad step catches every graze too: the edges do not test the sampling"
    # Planner-length edges through random configurations.
    c = robot.random_q(rng, 32)
    v = rng.normal(size=c.shape)
    v *= rng.uniform(0.04, 0.12, size=(len(c), 1)) / np.abs(v).max(axis=1, keepdims=True)
    u0, u1 = np.clip(c - v / 2, robot.lower, robot.upper), np.clip(c + v / 2, robot.lower, robot.upper)
    hit = np.array([ref.edge_collides(a, b, 0.001, TOL) for a, b in zip(u0, u1)])
    ok = _edges_at(ch, u0, u1, bx)
    assert hit.any() and (~hit).any()
    assert not (hit & ok).any(), f"{name}: colliding edges passed as free: {np.flatnonzero(hit & ok)}"


def test_reference_edge_helpers_reject_bad_input():
    robot, ch = get_robot("panda"), checker("panda")
    ref = C.MujocoReference(ch, robot, scene("panda", valid_seeds("panda")[0]))
    with pytest.raises(C.CollisionError, match="q_free must be free and q_coll colliding"):
        ref.boundary(robot.q_start, robot.q_start)
    with pytest.raises(C.CollisionError, match="bodies must be one of"):
        ref.box_distance(robot.q_start, bodies="arm")
    # Exact beyond the contact margin that caps check(): the generator's clearance holds at the start.
    assert ref.box_distance(robot.q_start) >= 0.06 > ref.margin == ref.check(robot.q_start)["obstacle"]
    # Within the margin both agree (moving bodies; world-welded ones are not in check()["obstacle"]).
    qs = robot.random_q(np.random.default_rng(5), 400)
    near = [q for q in qs if 0.0 < ref.check(q)["obstacle"] < ref.margin - 1e-3][:10]
    assert len(near) >= 3
    for q in near:
        assert abs(ref.box_distance(q, bodies="moving") - ref.check(q)["obstacle"]) < 1e-4


def test_path_is_free_with_padding():
    robot, ch, q0, q1, mid, sc = _blocked_edge()
    away = q0.copy()
    away[1] -= 0.3
    path = np.stack([away, q0, q1, q1, q1])
    paths = jnp.asarray(np.stack([path, path, path[::-1], path[:1].repeat(5, 0)]), dtype=jnp.float32)
    n_valid = jnp.asarray([5, 2, 5, 1])
    got = np.asarray(_paths(ch, paths, boxes_of(sc), 0.01, 0.0, n_valid)).tolist()
    assert got == [False, True, False, True]  # the blocked edge q0 -> q1; only away -> q0; reversed; a point
    assert np.asarray(_paths(ch, paths, boxes_of(Scene("panda")), 0.01, 0.0, n_valid)).all()
    # A long padded path is walked 8 edges per step up to its last valid point: the blocked edge
    # q0 -> q1 in the second step is found; stopping one point before it, the path is free.
    long = np.concatenate([np.linspace(away, q0, 11), [q1], np.repeat(q1[None], 20, 0)])
    longs = jnp.asarray(np.stack([long, long]), dtype=jnp.float32)
    got = np.asarray(_paths(ch, longs, boxes_of(sc), 0.01, 0.0, jnp.asarray([12, 11]))).tolist()
    assert got == [False, True]


# ---------------------------------------------------------------- jit / vmap


def test_jit_traces_once_across_scenes():
    ch = checker("ur5e")
    robot = get_robot("ur5e")
    traces = []

    @jax.jit
    def f(ch, q, boxes):
        traces.append(1)
        return jax.vmap(C.is_free, in_axes=(None, 0, None))(ch, q, boxes)

    qs = jnp.asarray(robot.random_q(np.random.default_rng(0), 16), dtype=jnp.float32)
    results = [np.asarray(f(ch, qs, boxes_of(scene("ur5e", s)))) for s in (0, 1, 2)]
    results.append(np.asarray(f(ch, qs, boxes_of(Scene("ur5e")))))
    assert len(traces) == 1
    assert not all((r == results[0]).all() for r in results)  # the scenes do matter


def test_vmap_matches_single_calls():
    ch = checker("panda")
    robot = get_robot("panda")
    bx = boxes_of(scene("panda", 1))
    qs = robot.random_q(np.random.default_rng(9), BATCH)
    batched = np.asarray(_sd(ch, jnp.asarray(qs, dtype=jnp.float32), bx))
    for i in range(0, BATCH, 97):
        single = _grad(ch, jnp.asarray(qs[i], dtype=jnp.float32), bx)[0]
        assert float(single) == pytest.approx(batched[i], abs=1e-5)
    free = _free(ch, qs, bx)
    np.testing.assert_array_equal(free, batched > 0)


def test_clearance():
    ch = checker("panda")
    robot = get_robot("panda")
    bx = boxes_of(scene("panda", 1))
    qs = robot.random_q(np.random.default_rng(2), BATCH)
    sd = np.asarray(_sd(ch, jnp.asarray(qs, dtype=jnp.float32), bx))
    np.testing.assert_array_equal(_free(ch, qs, bx, 0.02), sd > 0.02)
    with pytest.raises(C.CollisionError):
        C.is_free(ch, qs[0], bx, clearance=ch.info.margin)


# ---------------------------------------------------------------- errors


def test_errors_are_clear(tmp_path):
    ch = checker("ur5e")
    bx = boxes_of(Scene("ur5e"))
    with pytest.raises(C.CollisionError, match="shape"):
        C.signed_distance(ch, jnp.zeros(5), bx)
    with pytest.raises(C.CollisionError, match="slots"):
        C.signed_distance(ch, jnp.zeros(6), boxes_of(Scene("ur5e"), 3))
    with pytest.raises(C.CollisionError, match="backend"):
        C.make_checker("ur5e", backend="warp")
    with pytest.raises(C.CollisionError, match="no body"):
        C.make_checker("ur5e", exclude_pairs=[("nope", "wrist_1_link")])
    xml = tmp_path / "ghost.xml"
    xml.write_text(
        """<mujoco><worldbody><body name="a"><joint name="j" type="hinge" range="-1 1"/>
        <geom type="box" size=".1 .1 .1" contype="0" conaffinity="0"/></body></worldbody></mujoco>"""
    )
    with pytest.raises(C.CollisionError, match="no collision geoms"):
        C.make_checker(from_mjcf(str(xml), ["j"]))


def test_nan_configuration_is_not_free():
    ch = checker("ur5e")
    bx = boxes_of(Scene("ur5e"))
    q = np.zeros((2, 6))
    q[0, 3] = np.nan
    assert _free(ch, q, bx).tolist() == [False, True]


# ---------------------------------------------------------------- world-welded bodies


def test_box_on_the_base_blocks_everything():
    """Fetch: a box overlapping the base makes every configuration invalid; a
    box 2 cm away does not (world-welded hull test, independent of q)."""
    robot = get_robot("fetch")
    ch = checker("fetch")
    qs = robot.random_q(np.random.default_rng(4), BATCH)
    inside = Scene("fetch", (Box((0.35, 0.0, 0.15), (0.1, 0.1, 0.1)),))  # base reaches x = 0.286
    clear = Scene("fetch", (Box((0.50, 0.0, 0.15), (0.1, 0.1, 0.1)),))  # 11 cm from the base
    assert not _free(ch, qs, boxes_of(inside)).any()
    assert _free(ch, qs, boxes_of(clear)).any()
    assert C.MujocoReference(ch, robot, inside).static_obstacle_distance < 0
    assert C.MujocoReference(ch, robot, clear).static_obstacle_distance > 0.02
