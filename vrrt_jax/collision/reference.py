"""The oracle: C MuJoCo collision on the robot's original geometry.

``MujocoReference`` checks the pairs a checker checks: tests and benchmarks
hold the checker to it (no configuration that C MuJoCo finds colliding may
pass as free). ``contact_along_path`` is the dense C MuJoCo check of a whole
path on the robot-and-scene model, the one the benchmark dataset's goals and
every benchmark record's ``path_free_mujoco`` rest on.
"""

from __future__ import annotations

import mujoco
import numpy as np

from vrrt_jax.collision.checker import CollisionChecker
from vrrt_jax.collision.geometry import CollisionError, colliding_geoms
from vrrt_jax.robots import Robot, get_robot
from vrrt_jax.robots.robot import joint_qpos_addresses
from vrrt_jax.scene import Scene, compile_scene, obstacle_geom_ids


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
        self.self_pairs = {tuple(p) for p in checker.info.self_pairs}
        self.static_bodies = tuple(checker.info.primitives.static_bodies)
        self.moving_bodies = tuple(checker.info.primitives.moving_bodies)
        mujoco.mj_kinematics(m, self.data)
        d = self.margin
        for b in checker.info.primitives.static_bodies:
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


def contact_along_path(robot: Robot, model: mujoco.MjModel, data: mujoco.MjData, path: np.ndarray,
                       resolution: float) -> bool:
    """Whether C MuJoCo finds any contact (``mj_forward``, ``ncon > 0``) on ``path`` [T, d]: at every
    waypoint and every ``resolution`` rad (largest joint change) along each straight edge.

    ``model``: ``compile_scene(robot, scene)`` (the original meshes and the scene's boxes);
    ``data``: its ``MjData`` (reused, overwritten).
    """
    if len(path) == 1:
        return _has_contact(robot, model, data, path[0])
    for a, b in zip(path[:-1], path[1:]):
        n = max(int(np.ceil(np.max(np.abs(b - a)) / resolution)), 1)
        for t in np.linspace(0.0, 1.0, n + 1):
            if _has_contact(robot, model, data, a + t * (b - a)):
                return True
    return False


def _has_contact(robot: Robot, model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray) -> bool:
    data.qpos[:] = robot.qpos(q, model)
    mujoco.mj_forward(model, data)
    return data.ncon > 0
