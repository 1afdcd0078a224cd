"""The collision checker of a robot: ``make_checker`` fits, selects pairs, builds the planning model.

A ``CollisionChecker`` is a pytree: its arrays (the planning ``mjx.Model``'s
leaves, the world-welded geometry) are leaves, and everything static (pairs,
geom ids, the fitted primitives) is ``info``, a ``CheckerInfo`` hashed by
identity, so passing a checker to a jitted function costs nothing. The pure
functions of q that use it are in ``queries``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vrrt_jax.collision import stored_fit
from vrrt_jax.collision.distances import capsule_capsule_rows, static_rows
from vrrt_jax.collision.fitting import Primitives, fit_primitives
from vrrt_jax.collision.geometry import CollisionError
from vrrt_jax.collision.pairs import ROBOT_EXCLUDES, PairInfo, candidate_self_pairs, structural_pairs
from vrrt_jax.collision.spec import contact_rows, geom_kinds, planning_spec, static_geometry
from vrrt_jax.kinematics import Kinematics, kinematics_of_model
from vrrt_jax.robots import Robot, get_robot
from vrrt_jax.robots.robot import joint_qpos_addresses
from vrrt_jax.scene import obstacle_geom_ids

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from mujoco import mjx

BACKENDS = ("mjx", "jax")


@dataclasses.dataclass(frozen=True, eq=False)
class CheckerInfo:
    """The static part of a ``CollisionChecker`` (hashed and compared by
    identity, so that passing a checker to a jitted function costs nothing).

    Attributes:
      robot: robot name.
      backend: "mjx" (default) or "jax".
      margin: distances are exact up to this (m) and clamped at it.
      padding: padding of the spheres (obstacle pairs), m.
      self_padding: padding of capsules and world-welded polytopes, m.
      qpos_adr: [d] qpos addresses of the planning joints.
      obstacle_geoms: [n_slots] planning-model geom ids of the box slots.
      rows: a ``PairInfo`` per row of ``pair_distances``.
      self_pairs: body pairs checked for self-collision (robot-model ids).
      excluded_pairs: (body1, body2, reason, fraction) for pairs C MuJoCo
        would check but this checker does not: "adjacent" (parent and child,
        one welded to the world), "structural" / "structural (default pose)"
        (padded primitives touching in ``fraction`` of random configurations,
        or at the start / zero pose) and "user".
      primitives: the fitted Primitives.
      capsule_pairs: planning geom id pairs of the checked capsule-capsule pairs.
      capsule_static_pairs: (capsule planning geom, static index) pairs.
      sphere_geoms: planning geom ids of the spheres.
      static_geoms: robot-model geom ids of the world-welded geoms (static index order).
      model_treedef: pytree structure of the planning ``mjx.Model``.
      mj_model: the planning ``mujoco.MjModel``.
      max_pairs: MJX's ``max_geom_pairs`` (None: every pair is computed).
      culled: the pair groups ("self", "obstacle") MJX's broadphase culls;
        their rows hold the pairs it picked (ids -1) and one more row each
        bounds all the pairs it skipped (the farthest bounding-sphere distance
        among the pairs it computed).
    """

    robot: str
    backend: str
    margin: float
    padding: float
    self_padding: float
    qpos_adr: tuple[int, ...]
    obstacle_geoms: tuple[int, ...]
    rows: tuple[PairInfo, ...]
    self_pairs: tuple[tuple[int, int], ...]
    excluded_pairs: tuple[tuple[int, int, str, float], ...]
    primitives: Primitives
    capsule_pairs: tuple[tuple[int, int], ...]
    capsule_static_pairs: tuple[tuple[int, int], ...]
    sphere_geoms: tuple[int, ...]
    static_geoms: tuple[int, ...]
    model_treedef: object
    mj_model: mujoco.MjModel
    max_pairs: int | None = None
    culled: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class CollisionChecker:
    """A robot's collision checker: a pytree of arrays plus static ``info``.

    Attributes (arrays):
      model_leaves: leaves of the planning ``mjx.Model`` (``checker.model``):
        capsules and spheres of the moving bodies, box slots on a mocap body.
      kinematics: the planning model's kinematic tree (``kinematics.Kinematics``;
        its ``qpos0`` holds the joints that are not planned).
      sphere_grow: [ngeom, 3] 1 in the radius column of spheres (the MJX path
        grows them by ``margin``).
      static_hulls: world-frame hulls of the world-welded geoms, concatenated:
        (binned facet normals [F,3], support along them [F] m, geom index [F],
        vertices [V,3] m, geom index [V]).
      static_plane_normals, static_plane_offsets: their padded outer
        polytopes ([S,K,3], [S,K] m; inside where n.x + b <= 0).
      info: a ``CheckerInfo``: everything static (``checker.info.rows``,
        ``checker.info.margin``, ...).
    """

    model_leaves: tuple
    kinematics: Kinematics
    sphere_grow: jax.Array
    static_hulls: tuple
    static_plane_normals: jax.Array
    static_plane_offsets: jax.Array
    info: CheckerInfo

    @property
    def model(self) -> mjx.Model:
        """The planning ``mjx.Model``."""
        return jax.tree_util.tree_unflatten(self.info.model_treedef, self.model_leaves)

    @property
    def n_slots(self) -> int:
        return len(self.info.obstacle_geoms)

    @property
    def dof(self) -> int:
        return len(self.info.qpos_adr)

    def describe(self) -> str:
        """A human-readable summary of primitives and pairs."""
        info = self.info
        p = info.primitives
        names = p.body_names
        kinds = [r.kind for r in info.rows]
        lines = [
            f"{info.robot}: {len(p.capsules)} capsules, {len(p.spheres)} spheres on moving bodies; "
            f"{len(info.static_geoms)} world-welded geoms (padding {p.padding * 1000:.1f} mm, self "
            f"{p.self_padding * 1000:.1f} mm per side); backend {info.backend}, margin {info.margin} m, "
            f"{self.n_slots} box slots",
            "  rows: " + ", ".join(f"{k} {kinds.count(k)}" for k in ("self", "obstacle", "static", "static_obstacle")),
            f"  self-collision body pairs checked: {len(info.self_pairs)}",
        ]
        for b1, b2, why, frac in info.excluded_pairs:
            extra = f" (touching in {frac:.0%} of random configurations)" if why.startswith("structural") else ""
            lines.append(f"  not checked: {names[b1]} - {names[b2]}: {why}{extra}")
        return "\n".join(lines)


jax.tree_util.register_dataclass(
    CollisionChecker,
    data_fields=[
        "model_leaves", "kinematics", "sphere_grow", "static_hulls", "static_plane_normals", "static_plane_offsets",
    ],
    meta_fields=["info"],
)


def make_checker(
    robot: Robot | str,
    n_slots: int = 10,
    padding: float = 0.005,
    *,
    margin: float = 0.05,
    backend: str = "mjx",
    structural_threshold: float = 0.9,
    structural_samples: int = 1000,
    seed: int = 0,
    exclude_pairs: Sequence[tuple[str, str]] | None = None,
    max_pairs: int | None = 64,
    **fit_kwargs,
) -> CollisionChecker:
    """Fit primitives and build the planning model and checker of ``robot``
    (cached per arguments).

    Args:
      robot: a Robot or a registered name.
      n_slots: number of obstacle box slots (static: every scene with up to
        this many boxes shares one compiled checker).
      padding: safety padding of all primitives (m).
      margin: distances are exact up to ``margin`` (m) and clamped there.
      backend: "mjx" (MJX collision for capsule-capsule and sphere-box) or
        "jax" (the same primitives and pairs with hand-written distances).
        MJX kinematics either way; world-welded geoms are checked by hand.
      structural_threshold: self pairs whose primitives touch in at least this
        fraction of ``structural_samples`` random configurations, or at the
        start pose, are not checked (``excluded_pairs`` lists them).
      seed: seed of those samples.
      exclude_pairs: further body pairs (names) not to check for
        self-collision, as an SRDF's disable_collisions would ("user").
        None: ``ROBOT_EXCLUDES[robot.name]`` (convex-hull artifacts), if any.
      max_pairs: MJX backend: per collision function (capsule-capsule,
        sphere-box) compute only this many pairs, those with the nearest
        bounding spheres (MJX's ``max_geom_pairs`` broadphase), and bound the
        rest by the next nearest one (conservative; exact unless more than
        ``max_pairs`` pairs of a group are within the margin). None: all.
      **fit_kwargs: passed to ``fit_primitives`` (e.g. ``self_padding``).
    Raises:
      CollisionError: bad arguments, or the robot has no collision geoms.
    """
    robot = get_robot(robot) if isinstance(robot, str) else robot
    if exclude_pairs is None:
        exclude_pairs = ROBOT_EXCLUDES.get(robot.name, ())
    exclude_pairs = tuple(tuple(p) for p in exclude_pairs)
    for p in exclude_pairs:
        for name in p:
            if mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, name) < 0:
                raise CollisionError(f"exclude_pairs: {robot.name} has no body {name!r}")
    if backend not in BACKENDS:
        raise CollisionError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if isinstance(n_slots, bool) or int(n_slots) != n_slots or n_slots < 0:
        raise CollisionError(f"n_slots must be an integer >= 0, got {n_slots!r}")
    if not (margin > 0 and math.isfinite(margin)):
        raise CollisionError(f"margin must be a positive number, got {margin!r}")
    if not (padding >= 0 and math.isfinite(padding)):
        raise CollisionError(f"padding must be a number >= 0, got {padding!r}")
    key = (robot.name, robot.source, robot.joint_names, int(n_slots), float(padding), float(margin), backend,
           float(structural_threshold), int(structural_samples), int(seed), exclude_pairs, max_pairs,
           tuple(sorted(fit_kwargs.items())))
    if max_pairs is not None and int(max_pairs) < 1:
        raise CollisionError(f"max_pairs must be >= 1 or None, got {max_pairs!r}")
    if key not in _CHECKER_CACHE:
        _CHECKER_CACHE[key] = _make_checker(robot, int(n_slots), float(padding), float(margin), backend,
                                            float(structural_threshold), int(structural_samples), int(seed),
                                            exclude_pairs, None if max_pairs is None else int(max_pairs), fit_kwargs)
    return _CHECKER_CACHE[key]


_CHECKER_CACHE: dict = {}


def _make_checker(robot, n_slots, padding, margin, backend, structural_threshold, structural_samples, seed,
                  exclude_pairs, max_pairs, fit_kwargs):
    stored_key = None
    if stored_fit.folder() is not None:
        stored_key = stored_fit.fit_key(robot, dict(padding=padding, margin=margin, threshold=structural_threshold,
                                                    samples=structural_samples, seed=seed, exclude=exclude_pairs,
                                                    fit=sorted(fit_kwargs.items())))
    stored = None if stored_key is None else stored_fit.load(stored_key)
    prims = fit_primitives(robot, padding, **fit_kwargs) if stored is None else stored[0]
    candidates, adjacent = candidate_self_pairs(robot.model)
    excluded = [(b1, b2, "adjacent", float("nan")) for b1, b2 in adjacent]
    bid = lambda n: mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, n)
    user = {tuple(sorted((bid(a), bid(b)))) for a, b in exclude_pairs}
    excluded += [(b1, b2, "user", float("nan")) for b1, b2 in sorted(user & set(candidates))]
    candidates = [p for p in candidates if p not in user]
    # First with every candidate pair, to find the structural ones (a cheap
    # jax-backend pass), then the checker itself.
    if stored is None:
        pre = _build(robot, prims, 0, margin, "jax", candidates, excluded, None)
        structural = structural_pairs(robot, pre.info.rows, lambda qs: _self_rows_host(pre, robot, qs),
                                      structural_samples, structural_threshold, seed)
        if stored_key is not None:
            stored_fit.store(stored_key, prims, structural)
    else:
        structural = stored[1]
    checked = sorted(set(candidates) - {(b1, b2) for b1, b2, _, _ in structural})
    return _build(robot, prims, n_slots, margin, backend, checked, excluded + structural, max_pairs)


def _build(robot, prims, n_slots, margin, backend, checked, excluded, max_pairs) -> CollisionChecker:
    original = robot.model
    # Every other robot body pair (C MuJoCo's filters, <exclude>, bits) is
    # excluded explicitly: MJX then runs exactly the checked moving pairs.
    robot_bodies = sorted(set(prims.static_bodies) | set(prims.moving_bodies))
    others = sorted(set(itertools.combinations(robot_bodies, 2)) - set(checked))
    max_pairs = max_pairs if backend == "mjx" else None
    mj = planning_spec(robot, prims, n_slots, margin, exclude=others, max_geom_pairs=max_pairs).compile()
    try:
        m = mjx.put_model(mj, device=jax.local_devices()[0])
    except Exception as e:  # pragma: no cover - depends on MJX's support
        raise CollisionError(f"MJX rejected the planning model of {robot.name}: {e}") from e
    kinds = geom_kinds(mj)
    obstacle_geoms = tuple(int(g) for g in obstacle_geom_ids(mj))
    slot_of = {g: i for i, g in enumerate(obstacle_geoms)}
    bod = lambda g: -1 - slot_of[g] if g in slot_of else int(mj.geom_bodyid[g])
    spheres = tuple(g for g in range(mj.ngeom) if kinds.get(g) == "sphere")
    capsules = tuple(g for g in range(mj.ngeom) if kinds.get(g) == "capsule")
    static = static_geometry(original, prims)
    checked_set = {tuple(p) for p in checked}
    pair = lambda b1, b2: (min(b1, b2), max(b1, b2))
    capsule_pairs = tuple((a, b) for a, b in itertools.combinations(capsules, 2) if pair(bod(a), bod(b)) in checked_set)
    capsule_static_pairs = tuple(
        (a, s) for a in capsules for s, sb in enumerate(static["bodies"]) if pair(bod(a), sb) in checked_set
    )
    rows = []
    culled = {"self": max_pairs is not None and len(capsule_pairs) > max_pairs,
              "obstacle": max_pairs is not None and len(spheres) * n_slots > max_pairs}
    if backend == "mjx" and mj.ngeom:
        pair_kind = {frozenset({"capsule"}): "self", frozenset({"sphere", "obstacle"}): "obstacle"}
        for g1, g2 in contact_rows(m):
            g1, g2 = int(g1), int(g2)
            kind = pair_kind.get(frozenset({kinds.get(g1), kinds.get(g2)}))
            if kind is None:
                raise CollisionError(f"internal: unexpected pair {kinds.get(g1)}-{kinds.get(g2)} in the planning model")
            # Rows of a culled group hold whichever pairs MJX's broadphase picks.
            rows.append(PairInfo(kind, -1000, -1000, -1, -1) if culled[kind] else PairInfo(kind, bod(g1), bod(g2), g1, g2))
        want = {"self": len(capsule_pairs), "obstacle": len(spheres) * n_slots}
        for kind in ("self", "obstacle"):
            got = sum(r.kind == kind for r in rows)
            if got != (min(want[kind], max_pairs) if culled[kind] else want[kind]):
                raise CollisionError("internal: the pairs MJX checks differ from the intended ones")
        if not culled["self"] and sorted((r.geom1, r.geom2) for r in rows if r.kind == "self") != sorted(capsule_pairs):
            raise CollisionError("internal: the self pairs MJX checks differ from the intended ones")
        # One row per culled group: a lower bound on every pair MJX skipped
        # (the farthest bounding-sphere distance among those it computed).
        rows += [PairInfo(kind, -1000, -1000, -1, -1) for kind in ("self", "obstacle") if culled[kind]]
    elif backend == "jax":
        rows += [PairInfo("self", bod(a), bod(b), a, b) for a, b in capsule_pairs]
        rows += [PairInfo("obstacle", bod(a), bod(o), a, o) for a in spheres for o in obstacle_geoms]
    sg, sb = static["geoms"], static["bodies"]
    rows += [PairInfo("static", bod(a), sb[s], a, sg[s]) for a, s in capsule_static_pairs]
    rows += [PairInfo("static_obstacle", sb[s], bod(o), sg[s], o) for s in range(len(sg)) for o in obstacle_geoms]
    grow = np.zeros((mj.ngeom, 3))
    grow[list(spheres), 0] = 1.0
    f32 = lambda x: jnp.asarray(x, dtype=jnp.float32)
    info = CheckerInfo(
        robot=robot.name,
        backend=backend,
        margin=margin,
        padding=prims.padding,
        self_padding=prims.self_padding,
        qpos_adr=tuple(int(a) for a in joint_qpos_addresses(mj, robot.joint_names)),
        obstacle_geoms=obstacle_geoms,
        rows=tuple(rows),
        self_pairs=tuple(sorted(checked_set)),
        excluded_pairs=tuple((int(a), int(b), w, float(f)) for a, b, w, f in excluded),
        primitives=prims,
        capsule_pairs=capsule_pairs,
        capsule_static_pairs=capsule_static_pairs,
        sphere_geoms=spheres,
        static_geoms=sg,
        model_treedef=jax.tree_util.tree_structure(m),
        mj_model=mj,
        max_pairs=max_pairs,
        culled=tuple(k for k in ("self", "obstacle") if culled[k] and backend == "mjx"),
    )
    return CollisionChecker(
        model_leaves=tuple(jax.tree_util.tree_leaves(m)),
        kinematics=kinematics_of_model(mj, robot.joint_names),
        sphere_grow=f32(grow),
        static_hulls=static["hulls"],
        static_plane_normals=f32(static["plane_normals"]),
        static_plane_offsets=f32(static["plane_offsets"]),
        info=info,
    )


def _self_rows_host(checker: CollisionChecker, robot: Robot, qs: np.ndarray) -> np.ndarray:
    """[N, rows] the self-collision rows (capsule-capsule, then capsule -
    world-welded) at configurations ``qs`` [N, d]: posed with C MuJoCo on the
    planning model (same geom ids) and evaluated eagerly with the same
    formulas, so nothing is compiled."""
    mj = checker.info.mj_model
    data = mujoco.MjData(mj)
    adr = joint_qpos_addresses(mj, robot.joint_names)
    xpos = np.zeros((len(qs), mj.ngeom, 3), dtype=np.float32)
    xmat = np.zeros((len(qs), mj.ngeom, 3, 3), dtype=np.float32)
    for i, q in enumerate(qs):
        data.qpos[:] = mj.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(mj, data)
        xpos[i], xmat[i] = data.geom_xpos, data.geom_xmat.reshape(-1, 3, 3)
    size = np.asarray(mj.geom_size, dtype=np.float32)
    with jax.default_device(jax.local_devices(backend="cpu")[0]):
        cc = capsule_capsule_rows(checker.info.capsule_pairs, xpos, xmat, size)
        st = static_rows(checker.info.capsule_static_pairs, checker.static_plane_normals, checker.static_plane_offsets,
                         xpos, xmat, size)
    return np.concatenate([np.asarray(cc), np.asarray(st)], axis=1)
