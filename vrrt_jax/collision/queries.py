"""Pure functions of q on a checker: pose, pair distances, signed distance, node, edge and path checks.

All jit- and vmap-able, MJX style ``fn(checker, q, boxes)``; the obstacle boxes are traced arrays
``(pos [n,3], half_sizes [n,3], quat [n,4])`` as ``Scene.arrays(n_slots)`` returns them, so one
compiled function serves every scene with the same slot count. Batched versions are
``jax.vmap(fn, in_axes=(None, 0, None))``.

Distances. MJX's sphere-box reports penetration only (a separated pair comes
back as 1.0); spheres are therefore grown by ``margin`` before
``mjx.collision`` and ``margin`` is added back, which gives the exact signed
distance of the padded spheres below ``margin``. Every row is clamped at
``margin``. MJX's own broadphase (``max_geom_pairs``, default 64 pairs per
collision function, the nearest by bounding sphere) keeps the sphere-box
work small; the pairs it skips are bounded by the farthest one it computed
(an extra row), so the result stays conservative. ``backend="jax"`` computes
every row for the same primitives with hand-written formulas
(``distances``; a cross-check of MJX, and faster on a CPU: ``benchmarks/BENCHMARKS.md``, section 12).

The world-welded test against boxes uses the hull's facet normals (binned to
3 degrees, with the exact support along each) and the box axes, not the
edge-edge axes: conservative, and exact but for edge-edge near contacts.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.collision.checker import CollisionChecker
from vrrt_jax.collision.distances import box_sdf, capsule_capsule_rows, normalize_quat, safe_norm, static_rows
from vrrt_jax.collision.geometry import CollisionError
from vrrt_jax.collision.spec import mjx_contact
from vrrt_jax.kinematics import forward_kinematics, full_qpos, quat_to_mat

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from mujoco import mjx


def _boxes(checker: CollisionChecker, boxes):
    pos, half, quat = (jnp.asarray(x, dtype=jnp.float32) for x in boxes)
    n = checker.n_slots
    if pos.shape != (n, 3) or half.shape != (n, 3) or quat.shape != (n, 4):
        raise CollisionError(
            f"boxes must be (pos [{n},3], half_sizes [{n},3], quat [{n},4]) for {n} slots "
            f"(Scene.arrays({n})), got shapes {pos.shape}, {half.shape}, {quat.shape}"
        )
    return pos, jnp.maximum(half, 1e-6), normalize_quat(quat)


def with_boxes(checker: CollisionChecker, boxes) -> mjx.Model:
    """The planning model with the obstacle boxes written into its slots.

    Args:
      boxes: (pos [n,3] m, half_sizes [n,3] m, quat [n,4] w,x,y,z), n = n_slots
        (``Scene.arrays(n_slots)``).
    """
    pos, half, quat = _boxes(checker, boxes)
    m = checker.model
    if checker.n_slots == 0:
        return m
    ids = np.asarray(checker.info.obstacle_geoms)
    return m.replace(
        geom_pos=m.geom_pos.at[ids].set(pos),
        geom_size=m.geom_size.at[ids].set(half),
        geom_quat=m.geom_quat.at[ids].set(quat),
        geom_rbound=m.geom_rbound.at[ids].set(safe_norm(half)),
    )


def forward(checker: CollisionChecker, q: jax.Array, boxes) -> tuple[mjx.Model, mjx.Data]:
    """The planning model posed at ``q`` [d] with ``boxes``, for MJX's collision functions.

    Body poses come from ``kinematics.forward_kinematics`` and each geom's
    pose from its body's, as MuJoCo composes them (``mjx.kinematics`` would
    compute the same, at several times the cost to trace and compile).
    Returns the model with the boxes written in and the posed data
    (``xpos``, ``xquat``, ``xmat``, ``geom_xpos`` [ngeom,3], ``geom_xmat``
    [ngeom,3,3], world frame, m).
    """
    q = jnp.asarray(q, dtype=jnp.float32)
    if q.shape != (checker.dof,):
        raise CollisionError(f"q must have shape ({checker.dof},) for {checker.info.robot}, got {q.shape}")
    m = with_boxes(checker, boxes)
    poses = forward_kinematics(checker.kinematics, q)
    body = np.asarray(checker.info.mj_model.geom_bodyid)
    rot = poses.rot[body]
    highest = jax.lax.Precision.HIGHEST  # not TF32 on GPUs: about a millimetre at a metre's reach
    geom_xpos = poses.pos[body] + jnp.einsum("gij,gj->gi", rot, m.geom_pos, precision=highest)
    geom_xmat = jnp.einsum("gij,gjk->gik", rot, quat_to_mat(m.geom_quat), precision=highest)
    d = mjx.make_data(m, device=jax.local_devices()[0]).replace(
        qpos=full_qpos(checker.kinematics, q), xpos=poses.pos, xquat=poses.quat, xmat=poses.rot, geom_xpos=geom_xpos,
        geom_xmat=geom_xmat)
    return m, d


def _rows_mjx(checker: CollisionChecker, m: mjx.Model, d: mjx.Data) -> jax.Array:
    """MJX collision rows (capsule-capsule, sphere-box).

    Spheres are grown by the margin first: MJX's sphere-box reports
    penetration only, so the grown sphere's depth gives the true sphere's
    distance below the margin. With ``max_pairs``, MJX's broadphase computes
    only the ``max_pairs`` pairs of a group with the nearest bounding spheres
    (distance |p1 - p2| - rbound1 - rbound2); every skipped pair is at least
    as far as the farthest computed one, which is appended as a bound row."""
    if not checker.info.mj_model.ngeom:
        return jnp.zeros((0,))
    grow = checker.info.margin * checker.sphere_grow
    grown = m.replace(geom_size=m.geom_size + grow, geom_rbound=m.geom_rbound + grow[:, 0])
    contact = mjx_contact(mjx.collision(grown, d))
    kind = np.array([r.kind for r in checker.info.rows[: contact.dist.shape[0]]])
    out = [jnp.where(kind == "obstacle", contact.dist + checker.info.margin, contact.dist)]
    xpos, rb = d.geom_xpos, grown.geom_rbound
    for group in checker.info.culled:
        g1, g2 = contact.geom1[kind == group], contact.geom2[kind == group]
        bd = jnp.max(safe_norm(xpos[g1] - xpos[g2]) - rb[g1] - rb[g2])
        out.append((bd + (checker.info.margin if group == "obstacle" else 0.0))[None])
    return jnp.concatenate(out)


def _rows_jax(checker: CollisionChecker, m: mjx.Model, d: mjx.Data) -> jax.Array:
    """The rows MJX computes (same primitives, same pairs), hand-written:
    capsule-capsule, then sphere-box (sphere x slot)."""
    out = [capsule_capsule_rows(checker.info.capsule_pairs, d.geom_xpos, d.geom_xmat, m.geom_size)]
    if checker.info.sphere_geoms and checker.n_slots:
        s = np.asarray(checker.info.sphere_geoms)
        o = np.asarray(checker.info.obstacle_geoms)
        c, r = d.geom_xpos[s], m.geom_size[s, 0]  # [S,3], [S]
        R, p, h = d.geom_xmat[o], d.geom_xpos[o], m.geom_size[o]  # [B,3,3], [B,3], [B,3]
        local = jnp.einsum("bji,sbj->sbi", R, c[:, None, :] - p[None, :, :])
        out.append((box_sdf(local, h[None]) - r[:, None]).reshape(-1))
    return jnp.concatenate(out)


def _static_obstacle_rows(checker: CollisionChecker, boxes) -> jax.Array:
    """[S * n_slots] separation (m) of each world-welded geom hull from each
    box, minus the padding (geom-major). A separating-axis test over the
    hull's (binned) facet normals and the box's axes, without the edge-edge
    axes: a positive value is a lower bound on the distance; a non-positive
    one means overlap or, rarely, a gap only an edge-edge axis would show
    (conservative). Independent of q, so not batched under a vmap over q."""
    if not checker.info.static_geoms or not checker.n_slots:
        return jnp.zeros((0,))
    pos, half, quat = _boxes(checker, boxes)
    B = pos.shape[0]
    R = quat_to_mat(quat)  # [B, 3, 3], columns are the box axes
    Rflat = jnp.transpose(R, (1, 0, 2)).reshape(3, 3 * B)  # [3, B*3]

    def box_range(n):  # directions n [A, 3] -> box (min, max) along each: [A, B]
        c = n @ pos.T
        r = jnp.sum(jnp.abs(n @ Rflat).reshape(-1, B, 3) * half[None], axis=-1)
        return c - r, c + r

    ca = jnp.sum(pos[:, :, None] * R, axis=1)  # [B, 3] box centres on their axes
    N, H, seg_f, V, seg_v = checker.static_hulls
    S = len(checker.info.static_geoms)
    lo, _ = box_range(N)
    sep = jax.ops.segment_max(lo - H[:, None], seg_f, num_segments=S, indices_are_sorted=True)  # [S, B]
    va = (V @ Rflat).reshape(-1, B, 3)  # hull vertices on the box axes
    vmin = jax.ops.segment_min(va, seg_v, num_segments=S, indices_are_sorted=True)  # [S, B, 3]
    vmax = jax.ops.segment_max(va, seg_v, num_segments=S, indices_are_sorted=True)
    sep_b = jnp.max(jnp.maximum(vmin - (ca + half)[None], (ca - half)[None] - vmax), axis=-1)
    return (jnp.maximum(sep, sep_b) - checker.info.padding).reshape(-1)


def pair_distances(checker: CollisionChecker, q: jax.Array, boxes) -> jax.Array:
    """[n_rows] signed distance (m) of every checked pair at ``q`` [d],
    clamped at ``checker.info.margin``; ``checker.info.rows[i]`` describes row i (MJX may
    report a pair in more than one row). NaN becomes -1 (collision).

    Matrix products run at full float32 precision: GPUs default to TF32
    (about a millimetre at a metre), a fifth of the checker's padding."""
    with jax.default_matmul_precision("highest"):
        m, d = forward(checker, q, boxes)
        rows = _rows_mjx(checker, m, d) if checker.info.backend == "mjx" else _rows_jax(checker, m, d)
        static = static_rows(checker.info.capsule_static_pairs, checker.static_plane_normals,
                             checker.static_plane_offsets, d.geom_xpos, d.geom_xmat, m.geom_size)
        rows = jnp.concatenate([rows, static, _static_obstacle_rows(checker, boxes)])
    return jnp.minimum(jnp.nan_to_num(rows, nan=-1.0), checker.info.margin)


def signed_distance(checker: CollisionChecker, q: jax.Array, boxes) -> jax.Array:
    """Minimum signed distance (m) over all checked pairs at ``q`` [d].

    Negative means penetration; clamped at ``checker.info.margin``. Exact (for the
    padded primitives) for capsule-capsule and sphere-box pairs within the
    margin; differentiable in ``q`` (a subgradient at ties). World-welded
    hulls against boxes do not depend on ``q``.

    Args:
      q: [d] planning configuration (rad / m).
      boxes: (pos [n,3], half_sizes [n,3], quat [n,4]) with n = checker.n_slots.
    Returns:
      scalar float32.
    """
    rows = pair_distances(checker, q, boxes)
    if rows.shape[0] == 0:
        return jnp.asarray(checker.info.margin, dtype=jnp.float32)
    return jnp.min(rows)


def _check_clearance(checker: CollisionChecker, clearance) -> None:
    if isinstance(clearance, (int, float)) and not clearance < checker.info.margin:
        raise CollisionError(f"clearance {clearance} must be below the checker's margin {checker.info.margin}")


def is_free(checker: CollisionChecker, q: jax.Array, boxes, clearance=0.0) -> jax.Array:
    """Whether ``q`` [d] is collision-free: finite, and signed distance >
    ``clearance`` (m, below ``checker.info.margin``). Scalar bool."""
    _check_clearance(checker, clearance)
    q = jnp.asarray(q, dtype=jnp.float32)
    ok = jnp.all(jnp.isfinite(q))
    return ok & (signed_distance(checker, jnp.where(ok, q, 0.0), boxes) > clearance)


def edge_is_free(
    checker: CollisionChecker,
    q0: jax.Array,
    q1: jax.Array,
    boxes,
    resolution=0.01,
    clearance=0.0,
    *,
    chunk: int = 8,
    max_steps: int | None = None,
) -> jax.Array:
    """Whether the straight joint-space edge q0 -> q1 ([d] each) is free.

    Checks q0 + (q1 - q0) k / n for k = 0..n with n = ceil(max|q1 - q0| /
    resolution), so no joint moves more than ``resolution`` between checked
    configurations.

    Args:
      resolution: max per-joint step between checks (rad / m; traced).
      clearance: as in ``is_free``.
      chunk: configurations checked (vmapped) per step of the
        ``lax.while_loop`` that walks the edge; it stops at the first
        collision, so edges of any length run with static shapes (static).
      max_steps: if given (static), no loop: a fixed ``max_steps + 1``
        configurations are checked in one vmap, and an edge needing more
        steps is reported as not free (conservative).
    Returns:
      scalar bool.
    """
    _check_clearance(checker, clearance)
    q0 = jnp.asarray(q0, dtype=jnp.float32)
    q1 = jnp.asarray(q1, dtype=jnp.float32)
    dq = q1 - q0
    finite = jnp.all(jnp.isfinite(q0)) & jnp.all(jnp.isfinite(dq))
    q0 = jnp.where(finite, q0, 0.0)
    dq = jnp.where(finite, dq, 0.0)
    span = jnp.max(jnp.abs(dq)) if dq.size else jnp.float32(0.0)
    n = jnp.maximum(jnp.ceil(span / resolution - 1e-4), 1.0)  # float: exact for small integers
    free_at = jax.vmap(lambda a: is_free(checker, q0 + a * dq, boxes, clearance))

    if max_steps is not None:
        k = jnp.arange(int(max_steps) + 1, dtype=jnp.float32)
        return finite & (n <= max_steps) & jnp.all(free_at(jnp.minimum(k, n) / n))

    def cond(state):
        i, free = state
        return free & (i * chunk <= n)

    def body(state):
        i, free = state
        k = i * chunk + jnp.arange(chunk, dtype=jnp.float32)
        return i + 1.0, free & jnp.all(free_at(jnp.minimum(k, n) / n))

    return jax.lax.while_loop(cond, body, (jnp.float32(0.0), finite))[1]


def path_is_free(
    checker: CollisionChecker,
    path: jax.Array,
    boxes,
    resolution=0.01,
    clearance=0.0,
    n_valid=None,
    *,
    chunk: int = 8,
    edges_per_step: int = 8,
) -> jax.Array:
    """Whether a joint-space path [T, d] is free, edge by edge (``edge_is_free``).

    The edges are walked ``edges_per_step`` at a time (vmapped) in a
    ``lax.while_loop`` that ends at the last valid waypoint or the first
    collision, so a padded path (``T`` up to a tree's capacity) costs what its
    valid part does, in time and in memory.

    Args:
      path: [T, d] waypoints.
      n_valid: optional (traced) number of leading valid waypoints of a padded
        path; the rest is ignored. With one, that waypoint is checked.
      edges_per_step: edges checked together per loop step (static).
    Returns:
      scalar bool.
    """
    path = jnp.asarray(path, dtype=jnp.float32)
    T, d = path.shape
    if T == 0:
        return jnp.asarray(True)
    n_valid = jnp.clip(jnp.asarray(T if n_valid is None else n_valid, jnp.int32), 0, T)
    if T == 1:
        return (n_valid < 1) | is_free(checker, path[0], boxes, clearance)
    k = int(edges_per_step)
    n_edges = jnp.maximum(n_valid - 1, 1)  # one waypoint: its degenerate edge, a single check
    steps = -(-(T - 1) // k)
    pad = steps * k - (T - 1)
    a = jnp.concatenate([path[:-1], jnp.broadcast_to(path[:1], (pad, d))])
    b = jnp.concatenate([path[1:], jnp.broadcast_to(path[:1], (pad, d))])
    b = b.at[0].set(jnp.where(n_valid >= 2, b[0], a[0]))
    check = jax.vmap(lambda a, b: edge_is_free(checker, a, b, boxes, resolution, clearance, chunk=chunk))

    def body(state):
        i, _ = state
        start = i * k
        ea = jax.lax.dynamic_slice(a, (start, 0), (k, d))
        eb = jax.lax.dynamic_slice(b, (start, 0), (k, d))
        used = start + jnp.arange(k) < n_edges
        eb = jnp.where(used[:, None], eb, ea)  # unused slots: a single cheap check
        return i + 1, jnp.all(check(ea, eb) | ~used)

    def cond(state):
        i, free = state
        return free & (i * k < n_edges)

    _, free = jax.lax.while_loop(cond, body, (jnp.int32(0), jnp.asarray(True)))
    return (n_valid < 1) | free
