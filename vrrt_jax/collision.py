"""Collision checking for planning: fitted primitives, MJX kinematics and collision.

The robot's collision geometry (meshes, boxes, capsules; C MuJoCo collides a
mesh as its convex hull) is replaced, body by body, by primitives that contain
it. Each kind of primitive meets only what it is exact against:

* **spheres** on moving bodies against the obstacle boxes (MJX
  ``sphere_convex``, exact);
* **capsules** on moving bodies against each other (MJX ``capsule_capsule``,
  exact) and against world-welded bodies;
* world-welded bodies (a robot's base; Fetch's base, torso and head) keep
  their hulls: a padded outer polytope (the hull's support along K
  directions) against the moving capsules, and the exact hull in a
  separating-axis test against the obstacle boxes. They never move, so this is
  hand-written JAX on fixed arrays; against the boxes it does not depend on q
  (it is not batched under a vmap over q).

Why not capsules against boxes: MJX 3.17's ``capsule_convex`` misses real
penetrations (random probe: 17 of 976 penetrating capsule-box pairs reported
as separated, up to 4 cm deep, in float32 and float64 alike), while its
sphere-box and box-box agree with C MuJoCo. MJX has no cylinder-box and is far
too slow for meshes.

Containment is exact, not sampled: every geom is a convex polytope (a mesh's
hull; a primitive geom is replaced by a polytope containing it); a body's
hull is cut into convex slabs (``clip_slab``: exact vertices of the cut
polytopes) and each primitive contains every vertex of its slab, so the union
contains the geometry. Then radii are grown: spheres by ``padding`` (against
obstacles), capsules and world-welded polytopes by ``self_padding`` (default
``padding / 2``), so that every checked pair carries ``padding`` in total.

Distances. MJX's sphere-box reports penetration only (a separated pair comes
back as 1.0); spheres are therefore grown by ``margin`` before
``mjx.collision`` and ``margin`` is added back, which gives the exact signed
distance of the padded spheres below ``margin``. Every row is clamped at
``margin`` (the planning model's ``geom_margin`` is set so that each pair's
total margin equals it, for C MuJoCo users of the model). MJX's own
broadphase (``max_geom_pairs``, default 64 pairs per collision function, the
nearest by bounding sphere) keeps the sphere-box work small; the pairs it
skips are bounded by the farthest one it computed (an extra row), so the
result stays conservative. ``backend="jax"`` computes every row for the same
primitives with hand-written formulas (2-3x faster on a CPU; a cross-check of
MJX: both give the same distances).

The world-welded test against boxes uses the hull's facet normals (binned to
3 degrees, with the exact support along each) and the box axes, not the
edge-edge axes: conservative, and exact but for edge-edge near contacts.

Which pairs are checked. Robot against obstacles: every body with collision
geoms, world-welded ones included. Self-collision: the body pairs C MuJoCo
checks on the robot's own model (contype/conaffinity, ``<exclude>``, same
weld, parent-child filter) minus

* "adjacent": parent-child pairs the filter skips only because one side is
  welded to the world (Panda ``link0``-``link1``);
* "structural": pairs whose padded primitives touch in at least 90 % of
  random configurations, or at a default pose (the start pose or the zero
  pose clipped to the limits, MoveIt's "Default" rule), e.g. Panda
  ``link5``-``link7`` across the short ``link6``;
* "user": pairs passed as ``exclude_pairs``, by default ``ROBOT_EXCLUDES``
  (Fetch ``shoulder_lift``-``torso_lift``: their hulls meet in 27 % of random
  configurations, the meshes never).

``CollisionChecker.excluded_pairs`` lists them; the oracle ``MujocoReference``
checks exactly the same pairs with C MuJoCo on the original meshes.

All functions of q are pure, jit- and vmap-able, MJX style ``fn(checker, q,
boxes)``; the obstacle boxes are traced arrays ``(pos [n,3], half_sizes
[n,3], quat [n,4])`` as ``Scene.arrays(n_slots)`` returns them, so one
compiled function serves every scene with the same slot count. Batched
versions are ``jax.vmap(fn, in_axes=(None, 0, None))``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import warnings
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vrrt_jax.robots import COLLISION_GROUP, Robot, get_robot
from vrrt_jax.robots.robot import joint_qpos_addresses
from vrrt_jax.scene import Scene, add_box_slots, compile_scene, obstacle_geom_ids

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from mujoco import mjx

__all__ = [
    "BACKENDS",
    "Capsule",
    "CollisionChecker",
    "CollisionError",
    "MujocoReference",
    "PairInfo",
    "ROBOT_EXCLUDES",
    "PlaneSet",
    "Primitives",
    "Sphere",
    "containment_depth",
    "edge_is_free",
    "fit_primitives",
    "forward",
    "geom_surface_points",
    "is_free",
    "make_checker",
    "pair_distances",
    "path_is_free",
    "planning_spec",
    "signed_distance",
    "with_boxes",
]

BACKENDS = ("mjx", "jax")

# contype / conaffinity bits of the planning model. A pair collides when
# (contype1 & conaffinity2) | (contype2 & conaffinity1) is non-zero, so MJX
# runs exactly capsule-capsule (self, moving bodies) and sphere-obstacle.
_BIT_OBSTACLE = 1  # obstacles -> spheres
_BIT_CAPSULE = 2  # capsules <-> capsules
_CONTACT_BITS = {
    "capsule": (_BIT_CAPSULE, _BIT_CAPSULE),
    "sphere": (0, _BIT_OBSTACLE),
    "obstacle": (_BIT_OBSTACLE, 0),
}
_OBSTACLE_BODY = "vrrt_obstacles"

# Self pairs not checked by default, per registered robot (as an SRDF's
# disable_collisions): C MuJoCo collides meshes as convex hulls, and for these
# pairs the hulls meet although the meshes do not.
#   fetch shoulder_lift - torso_lift: the torso mesh is concave around the
#   shoulder; the hulls overlap in 27 % of random configurations while the
#   meshes stay 1.1 cm apart or more (median 3.7 cm; surface samples, trimesh),
#   and they are within 2 cm in every configuration, so any padded check
#   reports it falsely in about half of them.
ROBOT_EXCLUDES = {
    "fetch": (("robot0:shoulder_lift_link", "robot0:torso_lift_link"),),
}
_MIN_HALF_LENGTH = 1e-6  # m, capsules that are really spheres


class CollisionError(ValueError):
    """A collision checker could not be built or was called wrongly."""


# ============================================================================
# Geometry of a body (host side, numpy)


def _quat_to_mat(quat) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


@functools.lru_cache(maxsize=None)
def _unit_sphere_cover(n: int = 162) -> np.ndarray:
    """[n, 3] points whose convex hull contains the unit ball (Fibonacci
    points pushed out by the hull's inradius)."""
    from scipy.spatial import ConvexHull

    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    P = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    inradius = float(np.min(-ConvexHull(P).equations[:, 3]))
    return P / inradius


def _geom_points(model: mujoco.MjModel, g: int) -> np.ndarray:
    """Points in the body frame whose convex hull contains geom ``g`` (m)."""
    t = int(model.geom_type[g])
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        adr, num = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        local = np.asarray(model.mesh_vert[adr : adr + num], dtype=float)
    elif t == G.mjGEOM_BOX:
        local = np.array(list(itertools.product(*[(-s, s) for s in size])), dtype=float)
    elif t == G.mjGEOM_SPHERE:
        local = _unit_sphere_cover() * size[0]
    elif t == G.mjGEOM_ELLIPSOID:
        local = _unit_sphere_cover() * size[:3]
    elif t == G.mjGEOM_CAPSULE:
        ball = _unit_sphere_cover() * size[0]
        local = np.concatenate([ball + [0, 0, size[1]], ball - [0, 0, size[1]]])
    elif t == G.mjGEOM_CYLINDER:
        n = 48
        a = 2 * np.pi * np.arange(n) / n
        ring = np.stack([np.cos(a), np.sin(a)], axis=1) * size[0] / np.cos(np.pi / n)
        local = np.concatenate(
            [np.c_[ring, np.full(n, size[1])], np.c_[ring, np.full(n, -size[1])]]
        )
    else:
        raise CollisionError(
            f"geom {g} ({mujoco.mjtGeom(t).name}) on body {model.geom_bodyid[g]} cannot be fitted; "
            "robot collision geoms must be meshes, boxes, spheres, capsules, cylinders or ellipsoids"
        )
    return local @ _quat_to_mat(model.geom_quat[g]).T + model.geom_pos[g]


def colliding_geoms(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Ids of the geoms of ``body`` with non-zero contype or conaffinity."""
    start, num = model.body_geomadr[body], model.body_geomnum[body]
    if num <= 0:
        return np.zeros(0, dtype=np.int64)
    g = np.arange(start, start + num)
    return g[(model.geom_contype[g] != 0) | (model.geom_conaffinity[g] != 0)]


def geom_surface_points(model: mujoco.MjModel, g: int, n: int = 400, seed: int = 0) -> np.ndarray:
    """Points (body frame, m) that a geom's collision shape must not leave
    behind: every vertex of a mesh (C MuJoCo collides its hull, whose
    vertices these include), the 8 corners of a box, or ``n`` random points on
    the surface of a sphere, capsule, cylinder or ellipsoid."""
    rng = np.random.default_rng(seed)
    t = int(model.geom_type[g])
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if t == G.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        adr, num = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        local = np.asarray(model.mesh_vert[adr : adr + num], dtype=float)
    elif t == G.mjGEOM_BOX:
        local = np.array(list(itertools.product(*[(-s, s) for s in size])), dtype=float)
    elif t == G.mjGEOM_SPHERE:
        local = u * size[0]
    elif t == G.mjGEOM_ELLIPSOID:
        local = u * size[:3]
    elif t == G.mjGEOM_CAPSULE:
        local = u * size[0] + np.outer(rng.uniform(-1, 1, n), [0, 0, size[1]])
    elif t == G.mjGEOM_CYLINDER:
        a = rng.uniform(0, 2 * np.pi, n)
        local = np.c_[size[0] * np.cos(a), size[0] * np.sin(a), rng.uniform(-size[1], size[1], n)]
    else:
        raise CollisionError(f"geom {g}: type {mujoco.mjtGeom(t).name} is not supported")
    return local @ _quat_to_mat(model.geom_quat[g]).T + model.geom_pos[g]


def _hull_edges(P: np.ndarray) -> np.ndarray:
    """[E, 2] index pairs containing every edge of the convex hull of ``P``."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        simplices = ConvexHull(P).simplices
        e = np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])
        return np.unique(np.sort(e, axis=1), axis=0)
    except (QhullError, ValueError):
        # Flat or tiny point sets: every pair (a superset of the edges).
        i, j = np.triu_indices(len(P), k=1)
        return np.stack([i, j], axis=1)


def _hull_vertices(P: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull, QhullError

    try:
        return P[ConvexHull(P).vertices]
    except (QhullError, ValueError):
        return np.unique(P, axis=0)


def clip_slab(P: np.ndarray, u: np.ndarray, lo: float, hi: float, edges: np.ndarray | None = None) -> np.ndarray:
    """Vertices of ``hull(P) ∩ {lo <= x·u <= hi}`` (a superset of them).

    Args:
      P: [n, 3] points.
      u: [3] unit normal of the slab.
      lo, hi: slab bounds along ``u`` (m).
      edges: ``_hull_edges(P)`` if already known.
    Returns:
      [m, 3] points: those of ``P`` inside the slab and the crossings of the
      hull's edges with the two planes. Their hull is the clipped polytope.
    """
    t = P @ u
    parts = [P[(t >= lo) & (t <= hi)]]
    edges = _hull_edges(P) if edges is None else edges
    ti, tj = t[edges[:, 0]], t[edges[:, 1]]
    for plane in (lo, hi):
        cross = (ti - plane) * (tj - plane) < 0
        if np.any(cross):
            a, b = edges[cross, 0], edges[cross, 1]
            w = ((plane - t[a]) / (t[b] - t[a]))[:, None]
            parts.append(P[a] + w * (P[b] - P[a]))
    out = np.concatenate(parts)
    return _hull_vertices(out) if len(out) > 8 else out


# ============================================================================
# Primitive fitting


@dataclasses.dataclass(frozen=True)
class Capsule:
    """A capsule in a body's frame: segment p0-p1 (m), radius (m, padded)."""

    body: int
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    radius: float


@dataclasses.dataclass(frozen=True)
class Sphere:
    """A sphere in a body's frame: centre (m), radius (m, padded)."""

    body: int
    center: tuple[float, float, float]
    radius: float


@dataclasses.dataclass(frozen=True)
class PlaneSet:
    """A convex polytope {x : n_k.x + b_k <= 0} in a body's frame containing a
    world-welded geom grown by ``self_padding`` (normals [K,3] unit, offsets [K] m)."""

    body: int
    geom: int
    normals: tuple[tuple[float, float, float], ...]
    offsets: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class Primitives:
    """The fitted primitives of a robot.

    Attributes:
      robot: robot name.
      padding: padding of the spheres (m).
      self_padding: padding of the capsules and world-welded polytopes (m).
      capsules: on moving bodies, for self-collision.
      spheres: on moving bodies, against the obstacle boxes.
      planes: per world-welded collision geom, a padded outer polytope (its
        hull's support along K directions), against the moving capsules.
      geom_hulls: per collision geom of the robot model, ``(body, geom, [n,3]
        tuple)``: vertices (body frame, m) of a polytope containing the geom
        (its convex hull for a mesh); the primitives contain all of them.
      body_names: names of all bodies of the robot model.
      static_bodies: bodies welded to the world that have collision geoms.
      moving_bodies: the other bodies with collision geoms.
    """

    robot: str
    padding: float
    self_padding: float
    capsules: tuple[Capsule, ...]
    spheres: tuple[Sphere, ...]
    planes: tuple[PlaneSet, ...]
    geom_hulls: tuple[tuple[int, int, tuple[tuple[float, float, float], ...]], ...] = dataclasses.field(
        repr=False
    )
    body_names: tuple[str, ...] = ()
    static_bodies: tuple[int, ...] = ()
    moving_bodies: tuple[int, ...] = ()

    def hulls(self, body: int) -> list[np.ndarray]:
        """[n, 3] hull vertices of each collision geom of ``body`` (body frame, m)."""
        return [np.asarray(v, dtype=float) for b, _, v in self.geom_hulls if b == body]

    def summary(self) -> dict:
        """Counts per body name: {"link": {"capsules": c, "spheres": s, "planes": k}}."""
        out = {}
        for kind, items in (("capsules", self.capsules), ("spheres", self.spheres), ("planes", self.planes)):
            for p in items:
                d = out.setdefault(self.body_names[p.body], {"capsules": 0, "spheres": 0, "planes": 0})
                d[kind] += len(p.offsets) if kind == "planes" else 1
        return out


def _perp_basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def _capsule_on_line(V: np.ndarray, c: np.ndarray, u: np.ndarray, pad: float):
    """The smallest-volume capsule with its axis on the line c + t u that
    contains the points ``V``; returns (p0, p1, radius_unpadded, padded volume)."""
    t = (V - c) @ u
    rho2 = np.sum((V - c) ** 2, axis=1) - t * t
    rho2 = np.maximum(rho2, 0.0)
    rmin = math.sqrt(float(rho2.max()))
    span = float(t.max() - t.min())
    # Candidate radii between the thinnest capsule and the enclosing sphere.
    r = rmin + np.linspace(0.0, 1.0, 40) ** 2 * max(span, 1e-6)
    s = np.sqrt(np.maximum(r[:, None] ** 2 - rho2[None, :], 0.0))
    t0 = np.min(t[None, :] + s, axis=1)
    t1 = np.max(t[None, :] - s, axis=1)
    L = np.maximum(t1 - t0, 0.0)
    rp = r + pad
    vol = np.pi * rp**2 * L + 4.0 / 3.0 * np.pi * rp**3
    k = int(np.argmin(vol))
    a, b = t0[k], t1[k]
    if a > b:  # a sphere: any centre in [b, a] works
        a = b = 0.5 * (a + b)
    return c + a * u, c + b * u, float(r[k]), float(vol[k])


def _capsule_params(x, c0, basis):
    u0, e1, e2 = basis
    th, ph, a, b = x
    u = u0 + th * e1 + ph * e2
    u = u / np.linalg.norm(u)
    return c0 + a * e1 + b * e2, u


def _fit_capsule(V: np.ndarray, pad: float, refine: bool = True):
    """A small capsule containing the points ``V`` (m); returns
    (p0, p1, radius_unpadded, padded volume). Exactly contains ``V``."""
    from scipy.optimize import minimize

    V = _hull_vertices(V) if len(V) > 8 else V
    c0 = V.mean(axis=0)
    X = V - c0
    try:
        _, _, Vt = np.linalg.svd(X, full_matrices=False)
        axes = list(Vt)
    except np.linalg.LinAlgError:
        axes = list(np.eye(3))
    while len(axes) < 3:
        axes.append(np.eye(3)[len(axes)])
    fits = [_capsule_on_line(V, c0, u / np.linalg.norm(u), pad) for u in axes]
    k = int(np.argmin([f[3] for f in fits]))
    if not refine:
        return fits[k]
    u0 = axes[k] / np.linalg.norm(axes[k])
    basis = (u0, *_perp_basis(u0))

    def objective(x):
        c, u = _capsule_params(x, c0, basis)
        return _capsule_on_line(V, c, u, pad)[3]

    res = minimize(objective, np.zeros(4), method="Nelder-Mead", options={"xatol": 1e-5, "fatol": 1e-10, "maxiter": 600})
    c, u = _capsule_params(res.x, c0, basis)
    fit = _capsule_on_line(V, c, u, pad)
    return fit if fit[3] <= fits[k][3] else fits[k]


def _slab_cuts(t: np.ndarray, k: int, n_grid: int = 10):
    """Candidate cut positions for splitting the extent of ``t`` into k slabs."""
    lo, hi = float(t.min()), float(t.max())
    grid = lo + (hi - lo) * np.arange(1, n_grid) / n_grid
    return [tuple(c) for c in itertools.combinations(grid, k - 1)]


def _fit_capsules(V: np.ndarray, pad: float, max_capsules: int, split_gain: float, geom_hulls=()):
    """1..max_capsules capsules whose union contains hull(V), or the union of
    ``geom_hulls`` (the hulls of the body's geoms, which C MuJoCo collides one
    by one).

    Candidates: one capsule; the hull cut into k slabs along the single
    capsule's axis or a principal axis (each slab polytope gets a capsule);
    one capsule per geom. More capsules are used only if the summed volume
    drops by more than ``split_gain`` (a fraction) per extra capsule.
    Returns a list of (p0, p1, r_unpadded, region_vertices).
    """
    single = _fit_capsule(V, pad)
    best = [(single[0], single[1], single[2], V)]
    best_vol = single[3]
    if max_capsules <= 1:
        return best
    if 2 <= len(geom_hulls) <= max_capsules:
        fits = [_fit_capsule(h, pad) for h in geom_hulls]
        vol = sum(f[3] for f in fits)
        if vol < best_vol * (1.0 - split_gain * (len(fits) - 1)):
            best = [(f[0], f[1], f[2], h) for f, h in zip(fits, geom_hulls)]
            best_vol = vol
    c0 = V.mean(axis=0)
    axes = [np.asarray(single[1]) - np.asarray(single[0])]
    try:
        axes.extend(np.linalg.svd(V - c0, full_matrices=False)[2])
    except np.linalg.LinAlgError:
        pass
    axes = [a / np.linalg.norm(a) for a in axes if np.linalg.norm(a) > 1e-9]
    edges = _hull_edges(V)
    n_best = 1
    for k in range(2, max_capsules + 1):
        cand = None
        for u in axes:
            t = V @ u
            for cuts in _slab_cuts(t, k):
                bounds = [-np.inf, *cuts, np.inf]
                slabs = [clip_slab(V, u, bounds[i], bounds[i + 1], edges) for i in range(k)]
                if any(len(s) == 0 for s in slabs):
                    continue
                vol = sum(_fit_capsule(s, pad, refine=False)[3] for s in slabs)
                if cand is None or vol < cand[0]:
                    cand = (vol, slabs, u)
        if cand is None:
            break
        axes = [cand[2]]
        fits = [_fit_capsule(s, pad) for s in cand[1]]
        vol = sum(f[3] for f in fits)
        if vol < best_vol * (1.0 - split_gain * (k - n_best)):
            best = [(f[0], f[1], f[2], s) for f, s in zip(fits, cand[1])]
            best_vol, n_best = vol, k
        elif k > len(best):
            break
    return best


def _min_ball(V: np.ndarray):
    """A small ball containing ``V`` (exactly: radius = max distance)."""
    from scipy.optimize import minimize

    c = V.mean(axis=0)
    for i in range(300):  # Badoiu-Clarkson
        far = V[np.argmax(np.sum((V - c) ** 2, axis=1))]
        c = c + (far - c) / (i + 2)
    f = lambda x: float(np.max(np.sum((V - x) ** 2, axis=1)))
    res = minimize(f, c, method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 600})
    c = res.x if res.fun <= f(c) else c
    return c, math.sqrt(f(c))


def _spheres_for_region(V: np.ndarray, p0, p1, r: float, pad: float, spacing: float):
    """Spheres whose union contains hull(V): the region is cut into slabs
    about ``spacing * r`` thick along the capsule axis p0-p1 (exactly,
    ``clip_slab``), each slab in its minimal ball. Returns [(centre, radius + pad)].

    A flat link end makes its slab's ball reach up to about 0.7 r beyond it
    (3-4 cm on Fetch's arm). Grids of smaller balls per slab were tried: up to
    4 x 4 cells took Fetch from 48 to 289 spheres for 3-4 cm -> 2-3 cm, not
    worth it.
    """
    axis = np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float)
    L = float(np.linalg.norm(axis))
    if L < 1e-9:
        c, R = _min_ball(V)
        return [(c, R + pad)]
    u = axis / L
    t = V @ u
    lo, hi = float(t.min()), float(t.max())
    n = max(1, int(math.ceil((hi - lo) / max(spacing * r, 1e-6) - 1e-9)))
    cuts = np.linspace(lo, hi, n + 1)
    cuts[0], cuts[-1] = -np.inf, np.inf
    edges = _hull_edges(V)
    out = []
    for i in range(n):
        S = clip_slab(V, u, cuts[i], cuts[i + 1], edges)
        if len(S):
            c, R = _min_ball(S)
            out.append((c, R + pad))
    return out


def _outer_planes(V: np.ndarray, k: int, pad: float):
    """K unit directions and offsets (m) of a polytope containing hull(V)
    grown by ``pad``: the hull's support along directions chosen by farthest
    point sampling on the sphere, seeded with the normals of the largest
    facet groups (so that flat faces stay flat)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(V)
    normals = hull.equations[:, :3]
    tri = V[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    key = np.round(normals * 20.0)  # ~3 degree bins
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    group_area = np.bincount(inv, weights=area)
    group_normal = np.zeros((len(group_area), 3))
    np.add.at(group_normal, inv, normals * area[:, None])
    group_normal /= np.maximum(np.linalg.norm(group_normal, axis=1, keepdims=True), 1e-12)
    kdop = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], dtype=float)
    kdop /= np.linalg.norm(kdop, axis=1, keepdims=True)
    cand = np.concatenate([group_normal, kdop])
    order = np.argsort(-group_area)
    chosen = list(order[: min(6, len(order))])
    dist = np.full(len(cand), np.inf)
    for c in chosen:
        dist = np.minimum(dist, np.arccos(np.clip(cand @ cand[c], -1, 1)))
    while len(chosen) < min(k, len(cand)):
        c = int(np.argmax(dist))
        if dist[c] <= 1e-6:
            break
        chosen.append(c)
        dist = np.minimum(dist, np.arccos(np.clip(cand @ cand[c], -1, 1)))
    n = cand[chosen]
    return n, -(np.max(V @ n.T, axis=0) + pad)


def _body_is_static(model: mujoco.MjModel, body: int) -> bool:
    return int(model.body_weldid[body]) == 0


def fit_primitives(
    robot: Robot | str,
    padding: float = 0.005,
    *,
    self_padding: float | None = None,
    max_capsules: int = 3,
    sphere_spacing: float = 0.8,
    n_planes: int = 64,
    split_gain: float = 0.12,
) -> Primitives:
    """Fit conservative primitives to every body of ``robot`` with collision geoms.

    Args:
      robot: a Robot or a registered name.
      padding: safety padding (m) of the spheres (checked against obstacles),
        beyond exact containment of the geoms' convex hulls.
      self_padding: padding (m) of the capsules and of the world-welded
        polytopes, used only against each other: a self pair is padded by
        twice this. Default ``padding / 2`` (every pair padded by ``padding``).
      max_capsules: at most this many capsules per moving body.
      sphere_spacing: spheres cover slabs about ``sphere_spacing * r`` thick
        along a capsule of radius r (smaller: more, tighter spheres).
      n_planes: planes of each world-welded geom's outer polytope.
      split_gain: an extra capsule is used only if it cuts the summed volume
        by more than this fraction.
    Returns:
      Primitives (body frames; the same body ids as ``robot.model``).
    Raises:
      CollisionError: no body has collision geoms, or a geom type is unsupported.
    """
    robot = get_robot(robot) if isinstance(robot, str) else robot
    self_padding = 0.5 * padding if self_padding is None else self_padding
    args = (float(padding), float(self_padding), int(max_capsules), float(sphere_spacing), int(n_planes),
            float(split_gain))
    key = (robot.name, robot.source, robot.joint_names, args)
    if key not in _FIT_CACHE:
        _FIT_CACHE[key] = _fit_primitives(robot, *args)
    return _FIT_CACHE[key]


_FIT_CACHE: dict = {}


def _fit_primitives(robot, padding, self_padding, max_capsules, sphere_spacing, n_planes, split_gain) -> Primitives:
    if not (padding >= 0 and self_padding >= 0):
        raise CollisionError(f"padding and self_padding must be >= 0, got {padding}, {self_padding}")
    model = robot.model
    capsules, spheres, planes, hulls = [], [], [], []
    static, moving = [], []
    G = mujoco.mjtGeom
    for b in range(1, model.nbody):
        geoms = colliding_geoms(model, b)
        if len(geoms) == 0:
            continue
        geom_hulls = [_hull_vertices(_geom_points(model, int(g))) for g in geoms]
        V = _hull_vertices(np.concatenate(geom_hulls))
        for g, h in zip(geoms, geom_hulls):
            hulls.append((b, int(g), tuple(tuple(float(x) for x in v) for v in h)))
        if _body_is_static(model, b):
            static.append(b)
            for g, h in zip(geoms, geom_hulls):
                n, off = _outer_planes(h, n_planes, self_padding)
                planes.append(PlaneSet(b, int(g), tuple(tuple(map(float, x)) for x in n), tuple(map(float, off))))
            continue
        moving.append(b)
        types = {int(model.geom_type[g]) for g in geoms}
        if types <= {int(G.mjGEOM_CAPSULE), int(G.mjGEOM_SPHERE)}:
            # Already capsules (UR5e): use them as they are, padded.
            regions = []
            for g in geoms:
                R = _quat_to_mat(model.geom_quat[g])
                half = float(model.geom_size[g][1]) if int(model.geom_type[g]) == int(G.mjGEOM_CAPSULE) else 0.0
                p0 = model.geom_pos[g] - R[:, 2] * half
                p1 = model.geom_pos[g] + R[:, 2] * half
                regions.append((p0, p1, float(model.geom_size[g][0]), _geom_points(model, int(g))))
        else:
            regions = _fit_capsules(V, self_padding, max_capsules, split_gain, geom_hulls)
        for p0, p1, r, region in regions:
            capsules.append(Capsule(b, tuple(map(float, p0)), tuple(map(float, p1)), float(r + self_padding)))
            for c, R in _spheres_for_region(region, p0, p1, r, padding, sphere_spacing):
                spheres.append(Sphere(b, tuple(map(float, c)), float(R)))
    if not capsules and not planes:
        raise CollisionError(
            f"robot {robot.name!r} has no collision geoms on any body (all geoms have contype = conaffinity = 0)"
        )
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or f"body{i}" for i in range(model.nbody))
    return Primitives(
        robot=robot.name,
        padding=padding,
        self_padding=self_padding,
        capsules=tuple(capsules),
        spheres=tuple(spheres),
        planes=tuple(planes),
        geom_hulls=tuple(hulls),
        body_names=names,
        static_bodies=tuple(static),
        moving_bodies=tuple(moving),
    )


# ---- containment depth (host side, for tests and reports)


def _seg_dist(X: np.ndarray, p0, p1) -> np.ndarray:
    p0, p1 = np.asarray(p0), np.asarray(p1)
    d = p1 - p0
    L2 = float(d @ d)
    t = np.zeros(len(X)) if L2 < 1e-18 else np.clip((X - p0) @ d / L2, 0.0, 1.0)
    return np.linalg.norm(X - (p0 + t[:, None] * d), axis=1)


def containment_depth(prims: Primitives, body: int, X: np.ndarray, kind: str) -> np.ndarray:
    """[n] how deep the points X (body frame, m) lie inside the union of
    ``body``'s primitives of ``kind`` ("capsules", "spheres" or "planes");
    negative outside."""
    depth = np.full(len(X), -np.inf)
    for p in getattr(prims, kind):
        if p.body != body:
            continue
        if kind == "capsules":
            d = p.radius - _seg_dist(X, p.p0, p.p1)
        elif kind == "spheres":
            d = p.radius - np.linalg.norm(X - np.asarray(p.center), axis=1)
        else:
            d = -np.max(X @ np.asarray(p.normals).T + np.asarray(p.offsets), axis=1)
        depth = np.maximum(depth, d)
    return depth


# ============================================================================
# Which body pairs are checked


def _bits_match(model: mujoco.MjModel, g1: np.ndarray, g2: np.ndarray) -> bool:
    ct1, ca1 = model.geom_contype[g1][:, None], model.geom_conaffinity[g1][:, None]
    ct2, ca2 = model.geom_contype[g2][None, :], model.geom_conaffinity[g2][None, :]
    return bool(np.any((ct1 & ca2) | (ct2 & ca1)))


def candidate_self_pairs(model: mujoco.MjModel) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Body pairs (b1 < b2) C MuJoCo checks for self-collision on ``model``,
    split into (kept, adjacent).

    C MuJoCo checks a pair when both bodies have collision geoms, the pair is
    not in an ``<exclude>``, the bodies are not welded together, not parent
    and child by weld (a filter MuJoCo does not apply when one side is welded
    to the world) and some geom pair's contype/conaffinity bits match.
    "adjacent" are those of them that are parent and child bodies (so that
    the filter is extended to world-welded parents, e.g. Panda link0-link1).
    """
    excl = {int(s) for s in model.exclude_signature}
    weld, parent = model.body_weldid, model.body_parentid
    bodies = [b for b in range(1, model.nbody) if len(colliding_geoms(model, b))]
    keep, adjacent = [], []
    for b1, b2 in itertools.combinations(bodies, 2):
        if ((b1 << 16) + b2) in excl:
            continue
        w1, w2 = int(weld[b1]), int(weld[b2])
        if w1 == w2:
            continue
        if w1 != 0 and w2 != 0 and (w1 == weld[parent[w2]] or w2 == weld[parent[w1]]):
            continue
        if not _bits_match(model, colliding_geoms(model, b1), colliding_geoms(model, b2)):
            continue
        # Parent and child, directly or through geom-less bodies welded to the child.
        if parent[w2] == b1 or parent[w1] == b2 or parent[b2] == b1 or parent[b1] == b2:
            adjacent.append((b1, b2))
            continue
        keep.append((b1, b2))
    return keep, adjacent


# ============================================================================
# The planning model


def _add_obstacle_slots(spec: mujoco.MjSpec, n_slots: int) -> None:
    """Box slots ``obstacle_<i>`` on a mocap body at the origin (MJX skips
    geoms welded together, so slots on the world body would never meet the
    world-welded parts of the robot)."""
    body = spec.worldbody.add_body()
    body.name = _OBSTACLE_BODY
    body.mocap = True
    ct, ca = _CONTACT_BITS["obstacle"]
    add_box_slots(spec, n_slots, parent=body, contype=ct, conaffinity=ca, condim=1)


def _quat_z_to(v: np.ndarray) -> np.ndarray:
    """Quaternion turning +z onto the direction of ``v``."""
    n = np.linalg.norm(v)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    if n > 1e-12:
        mujoco.mju_quatZ2Vec(q, v / n)
    return q


def planning_spec(
    robot: Robot,
    prims: Primitives,
    n_slots: int,
    margin: float,
    exclude: Sequence[tuple[int, int]] = (),
    max_geom_pairs: int | None = None,
) -> mujoco.MjSpec:
    """The robot's kinematic tree with only the fitted primitives as geoms,
    ``n_slots`` obstacle box slots, and an ``<exclude>`` per body pair in
    ``exclude``. Meshes are removed. ``max_geom_pairs`` sets MJX's numeric of
    that name (its broadphase: per collision function, only the pairs with the
    nearest bounding spheres are computed).

    World-welded bodies get no geoms (they are checked by hand, see
    ``CollisionChecker``). Geom margins are set so that each pair's total
    margin is ``margin`` (spheres ``margin``, capsules ``margin / 2``), for C
    MuJoCo users of the model; MJX ignores them (see ``signed_distance``).
    """
    spec = robot.spec()
    for g in list(spec.geoms):
        spec.delete(g)
    for m in list(spec.meshes):
        spec.delete(m)
    bodies = list(spec.bodies)
    for i, b in enumerate(bodies):
        if i and not b.name:
            b.name = f"body{i}"  # as in Primitives.body_names
    if len(bodies) != len(prims.body_names) or any(b.name != n for b, n in zip(bodies[1:], prims.body_names[1:])):
        raise CollisionError("the robot's spec no longer matches its compiled model (body order or names)")
    colors = {"capsule": (0.2, 0.6, 0.9, 0.4), "sphere": (0.2, 0.9, 0.4, 0.4)}

    def add(body, kind, name, type_, size, pos, quat, gmargin):
        g = bodies[body].add_geom()
        g.name = name
        g.type = type_
        g.size = list(size) + [0.0] * (3 - len(size))
        g.pos = list(pos)
        g.quat = list(quat)
        g.contype, g.conaffinity = _CONTACT_BITS[kind]
        g.group = COLLISION_GROUP
        g.condim = 1
        g.margin = gmargin
        g.rgba = list(colors[kind])

    G = mujoco.mjtGeom
    for i, c in enumerate(prims.capsules):
        p0, p1 = np.asarray(c.p0), np.asarray(c.p1)
        half = max(0.5 * float(np.linalg.norm(p1 - p0)), _MIN_HALF_LENGTH)
        add(c.body, "capsule", f"vrrt_capsule_{i}", G.mjGEOM_CAPSULE, [c.radius, half], 0.5 * (p0 + p1), _quat_z_to(p1 - p0), 0.5 * margin)
    for i, sp in enumerate(prims.spheres):
        add(sp.body, "sphere", f"vrrt_sphere_{i}", G.mjGEOM_SPHERE, [sp.radius], sp.center, [1, 0, 0, 0], margin)
    _add_obstacle_slots(spec, n_slots)
    if max_geom_pairs is not None:
        num = spec.add_numeric()
        num.name = "max_geom_pairs"
        num.data = [float(max_geom_pairs)]
    names = prims.body_names
    for b1, b2 in exclude:
        e = spec.add_exclude()
        e.bodyname1, e.bodyname2 = names[b1], names[b2]
    return spec


def _geom_kinds(mj: mujoco.MjModel) -> dict[int, str]:
    kinds = {}
    for g in range(mj.ngeom):
        name = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        for prefix, kind in (("vrrt_capsule_", "capsule"), ("vrrt_sphere_", "sphere"), ("obstacle_", "obstacle")):
            if name.startswith(prefix):
                kinds[g] = kind
    return kinds


def _structural_pairs(robot: Robot, checker: "CollisionChecker", n_samples: int, threshold: float, seed: int):
    """Self pairs of ``checker`` whose padded primitives touch in >= ``threshold``
    of ``n_samples`` random configurations ("structural"), or at a default
    pose: the start pose or the zero pose clipped to the limits ("structural
    (default pose)", as MoveIt's setup assistant disables pairs in contact at
    the default pose)."""
    zero = np.clip(np.zeros(robot.dof), robot.lower, robot.upper)
    qs = np.concatenate([robot.q_start[None], zero[None], robot.random_q(np.random.default_rng(seed), n_samples)])
    self_rows = [i for i, r in enumerate(checker.rows) if r.kind in ("self", "static")]
    if not self_rows:
        return []
    hits = _self_rows_host(checker, robot, qs) <= 0
    pairs = {}
    for j, i in enumerate(self_rows):
        r = checker.rows[i]
        pairs.setdefault((min(r.body1, r.body2), max(r.body1, r.body2)), []).append(j)
    out = []
    for b, cols in sorted(pairs.items()):
        hit = hits[:, cols].any(axis=1)
        frac = float(hit[2:].mean()) if n_samples else 0.0
        if frac >= threshold:
            out.append((b[0], b[1], "structural", frac))
        elif hit[0] or hit[1]:
            out.append((b[0], b[1], "structural (default pose)", frac))
    return out


def _contact_rows(m: mjx.Model) -> np.ndarray:
    """[ncon, 2] the geom pair of each row of MJX's contact arrays."""
    d = mjx.make_data(m, device=jax.local_devices()[0])
    return np.asarray(jax.jit(lambda m, d: mjx.collision(m, d)._impl.contact.geom)(m, d)).reshape(-1, 2)


# ---- world-welded geometry (checked by hand)

def _pad_rows(arrays, n):
    """Stack [k_i, ...] arrays to [len, n, ...], repeating each one's rows."""
    out = np.zeros((len(arrays), n) + arrays[0].shape[1:]) if arrays else np.zeros((0, n))
    for i, a in enumerate(arrays):
        if len(a):
            out[i] = a[np.arange(n) % len(a)]
    return out


_MAX_HULL_VERTS = 256  # world-welded hulls with more vertices use an outer polytope's for the box axes
_OUTER_PLANES = 128  # ... with this many planes


def _static_geometry(model: mujoco.MjModel, prims: Primitives, normal_bin_deg: float = 3.0) -> dict:
    """World-frame geometry of the world-welded geoms (their pose does not
    depend on q).

    Returns ``hulls`` = (normals [F,3], support [F] m, geom index of each
    normal [F], vertices [V,3] m, geom index of each vertex [V]) of all geoms
    concatenated, for the obstacle test: each hull's facet normals merged
    into ``normal_bin_deg`` bins (the support along each representative
    direction is exact, so every axis stays a valid separating axis) and its
    vertices (for hulls with more than ``_MAX_HULL_VERTS``, those of an outer
    polytope of ``_OUTER_PLANES`` planes); ``plane_normals`` [S,K,3] and
    ``plane_offsets`` [S,K] of the padded outer polytopes for the capsule
    test; ``geoms`` and ``bodies`` [S] (robot-model ids)."""
    from scipy.spatial import ConvexHull

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    planes = {p.geom: p for p in prims.planes}
    hulls, pn, pb, gids, bodies = [], [], [], [], []
    scale = 1.0 / math.radians(normal_bin_deg)
    for b, g, V in prims.geom_hulls:
        if b not in prims.static_bodies:
            continue
        R, t = data.xmat[b].reshape(3, 3), data.xpos[b]
        V = np.asarray(V) @ R.T + t
        hull = ConvexHull(V, qhull_options="Qt")
        V = V[hull.vertices]
        _, inv = np.unique(np.round(hull.equations[:, :3] * scale), axis=0, return_inverse=True)
        n = np.zeros((inv.max() + 1, 3))
        np.add.at(n, inv.ravel(), hull.equations[:, :3])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        support = np.max(V @ n.T, axis=0)
        if len(V) > _MAX_HULL_VERTS:
            # The box-axis part of the test needs the extent of the hull along
            # arbitrary directions: take it from an outer polytope with fewer
            # vertices (conservative: it contains the hull).
            from scipy.spatial import HalfspaceIntersection

            on, oo = _outer_planes(V, _OUTER_PLANES, 0.0)
            W = HalfspaceIntersection(np.c_[on, oo], V.mean(axis=0)).intersections
            V = W[ConvexHull(W).vertices]
        hulls.append((n, support, V))
        P = planes[g]
        n_w = np.asarray(P.normals) @ R.T
        pn.append(n_w)
        pb.append(np.asarray(P.offsets) - n_w @ t)  # n_w.(R x + t) + b' = n.x + b
        gids.append(int(g))
        bodies.append(int(b))
    K = max([len(x) for x in pn], default=1)
    off = _pad_rows([o[:, None] for o in pb], K)
    f32 = lambda x: jnp.asarray(x, dtype=jnp.float32)
    cat = lambda i: np.concatenate([h[i] for h in hulls]) if hulls else np.zeros((0, 3) if i != 1 else (0,))
    seg = lambda i: jnp.asarray(np.concatenate([np.full(len(h[i]), k) for k, h in enumerate(hulls)]) if hulls else np.zeros(0), dtype=jnp.int32)
    return {
        "hulls": (f32(cat(0)), f32(cat(1)), seg(0), f32(cat(2)), seg(2)),
        "plane_normals": _pad_rows(pn, K),
        "plane_offsets": off[..., 0] if len(off) else np.zeros((0, K)),
        "geoms": tuple(gids),
        "bodies": tuple(bodies),
    }


# ============================================================================
# The checker


class PairInfo(NamedTuple):
    """One row of ``pair_distances``.

    kind: "self" (capsule-capsule of two moving bodies), "obstacle" (sphere -
    box slot), "static" (capsule of a moving body - outer polytope of a
    world-welded geom) or "static_obstacle" (world-welded geom hull - box
    slot). body1, body2: body ids of the robot model (box slots are
    ``-1 - slot``). geom1, geom2: planning-model geom ids; for world-welded
    geoms the robot-model geom id.
    """

    kind: str
    body1: int
    body2: int
    geom1: int
    geom2: int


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
      qpos0: [nq] the model's ``qpos0``; the planning joints are written into it.
      sphere_grow: [ngeom, 3] 1 in the radius column of spheres (the MJX path
        grows them by ``margin``).
      static_hulls: world-frame hulls of the world-welded geoms, concatenated:
        (binned facet normals [F,3], support along them [F] m, geom index [F],
        vertices [V,3] m, geom index [V]).
      static_plane_normals, static_plane_offsets: their padded outer
        polytopes ([S,K,3], [S,K] m; inside where n.x + b <= 0).
      info: a ``CheckerInfo``; its fields read as attributes of the checker
        (``checker.rows``, ``checker.margin``, ...).
    """

    model_leaves: tuple
    qpos0: jax.Array
    sphere_grow: jax.Array
    static_hulls: tuple
    static_plane_normals: jax.Array
    static_plane_offsets: jax.Array
    info: CheckerInfo

    def __getattr__(self, name):
        if name != "info" and not name.startswith("__"):
            try:
                return getattr(object.__getattribute__(self, "info"), name)
            except AttributeError:
                pass
        raise AttributeError(f"'CollisionChecker' object has no attribute {name!r}")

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
        p = self.primitives
        names = p.body_names
        kinds = [r.kind for r in self.rows]
        lines = [
            f"{self.robot}: {len(p.capsules)} capsules, {len(p.spheres)} spheres on moving bodies; "
            f"{len(self.static_geoms)} world-welded geoms (padding {p.padding * 1000:.1f} mm, self "
            f"{p.self_padding * 1000:.1f} mm per side); backend {self.backend}, margin {self.margin} m, "
            f"{self.n_slots} box slots",
            "  rows: " + ", ".join(f"{k} {kinds.count(k)}" for k in ("self", "obstacle", "static", "static_obstacle")),
            f"  self-collision body pairs checked: {len(self.self_pairs)}",
        ]
        for b1, b2, why, frac in self.excluded_pairs:
            extra = f" (touching in {frac:.0%} of random configurations)" if why.startswith("structural") else ""
            lines.append(f"  not checked: {names[b1]} - {names[b2]}: {why}{extra}")
        return "\n".join(lines)


jax.tree_util.register_dataclass(
    CollisionChecker,
    data_fields=[
        "model_leaves", "qpos0", "sphere_grow", "static_hulls", "static_plane_normals", "static_plane_offsets",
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
    prims = fit_primitives(robot, padding, **fit_kwargs)
    candidates, adjacent = candidate_self_pairs(robot.model)
    excluded = [(b1, b2, "adjacent", float("nan")) for b1, b2 in adjacent]
    bid = lambda n: mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, n)
    user = {tuple(sorted((bid(a), bid(b)))) for a, b in exclude_pairs}
    excluded += [(b1, b2, "user", float("nan")) for b1, b2 in sorted(user & set(candidates))]
    candidates = [p for p in candidates if p not in user]
    # First with every candidate pair, to find the structural ones (a cheap
    # jax-backend pass), then the checker itself.
    pre = _build(robot, prims, 0, margin, "jax", candidates, excluded, None)
    structural = _structural_pairs(robot, pre, structural_samples, structural_threshold, seed)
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
    kinds = _geom_kinds(mj)
    obstacle_geoms = tuple(int(g) for g in obstacle_geom_ids(mj))
    slot_of = {g: i for i, g in enumerate(obstacle_geoms)}
    bod = lambda g: -1 - slot_of[g] if g in slot_of else int(mj.geom_bodyid[g])
    spheres = tuple(g for g in range(mj.ngeom) if kinds.get(g) == "sphere")
    capsules = tuple(g for g in range(mj.ngeom) if kinds.get(g) == "capsule")
    static = _static_geometry(original, prims)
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
        for g1, g2 in _contact_rows(m):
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
        qpos0=f32(mj.qpos0),
        sphere_grow=f32(grow),
        static_hulls=static["hulls"],
        static_plane_normals=f32(static["plane_normals"]),
        static_plane_offsets=f32(static["plane_offsets"]),
        info=info,
    )


# ============================================================================
# Pure functions of q


def _safe_norm(x: jax.Array, axis=-1) -> jax.Array:
    """Euclidean norm with a zero (not NaN) gradient at 0."""
    sq = jnp.sum(x * x, axis=axis)
    ok = sq > 1e-24
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _normalize_quat(q: jax.Array) -> jax.Array:
    n = _safe_norm(q)
    ok = (n > 1e-12)[..., None]
    ident = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(ok, q / jnp.where(ok, n[..., None], 1.0), ident)


def _quat_mat(q: jax.Array) -> jax.Array:
    """[..., 3, 3] rotation matrices of unit quaternions [..., 4] (w, x, y, z)."""
    w, x, y, z = (q[..., i] for i in range(4))
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _boxes(checker: CollisionChecker, boxes):
    pos, half, quat = (jnp.asarray(x, dtype=jnp.float32) for x in boxes)
    n = checker.n_slots
    if pos.shape != (n, 3) or half.shape != (n, 3) or quat.shape != (n, 4):
        raise CollisionError(
            f"boxes must be (pos [{n},3], half_sizes [{n},3], quat [{n},4]) for {n} slots "
            f"(Scene.arrays({n})), got shapes {pos.shape}, {half.shape}, {quat.shape}"
        )
    return pos, jnp.maximum(half, 1e-6), _normalize_quat(quat)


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
    ids = np.asarray(checker.obstacle_geoms)
    return m.replace(
        geom_pos=m.geom_pos.at[ids].set(pos),
        geom_size=m.geom_size.at[ids].set(half),
        geom_quat=m.geom_quat.at[ids].set(quat),
        geom_rbound=m.geom_rbound.at[ids].set(_safe_norm(half)),
    )


def forward(checker: CollisionChecker, q: jax.Array, boxes) -> tuple[mjx.Model, mjx.Data]:
    """MJX kinematics of the planning model at ``q`` [d] with ``boxes``.

    Returns the model with the boxes written in and the posed data
    (``geom_xpos`` [ngeom,3], ``geom_xmat`` [ngeom,3,3], world frame, m).
    """
    q = jnp.asarray(q, dtype=jnp.float32)
    if q.shape != (checker.dof,):
        raise CollisionError(f"q must have shape ({checker.dof},) for {checker.robot}, got {q.shape}")
    m = with_boxes(checker, boxes)
    d = mjx.make_data(m, device=jax.local_devices()[0])
    qpos = checker.qpos0.at[np.asarray(checker.qpos_adr)].set(q)
    d = d.replace(qpos=qpos, mocap_pos=jnp.zeros_like(d.mocap_pos), mocap_quat=jnp.zeros_like(d.mocap_quat).at[:, 0].set(1.0))
    return m, mjx.kinematics(m, d)


def _rows_mjx(checker: CollisionChecker, m: mjx.Model, d: mjx.Data) -> jax.Array:
    """MJX collision rows (capsule-capsule, sphere-box).

    Spheres are grown by the margin first: MJX's sphere-box reports
    penetration only, so the grown sphere's depth gives the true sphere's
    distance below the margin. With ``max_pairs``, MJX's broadphase computes
    only the ``max_pairs`` pairs of a group with the nearest bounding spheres
    (distance |p1 - p2| - rbound1 - rbound2); every skipped pair is at least
    as far as the farthest computed one, which is appended as a bound row."""
    if not checker.mj_model.ngeom:
        return jnp.zeros((0,))
    grow = checker.margin * checker.sphere_grow
    grown = m.replace(geom_size=m.geom_size + grow, geom_rbound=m.geom_rbound + grow[:, 0])
    contact = mjx.collision(grown, d)._impl.contact
    kind = np.array([r.kind for r in checker.rows[: contact.dist.shape[0]]])
    out = [jnp.where(kind == "obstacle", contact.dist + checker.margin, contact.dist)]
    xpos, rb = d.geom_xpos, grown.geom_rbound
    for group in checker.culled:
        g1, g2 = contact.geom1[kind == group], contact.geom2[kind == group]
        bd = jnp.max(_safe_norm(xpos[g1] - xpos[g2]) - rb[g1] - rb[g2])
        out.append((bd + (checker.margin if group == "obstacle" else 0.0))[None])
    return jnp.concatenate(out)


def _segment_segment(p0, p1, q0, q1):
    """Distance between segments p0-p1 and q0-q1 (batched [..., 3], m); NaN-safe."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = jnp.sum(d1 * d1, -1)
    e = jnp.sum(d2 * d2, -1)
    b = jnp.sum(d1 * d2, -1)
    c = jnp.sum(d1 * r, -1)
    f = jnp.sum(d2 * r, -1)
    eps = 1e-12
    sa = jnp.where(a > eps, a, 1.0)
    se = jnp.where(e > eps, e, 1.0)
    denom = a * e - b * b
    s = jnp.where(denom > eps * jnp.maximum(a * e, eps), (b * f - c * e) / jnp.where(denom > 0, denom, 1.0), 0.0)
    s = jnp.where(a > eps, jnp.clip(s, 0.0, 1.0), 0.0)
    t = jnp.where(e > eps, jnp.clip((b * s + f) / se, 0.0, 1.0), 0.0)
    s = jnp.where(a > eps, jnp.clip((b * t - c) / sa, 0.0, 1.0), 0.0)
    return _safe_norm(p0 + s[..., None] * d1 - q0 - t[..., None] * d2)


def _box_sdf(p: jax.Array, half: jax.Array) -> jax.Array:
    """Signed distance (m) of points p [..., 3] (box frame) to boxes of half sizes [..., 3]."""
    e = jnp.abs(p) - half
    return _safe_norm(jnp.maximum(e, 0.0)) + jnp.minimum(jnp.max(e, axis=-1), 0.0)


def _capsule_ends(xpos, xmat, size, g: np.ndarray):
    """End points [..., n, 3] (world, m) and radii [n] of capsule geoms ``g``
    given geom poses xpos [..., ngeom, 3], xmat [..., ngeom, 3, 3]."""
    ax = jnp.take(xmat, g, axis=-3)[..., :, 2] * size[g, 1][:, None]
    c = jnp.take(xpos, g, axis=-2)
    return c - ax, c + ax, size[g, 0]


def _capsule_capsule_rows(checker: CollisionChecker, xpos, xmat, size) -> jax.Array:
    if not checker.capsule_pairs:
        return jnp.zeros(xpos.shape[:-2] + (0,))
    i, j = np.asarray(checker.capsule_pairs).T
    a0, a1, ra = _capsule_ends(xpos, xmat, size, i)
    b0, b1, rb = _capsule_ends(xpos, xmat, size, j)
    return _segment_segment(a0, a1, b0, b1) - ra - rb


def _static_rows(checker: CollisionChecker, xpos, xmat, size) -> jax.Array:
    """[..., n] moving capsules against the padded outer polytopes of
    world-welded geoms: the largest clearance of the capsule from one of the
    polytope's planes. A lower bound on the distance (exact across faces);
    the depth inside when the capsule's axis enters the polytope."""
    if not checker.capsule_static_pairs:
        return jnp.zeros(xpos.shape[:-2] + (0,))
    g, s = np.asarray(checker.capsule_static_pairs).T
    a, b, r = _capsule_ends(xpos, xmat, size, g)
    n, off = checker.static_plane_normals[s], checker.static_plane_offsets[s]  # [n,K,3], [n,K]
    da = jnp.sum(n * a[..., :, None, :], axis=-1) + off
    db = jnp.sum(n * b[..., :, None, :], axis=-1) + off
    return jnp.max(jnp.minimum(da, db), axis=-1) - r


def _rows_jax(checker: CollisionChecker, m: mjx.Model, d: mjx.Data) -> jax.Array:
    """The rows MJX computes (same primitives, same pairs), hand-written:
    capsule-capsule, then sphere-box (sphere x slot)."""
    out = [_capsule_capsule_rows(checker, d.geom_xpos, d.geom_xmat, m.geom_size)]
    if checker.sphere_geoms and checker.n_slots:
        s = np.asarray(checker.sphere_geoms)
        o = np.asarray(checker.obstacle_geoms)
        c, r = d.geom_xpos[s], m.geom_size[s, 0]  # [S,3], [S]
        R, p, h = d.geom_xmat[o], d.geom_xpos[o], m.geom_size[o]  # [B,3,3], [B,3], [B,3]
        local = jnp.einsum("bji,sbj->sbi", R, c[:, None, :] - p[None, :, :])
        out.append((_box_sdf(local, h[None]) - r[:, None]).reshape(-1))
    return jnp.concatenate(out)


def _self_rows_host(checker: CollisionChecker, robot: Robot, qs: np.ndarray) -> np.ndarray:
    """[N, rows] the self-collision rows (capsule-capsule, then capsule -
    world-welded) at configurations ``qs`` [N, d]: posed with C MuJoCo on the
    planning model (same geom ids) and evaluated eagerly with the same
    formulas, so nothing is compiled."""
    mj = checker.mj_model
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
        cc = _capsule_capsule_rows(checker, xpos, xmat, size)
        st = _static_rows(checker, xpos, xmat, size)
    return np.concatenate([np.asarray(cc), np.asarray(st)], axis=1)


def _static_obstacle_rows(checker: CollisionChecker, boxes) -> jax.Array:
    """[S * n_slots] separation (m) of each world-welded geom hull from each
    box, minus the padding (geom-major). A separating-axis test over the
    hull's (binned) facet normals and the box's axes, without the edge-edge
    axes: a positive value is a lower bound on the distance; a non-positive
    one means overlap or, rarely, a gap only an edge-edge axis would show
    (conservative). Independent of q, so not batched under a vmap over q."""
    if not checker.static_geoms or not checker.n_slots:
        return jnp.zeros((0,))
    pos, half, quat = _boxes(checker, boxes)
    B = pos.shape[0]
    R = _quat_mat(quat)  # [B, 3, 3], columns are the box axes
    Rflat = jnp.transpose(R, (1, 0, 2)).reshape(3, 3 * B)  # [3, B*3]

    def box_range(n):  # directions n [A, 3] -> box (min, max) along each: [A, B]
        c = n @ pos.T
        r = jnp.sum(jnp.abs(n @ Rflat).reshape(-1, B, 3) * half[None], axis=-1)
        return c - r, c + r

    ca = jnp.sum(pos[:, :, None] * R, axis=1)  # [B, 3] box centres on their axes
    N, H, seg_f, V, seg_v = checker.static_hulls
    S = len(checker.static_geoms)
    lo, _ = box_range(N)
    sep = jax.ops.segment_max(lo - H[:, None], seg_f, num_segments=S, indices_are_sorted=True)  # [S, B]
    va = (V @ Rflat).reshape(-1, B, 3)  # hull vertices on the box axes
    vmin = jax.ops.segment_min(va, seg_v, num_segments=S, indices_are_sorted=True)  # [S, B, 3]
    vmax = jax.ops.segment_max(va, seg_v, num_segments=S, indices_are_sorted=True)
    sep_b = jnp.max(jnp.maximum(vmin - (ca + half)[None], (ca - half)[None] - vmax), axis=-1)
    return (jnp.maximum(sep, sep_b) - checker.padding).reshape(-1)


def pair_distances(checker: CollisionChecker, q: jax.Array, boxes) -> jax.Array:
    """[n_rows] signed distance (m) of every checked pair at ``q`` [d],
    clamped at ``checker.margin``; ``checker.rows[i]`` describes row i (MJX may
    report a pair in more than one row). NaN becomes -1 (collision).

    Matrix products run at full float32 precision: GPUs default to TF32
    (about a millimetre at a metre), a fifth of the checker's padding."""
    with jax.default_matmul_precision("highest"):
        m, d = forward(checker, q, boxes)
        rows = _rows_mjx(checker, m, d) if checker.backend == "mjx" else _rows_jax(checker, m, d)
        rows = jnp.concatenate([rows, _static_rows(checker, d.geom_xpos, d.geom_xmat, m.geom_size),
                                _static_obstacle_rows(checker, boxes)])
    return jnp.minimum(jnp.nan_to_num(rows, nan=-1.0), checker.margin)


def signed_distance(checker: CollisionChecker, q: jax.Array, boxes) -> jax.Array:
    """Minimum signed distance (m) over all checked pairs at ``q`` [d].

    Negative means penetration; clamped at ``checker.margin``. Exact (for the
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
        return jnp.asarray(checker.margin, dtype=jnp.float32)
    return jnp.min(rows)


def _check_clearance(checker: CollisionChecker, clearance) -> None:
    if isinstance(clearance, (int, float)) and not clearance < checker.margin:
        raise CollisionError(f"clearance {clearance} must be below the checker's margin {checker.margin}")


def is_free(checker: CollisionChecker, q: jax.Array, boxes, clearance=0.0) -> jax.Array:
    """Whether ``q`` [d] is collision-free: finite, and signed distance >
    ``clearance`` (m, below ``checker.margin``). Scalar bool."""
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


# ============================================================================
# The oracle: C MuJoCo on the original meshes


class MujocoReference:
    """C MuJoCo collision on the robot's original geometry (meshes collide as
    their convex hulls) for the pairs a checker checks.

    Robot-obstacle: every body with collision geoms against every box (the
    boxes get contype/conaffinity bits that meet every robot geom and a
    contact margin, so near distances are reported too); world-welded bodies
    against the boxes do not depend on q and are computed once with
    ``mj_geomDistance``. Self-collision: ``mj_collision`` contacts between
    the checker's ``self_pairs``.

    Args:
      checker: the checker whose pairs to use.
      robot: the robot.
      scene: the Scene (at most ``checker.n_slots`` boxes).
      distance_margin: obstacle distances are reported up to this (m).
    """

    def __init__(self, checker: CollisionChecker, robot: Robot | str, scene: Scene, distance_margin: float = 0.05):
        robot = get_robot(robot) if isinstance(robot, str) else robot
        self.robot = robot
        self.model = m = compile_scene(robot, scene, max(checker.n_slots, len(scene.boxes), 1))
        self.data = mujoco.MjData(m)
        self.margin = float(distance_margin)
        self.adr = joint_qpos_addresses(m, robot.joint_names)
        slots = obstacle_geom_ids(m)
        self.box_geoms = slots[: len(scene.boxes)]
        self.is_box = np.zeros(m.ngeom, dtype=bool)
        self.is_box[slots] = True
        for g in slots:
            m.geom_contype[g] = m.geom_conaffinity[g] = 0x7FFFFFFF
            m.geom_margin[g] = self.margin
        self.self_pairs = {tuple(p) for p in checker.self_pairs}
        self.static_bodies = tuple(checker.primitives.static_bodies)
        self.moving_bodies = tuple(checker.primitives.moving_bodies)
        mujoco.mj_kinematics(m, self.data)
        d = self.margin
        for b in checker.primitives.static_bodies:
            for g in colliding_geoms(m, b):
                for o in self.box_geoms:
                    d = min(d, mujoco.mj_geomDistance(m, self.data, int(g), int(o), self.margin, None))
        self.static_obstacle_distance = float(d)

    def check(self, q: np.ndarray) -> dict:
        """At ``q`` [d]: ``obstacle`` (moving bodies vs boxes, m, clamped at
        the margin), ``static_obstacle`` (world-welded bodies vs boxes),
        ``self`` (deepest contact over the checked self pairs; the margin if
        none: robot geoms have no contact margin), ``self_pairs`` (the body
        pairs in contact) and ``pair_dist`` (their deepest contact, m)."""
        m, d = self.model, self.data
        d.qpos[:] = m.qpos0
        d.qpos[self.adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        obst, selfd, pairs = self.margin, self.margin, {}
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if self.is_box[g1] or self.is_box[g2]:
                obst = min(obst, float(c.dist))
                continue
            b = tuple(sorted((int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2]))))
            if b in self.self_pairs and c.dist < 0:
                selfd = min(selfd, float(c.dist))
                pairs[b] = min(pairs.get(b, 0.0), float(c.dist))
        return {"obstacle": obst, "static_obstacle": self.static_obstacle_distance, "self": selfd,
                "self_pairs": set(pairs), "pair_dist": pairs}

    def box_distance(self, q: np.ndarray, distmax: float = 1.0, bodies: str = "all") -> float:
        """Exact distance (m, capped at ``distmax``; negative = penetration)
        from the robot's collision geoms to the boxes at ``q`` [d]
        (``mj_geomDistance`` pair by pair, so not capped by the contact
        margin that caps ``check``). ``bodies``: "all", "static" (world-welded
        bodies only) or "moving"."""
        groups = {"all": (*self.static_bodies, *self.moving_bodies), "static": self.static_bodies,
                  "moving": self.moving_bodies}
        if bodies not in groups:
            raise CollisionError(f"bodies must be one of {sorted(groups)}, got {bodies!r}")
        m, d = self.model, self.data
        d.qpos[:] = m.qpos0
        d.qpos[self.adr] = q
        mujoco.mj_kinematics(m, d)
        best = float(distmax)
        for b in groups[bodies]:
            for g in colliding_geoms(m, b):
                for o in self.box_geoms:
                    best = min(best, mujoco.mj_geomDistance(m, d, int(g), int(o), float(distmax), None))
        return best

    def distance(self, q: np.ndarray) -> float:
        """Min of the obstacle, static-obstacle and self distances at ``q`` (m)."""
        r = self.check(q)
        return min(r["obstacle"], r["static_obstacle"], r["self"])

    def collides(self, q: np.ndarray, tol: float = 1e-6) -> bool:
        """Whether C MuJoCo finds a contact deeper than ``tol`` (m) at ``q``."""
        return self.distance(q) < -tol

    # -- edges (for checking ``edge_is_free``)
    def edge_collides(self, q0: np.ndarray, q1: np.ndarray, resolution: float = 0.001, tol: float = 1e-6) -> bool:
        """Whether C MuJoCo finds a collision (deeper than ``tol``) on the
        straight edge q0 -> q1, checked every ``resolution`` rad per joint
        (ends first; stops at the first collision)."""
        q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
        k = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / resolution)))
        return any(self.collides(q0 + (q1 - q0) * (i / k), tol) for i in (0, k, *range(1, k)))

    def boundary(self, q_free: np.ndarray, q_coll: np.ndarray, resolution: float = 1e-4, tol: float = 1e-6) -> np.ndarray:
        """Bisect the edge from ``q_free`` (free in C MuJoCo) to ``q_coll``
        (colliding) down to ``resolution`` rad: a configuration just inside
        collision (deeper than ``tol``), at the boundary of the free space."""
        lo, hi = np.asarray(q_free, float), np.asarray(q_coll, float)
        if self.distance(lo) < 0 or not self.collides(hi, tol):
            raise CollisionError("boundary: q_free must be free and q_coll colliding in C MuJoCo")
        while np.max(np.abs(hi - lo)) > resolution:
            mid = (lo + hi) / 2
            if self.collides(mid, tol):
                hi = mid
            else:  # free, or touching within tol
                lo = mid
        return hi

    def grazing_edge(self, rng: np.random.Generator, q_coll: np.ndarray, max_side: float = 0.1,
                     step: float = 0.002, end_clearance: float = 0.0, beyond: float = 0.01):
        """An edge through ``q_coll`` (colliding in C MuJoCo, e.g. from
        ``boundary``) tangent to the contact, with both ends free: a random
        direction orthogonal to the gradient of C MuJoCo's distance at
        ``q_coll`` (central differences), walked both ways every ``step`` rad
        (largest joint change) to the first configuration at least
        ``end_clearance`` m from everything, then a random 0..``beyond`` rad
        further.

        Returns (q0, q1, length in rad of the colliding part found by the
        walk), or None if a side does not reach the clearance within
        ``max_side`` rad or an end leaves the joint limits.
        """
        qc = np.asarray(q_coll, float)
        h = 1e-3
        g = np.array([self.distance(qc + h * e) - self.distance(qc - h * e) for e in np.eye(len(qc))]) / (2 * h)
        v = rng.normal(size=qc.shape)
        if np.dot(g, g) > 0:
            v -= np.dot(v, g) / np.dot(g, g) * g
        v /= np.abs(v).max()
        ends, length = [], 0.0
        for sign in (-1.0, 1.0):
            first_free = None
            for s in np.arange(step, max_side + step / 2, step):
                d = self.distance(qc + sign * s * v)
                if d >= 0 and first_free is None:
                    first_free = s
                    length += s - step
                if d >= end_clearance:
                    ends.append(qc + sign * (s + rng.uniform(0.0, beyond)) * v)
                    break
            else:
                return None
        lo, hi = self.robot.lower, self.robot.upper
        if any(np.any(q < lo) or np.any(q > hi) for q in ends) or min(self.distance(q) for q in ends) < 0:
            return None
        return ends[0], ends[1], length
