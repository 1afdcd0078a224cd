"""Determinism: the same seed gives the same result on the same device, bit
for bit (planner trees, visual plans through the API, and every seeded
host-side step: scenes, Gaussian initialisation, collision primitives,
benchmark tasks); a different seed gives a different one."""

from __future__ import annotations

import jax
import numpy as np
from planning_fixtures import ball_problem

from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams, plan
from vrrt_jax.robots import get_robot

CFG = PlannerConfig(capacity=256, batch_size=8, frontier_size=32, history_length=16, shortcut_attempts=10,
                    shortcut_points=16)


def _equal(x, y) -> bool:
    if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x, y = jax.random.key_data(x), jax.random.key_data(y)
    x, y = np.asarray(x), np.asarray(y)
    floating = np.issubdtype(x.dtype, np.floating)
    return x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=floating)


def same(a, b) -> bool:
    """Bit for bit (NaN padding equal to NaN padding)."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(_equal(x, y) for x, y in zip(la, lb))


def test_plan_is_deterministic():
    problem, _ = ball_problem()
    params = PlannerParams(max_iterations=20)
    run = jax.jit(plan, static_argnums=0)
    a = jax.device_get(run(CFG, params, problem, jax.random.key(7)))
    b = jax.device_get(run(CFG, params, problem, jax.random.key(7)))
    assert same(a, b)
    # A second compilation of the same program gives the same bits too.
    c = jax.device_get(jax.jit(lambda p, k: plan(CFG, params, p, k))(problem, jax.random.key(7)))
    assert same(a, c)
    d = jax.device_get(run(CFG, params, problem, jax.random.key(8)))
    assert not np.array_equal(a.tree.q, d.tree.q)


def test_visual_plan_through_the_api_is_deterministic():
    from visual_fixtures import SIZE, tiny_planner

    from vrrt_jax.render.mujoco import MujocoRenderer

    robot, _, planner = tiny_planner()
    size = SIZE
    q_goal = np.clip(robot.q_start + 0.3, robot.lower, robot.upper)
    with MujocoRenderer(robot, width=size, height=size) as r:
        goal = r.render(q_goal, robot.camera(size), depth=False).rgb
    a = planner.plan(goal, seed=3)
    b = planner.plan(goal, seed=3)
    for k in ("path", "raw_path", "final_q", "final_loss", "iterations", "n_nodes", "stop_reason"):
        assert same(getattr(a, k), getattr(b, k)), k
    assert same(a.result, b.result)
    c = planner.plan(goal, seed=4)
    assert not np.array_equal(a.result.tree.q, c.result.tree.q)


def test_seeded_host_side_steps_are_deterministic():
    from vrrt_jax.collision.fitting import _fit_primitives
    from vrrt_jax.render import mesh_init as MI
    from vrrt_jax.scene import generate_scene

    robot = get_robot("ur5e")
    assert generate_scene(robot, 5).to_json() == generate_scene(robot, 5).to_json()
    assert generate_scene(robot, 5).to_json() != generate_scene(robot, 6).to_json()
    a, b, c = MI.init_from_meshes(robot, 64, 1), MI.init_from_meshes(robot, 64, 1), MI.init_from_meshes(robot, 64, 2)
    assert same(a, b) and not same(a, c)
    # Primitive fitting (bypassing its cache) and the random configurations.
    args = (0.005, 0.0025, 3, 0.8, 64, 0.12)
    assert _fit_primitives(robot, *args) == _fit_primitives(robot, *args)
    np.testing.assert_array_equal(robot.random_q(np.random.default_rng(9), 4), robot.random_q(np.random.default_rng(9), 4))


def test_benchmark_tasks_are_deterministic():
    from vrrt_jax.bench import dataset

    robot = get_robot("panda")
    a = dataset.sample_goal_candidates(robot, np.random.default_rng(0), 1.0, 0.25, 8)
    b = dataset.sample_goal_candidates(robot, np.random.default_rng(0), 1.0, 0.25, 8)
    np.testing.assert_array_equal(a, b)
