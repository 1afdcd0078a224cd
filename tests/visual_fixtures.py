"""One tiny visual planner shared by the test modules that need one (the
compile is the expensive part: it happens once per test session).

UR5e, 48 Gaussians initialised from its meshes, 16x16 goal images, a
64-node tree; plans swap the traced contents of a problem (Gaussians,
camera, goal, mask, background) without changing a shape, so nothing
recompiles.
"""

from __future__ import annotations

import dataclasses
import functools

import jax

from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams
from vrrt_jax.robots import get_robot

SIZE = 16
N_GAUSSIANS = 48


@functools.lru_cache(maxsize=None)
def tiny_planner():
    """(robot, Gaussians, Planner)."""
    from vrrt_jax.api import Planner
    from vrrt_jax.render import mesh_init as MI

    robot = get_robot("ur5e")
    rg = MI.init_from_meshes(robot, N_GAUSSIANS, 0)
    config = PlannerConfig(capacity=64, batch_size=4, frontier_size=16, history_length=8, shortcut_attempts=5,
                           shortcut_points=16, rewire_neighbours=4)
    return robot, rg, Planner(robot, rg, size=SIZE, config=config, params=PlannerParams(max_iterations=6))


def problem_with(planner, objective):
    """A problem of ``planner`` (start pose, no obstacles) with another objective of the same shapes."""
    import numpy as np

    base = planner.problem(np.full((SIZE, SIZE, 3), 0.5, np.float32))
    return dataclasses.replace(base, objective=objective)


@jax.jit
def value_and_grad(objective, q):
    return objective.value_and_grad(q)
