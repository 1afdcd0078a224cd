"""The planning model: the robot's kinematic tree with the fitted primitives as its only geoms.

``planning_spec`` builds the ``MjSpec`` (capsules and spheres on the moving
bodies, obstacle box slots on a mocap body, an ``<exclude>`` per unchecked
body pair) that MJX collides; ``static_geometry`` gives the world-welded
bodies' hulls and polytopes, which are checked by hand (``queries``);
``contact_rows`` and ``mjx_contact`` read which geom pair each row of MJX's
contact arrays is.

contype / conaffinity bits: a pair collides when (contype1 & conaffinity2) |
(contype2 & conaffinity1) is non-zero, so MJX runs exactly capsule-capsule
(self, moving bodies) and sphere-obstacle.
"""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection

from vrrt_jax.collision.fitting import Primitives
from vrrt_jax.collision.geometry import CollisionError, outer_planes
from vrrt_jax.robots import COLLISION_GROUP, Robot
from vrrt_jax.scene import add_box_slots

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from mujoco import mjx

_BIT_OBSTACLE = 1  # obstacles -> spheres
_BIT_CAPSULE = 2  # capsules <-> capsules
_CONTACT_BITS = {
    "capsule": (_BIT_CAPSULE, _BIT_CAPSULE),
    "sphere": (0, _BIT_OBSTACLE),
    "obstacle": (_BIT_OBSTACLE, 0),
}
_OBSTACLE_BODY = "vrrt_obstacles"
_MIN_HALF_LENGTH = 1e-6  # m, capsules that are really spheres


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


def geom_kinds(mj: mujoco.MjModel) -> dict[int, str]:
    kinds = {}
    for g in range(mj.ngeom):
        name = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        for prefix, kind in (("vrrt_capsule_", "capsule"), ("vrrt_sphere_", "sphere"), ("obstacle_", "obstacle")):
            if name.startswith(prefix):
                kinds[g] = kind
    return kinds


def mjx_contact(d: mjx.Data):
    """The contact arrays (``dist``, ``geom1``, ``geom2``, ``geom`` [ncon, 2], ...) of an
    ``mjx.Data`` after ``mjx.collision``.

    The one place that reads MJX's private ``Data._impl``: MJX (3.3 on) keeps the
    contacts in its backend's data (``DataJAX``) and deprecates ``Data.contact``
    ("Access it via data._impl.contact"); it has no public accessor.
    """
    return d._impl.contact


def contact_rows(m: mjx.Model) -> np.ndarray:
    """[ncon, 2] the geom pair of each row of MJX's contact arrays."""
    d = mjx.make_data(m, device=jax.local_devices()[0])
    return np.asarray(jax.jit(lambda m, d: mjx_contact(mjx.collision(m, d)).geom)(m, d)).reshape(-1, 2)


def _pad_rows(arrays, n):
    """Stack [k_i, ...] arrays to [len, n, ...], repeating each one's rows."""
    out = np.zeros((len(arrays), n) + arrays[0].shape[1:]) if arrays else np.zeros((0, n))
    for i, a in enumerate(arrays):
        if len(a):
            out[i] = a[np.arange(n) % len(a)]
    return out


_MAX_HULL_VERTS = 256  # world-welded hulls with more vertices use an outer polytope's for the box axes
_OUTER_PLANES = 128  # ... with this many planes


def static_geometry(model: mujoco.MjModel, prims: Primitives, normal_bin_deg: float = 3.0) -> dict:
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
            on, oo = outer_planes(V, _OUTER_PLANES, 0.0)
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
