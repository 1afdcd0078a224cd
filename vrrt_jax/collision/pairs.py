"""Which body pairs are checked, and what each row of ``pair_distances`` is.

Robot against obstacles: every body with collision geoms, world-welded ones
included. Self-collision: the body pairs C MuJoCo checks on the robot's own
model (contype/conaffinity, ``<exclude>``, same weld, parent-child filter;
``candidate_self_pairs``) minus

* "adjacent": parent-child pairs the filter skips only because one side is
  welded to the world (Panda ``link0``-``link1``);
* "structural": pairs whose padded primitives touch in at least 90 % of
  random configurations, or at a default pose (the start pose or the zero
  pose clipped to the limits, MoveIt's "Default" rule; ``structural_pairs``),
  e.g. Panda ``link5``-``link7`` across the short ``link6``;
* "user": pairs passed as ``exclude_pairs``, by default ``ROBOT_EXCLUDES``.

``CollisionChecker.excluded_pairs`` lists them; the oracle ``MujocoReference``
checks exactly the same pairs with C MuJoCo on the original meshes.
"""

from __future__ import annotations

import itertools
from typing import Callable, NamedTuple, Sequence

import mujoco
import numpy as np

from vrrt_jax.collision.geometry import colliding_geoms
from vrrt_jax.robots import Robot

# Self pairs not checked by default, per registered robot (as an SRDF's
# disable_collisions): C MuJoCo collides meshes as convex hulls, and for these
# pairs the hulls meet although the meshes do not.
#   fetch shoulder_lift - torso_lift: the torso mesh is concave around the
#   shoulder (the measurements: benchmarks/BENCHMARKS.md, section 12).
ROBOT_EXCLUDES = {
    "fetch": (("robot0:shoulder_lift_link", "robot0:torso_lift_link"),),
}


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


def structural_pairs(robot: Robot, rows: Sequence[PairInfo], self_distances: Callable[[np.ndarray], np.ndarray],
                     n_samples: int, threshold: float, seed: int) -> list[tuple[int, int, str, float]]:
    """Self pairs whose padded primitives touch in >= ``threshold`` of
    ``n_samples`` random configurations ("structural"), or at a default pose:
    the start pose or the zero pose clipped to the limits ("structural
    (default pose)", as MoveIt's setup assistant disables pairs in contact at
    the default pose).

    ``rows``: a checker's ``PairInfo`` rows; ``self_distances``: configurations
    [N, d] -> [N, r] distances (m) of its "self" and "static" rows, in order.
    Returns (body1, body2, reason, fraction) per pair.
    """
    zero = np.clip(np.zeros(robot.dof), robot.lower, robot.upper)
    qs = np.concatenate([robot.q_start[None], zero[None], robot.random_q(np.random.default_rng(seed), n_samples)])
    self_rows = [i for i, r in enumerate(rows) if r.kind in ("self", "static")]
    if not self_rows:
        return []
    hits = self_distances(qs) <= 0
    pairs = {}
    for j, i in enumerate(self_rows):
        r = rows[i]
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
