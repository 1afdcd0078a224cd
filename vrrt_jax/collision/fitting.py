"""Primitive fitting: conservative capsules, spheres and outer polytopes around each body's geoms.

Containment is exact, not sampled: every geom is a convex polytope (a mesh's
hull; a primitive geom is replaced by a polytope containing it); a body's
hull is cut into convex slabs (``geometry.clip_slab``: exact vertices of the
cut polytopes) and each primitive contains every vertex of its slab, so the
union contains the geometry. Then radii are grown: spheres by ``padding``
(against obstacles), capsules and world-welded polytopes by ``self_padding``
(default ``padding / 2``), so that every checked pair carries ``padding`` in
total.

* **spheres** on moving bodies, against the obstacle boxes;
* **capsules** on moving bodies, against each other and against
  world-welded bodies;
* world-welded bodies keep their hulls, with a padded outer polytope (the
  hull's support along K directions) for the capsule test.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import mujoco
import numpy as np
from scipy.optimize import minimize

from vrrt_jax.collision.geometry import (
    CollisionError,
    clip_slab,
    colliding_geoms,
    geom_points,
    hull_edges,
    hull_vertices,
    min_ball,
    outer_planes,
    perp_basis,
    quat_to_mat,
)
from vrrt_jax.robots import Robot, get_robot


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
    V = hull_vertices(V) if len(V) > 8 else V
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
    basis = (u0, *perp_basis(u0))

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
    edges = hull_edges(V)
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


def _spheres_for_region(V: np.ndarray, p0, p1, r: float, pad: float, spacing: float):
    """Spheres whose union contains hull(V): the region is cut into slabs
    about ``spacing * r`` thick along the capsule axis p0-p1 (exactly,
    ``clip_slab``), each slab in its minimal ball. Returns [(centre, radius + pad)].

    One ball per slab: finer grids cost many more spheres for little (``benchmarks/BENCHMARKS.md``, section 12).
    """
    axis = np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float)
    L = float(np.linalg.norm(axis))
    if L < 1e-9:
        c, R = min_ball(V)
        return [(c, R + pad)]
    u = axis / L
    t = V @ u
    lo, hi = float(t.min()), float(t.max())
    n = max(1, int(math.ceil((hi - lo) / max(spacing * r, 1e-6) - 1e-9)))
    cuts = np.linspace(lo, hi, n + 1)
    cuts[0], cuts[-1] = -np.inf, np.inf
    edges = hull_edges(V)
    out = []
    for i in range(n):
        S = clip_slab(V, u, cuts[i], cuts[i + 1], edges)
        if len(S):
            c, R = min_ball(S)
            out.append((c, R + pad))
    return out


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
        geom_hulls = [hull_vertices(geom_points(model, int(g))) for g in geoms]
        V = hull_vertices(np.concatenate(geom_hulls))
        for g, h in zip(geoms, geom_hulls):
            hulls.append((b, int(g), tuple(tuple(float(x) for x in v) for v in h)))
        if _body_is_static(model, b):
            static.append(b)
            for g, h in zip(geoms, geom_hulls):
                n, off = outer_planes(h, n_planes, self_padding)
                planes.append(PlaneSet(b, int(g), tuple(tuple(map(float, x)) for x in n), tuple(map(float, off))))
            continue
        moving.append(b)
        types = {int(model.geom_type[g]) for g in geoms}
        if types <= {int(G.mjGEOM_CAPSULE), int(G.mjGEOM_SPHERE)}:
            # Already capsules (UR5e): use them as they are, padded.
            regions = []
            for g in geoms:
                R = quat_to_mat(model.geom_quat[g])
                half = float(model.geom_size[g][1]) if int(model.geom_type[g]) == int(G.mjGEOM_CAPSULE) else 0.0
                p0 = model.geom_pos[g] - R[:, 2] * half
                p1 = model.geom_pos[g] + R[:, 2] * half
                regions.append((p0, p1, float(model.geom_size[g][0]), geom_points(model, int(g))))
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
