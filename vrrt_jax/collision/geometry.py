"""Host geometry of a robot's collision geoms (numpy, scipy): points, hulls, slabs, outer polytopes.

Every geom is treated as a convex polytope: a mesh as its convex hull (what C
MuJoCo collides), a primitive geom as a polytope that contains it. These
helpers give the polytopes' vertices (``geom_points``), the hulls' vertices and
edges, exact cuts of a hull by a slab (``clip_slab``, what primitive fitting
uses to contain a body piece by piece) and padded outer polytopes
(``outer_planes``). Everything here runs once, on the host, when a checker is
built.
"""

from __future__ import annotations

import functools
import itertools
import math

import mujoco
import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, QhullError


class CollisionError(ValueError):
    """A collision checker could not be built or was called wrongly."""


def quat_to_mat(quat) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


@functools.lru_cache(maxsize=None)
def _unit_sphere_cover(n: int = 162) -> np.ndarray:
    """[n, 3] points whose convex hull contains the unit ball (Fibonacci
    points pushed out by the hull's inradius)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    P = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    inradius = float(np.min(-ConvexHull(P).equations[:, 3]))
    return P / inradius


def _mesh_vertices(model: mujoco.MjModel, g: int) -> np.ndarray:
    """[V, 3] vertices of mesh geom ``g`` in its geom frame (m)."""
    mid = int(model.geom_dataid[g])
    adr, num = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
    return np.asarray(model.mesh_vert[adr : adr + num], dtype=float)


def geom_points(model: mujoco.MjModel, g: int) -> np.ndarray:
    """Points in the body frame whose convex hull contains geom ``g`` (m)."""
    t = int(model.geom_type[g])
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        local = _mesh_vertices(model, g)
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
    return local @ quat_to_mat(model.geom_quat[g]).T + model.geom_pos[g]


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
        local = _mesh_vertices(model, g)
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
    return local @ quat_to_mat(model.geom_quat[g]).T + model.geom_pos[g]


def hull_edges(P: np.ndarray) -> np.ndarray:
    """[E, 2] index pairs containing every edge of the convex hull of ``P``."""
    try:
        simplices = ConvexHull(P).simplices
        e = np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])
        return np.unique(np.sort(e, axis=1), axis=0)
    except (QhullError, ValueError):
        # Flat or tiny point sets: every pair (a superset of the edges).
        i, j = np.triu_indices(len(P), k=1)
        return np.stack([i, j], axis=1)


def hull_vertices(P: np.ndarray) -> np.ndarray:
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
      edges: ``hull_edges(P)`` if already known.
    Returns:
      [m, 3] points: those of ``P`` inside the slab and the crossings of the
      hull's edges with the two planes. Their hull is the clipped polytope.
    """
    t = P @ u
    parts = [P[(t >= lo) & (t <= hi)]]
    edges = hull_edges(P) if edges is None else edges
    ti, tj = t[edges[:, 0]], t[edges[:, 1]]
    for plane in (lo, hi):
        cross = (ti - plane) * (tj - plane) < 0
        if np.any(cross):
            a, b = edges[cross, 0], edges[cross, 1]
            w = ((plane - t[a]) / (t[b] - t[a]))[:, None]
            parts.append(P[a] + w * (P[b] - P[a]))
    out = np.concatenate(parts)
    return hull_vertices(out) if len(out) > 8 else out


def perp_basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def min_ball(V: np.ndarray):
    """A small ball containing ``V`` (exactly: radius = max distance)."""
    c = V.mean(axis=0)
    for i in range(300):  # Badoiu-Clarkson
        far = V[np.argmax(np.sum((V - c) ** 2, axis=1))]
        c = c + (far - c) / (i + 2)
    f = lambda x: float(np.max(np.sum((V - x) ** 2, axis=1)))
    res = minimize(f, c, method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 600})
    c = res.x if res.fun <= f(c) else c
    return c, math.sqrt(f(c))


def outer_planes(V: np.ndarray, k: int, pad: float):
    """K unit directions and offsets (m) of a polytope containing hull(V)
    grown by ``pad``: the hull's support along directions chosen by farthest
    point sampling on the sphere, seeded with the normals of the largest
    facet groups (so that flat faces stay flat)."""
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
