"""``Planner.plan(restarts=...)``: fresh trees after one that the stop rule ends early."""

from __future__ import annotations

import numpy as np
import pytest

from vrrt_jax.planning.vrrt import PlannerParams

# A relative rule that no iteration can satisfy (the best loss would have to fall by 1000 %): every
# tree stalls and stops after ``patience`` iterations.
STALLING = PlannerParams(max_iterations=12, stop_tolerance=10.0, patience=2)


def _goal(robot, planner):
    from visual_fixtures import SIZE
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.render.gaussians import render_q
    import jax.numpy as jnp

    q_goal = np.clip(robot.q_start + np.array([0.3, -0.2, 0.25, 0.1, 0.0, 0.0]), robot.lower, robot.upper)
    goal = render_q(planner.gaussians, make_kinematics(robot), jnp.asarray(q_goal, jnp.float32),
                    robot.camera(SIZE), jnp.ones(3), planner.raster).rgb
    return np.asarray(goal), q_goal


def test_restarts_grow_fresh_trees_within_the_budget_and_keep_the_lowest_loss():
    from visual_fixtures import tiny_planner

    robot, _, planner = tiny_planner()
    goal, q_goal = _goal(robot, planner)
    single = planner.plan(goal, seed=3, params=STALLING, true_goal=q_goal)
    assert single.attempts is None and single.stop_reason == "converged" and single.iterations < 12
    out = planner.plan(goal, seed=3, params=STALLING, true_goal=q_goal, restarts=5)
    attempts = out.attempts
    # Each tree stops after about ``patience`` iterations; restarts go on while 2 x patience are left.
    assert 2 <= len(attempts) <= 6
    used = sum(a["iterations"] for a in attempts)
    assert used <= STALLING.max_iterations
    assert len(attempts) == 6 or STALLING.max_iterations - used < 2 * STALLING.patience
    # The first tree is the plan without restarts; the others search with other keys.
    np.testing.assert_array_equal(attempts[0]["final_q"], single.final_q)
    assert any(not np.array_equal(a["final_q"], attempts[0]["final_q"]) for a in attempts[1:])
    # The output is the attempt of lowest loss, and its seconds count every tree.
    losses = [a["loss"] for a in attempts]
    chosen = int(np.argmin(losses))
    assert [a["chosen"] for a in attempts] == [i == chosen for i in range(len(attempts))]
    np.testing.assert_array_equal(out.final_q, attempts[chosen]["final_q"])
    assert out.final_loss == pytest.approx(losses[chosen])
    assert out.seconds >= sum(a["seconds"] for a in attempts) * 0.999
    assert out.success == attempts[chosen]["success"]
    assert "attempts" in out.summary()


def test_no_restart_after_a_tree_that_used_its_budget():
    from visual_fixtures import tiny_planner

    robot, _, planner = tiny_planner()
    goal, _ = _goal(robot, planner)
    off = PlannerParams(max_iterations=5, stop_tolerance=-1.0, patience=2)  # the rule off: 5 iterations
    out = planner.plan(goal, seed=1, params=off, restarts=3)
    assert [a["iterations"] for a in out.attempts] == [5] and out.attempts[0]["stop_reason"] == "max_iterations"


@pytest.mark.parametrize("restarts", [-1, True, 1.5, "2"])
def test_restarts_must_be_a_count(restarts):
    from visual_fixtures import tiny_planner
    from vrrt_jax.api import Planner, PlanningError

    robot, rg, planner = tiny_planner()
    with pytest.raises(PlanningError, match="restarts"):
        planner.plan(np.ones((16, 16, 3), np.float32), restarts=restarts)
    with pytest.raises(PlanningError, match="restarts"):
        Planner(robot, rg, size=16, checker=planner.checker, restarts=restarts)
