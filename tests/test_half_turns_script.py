"""benchmarks/half_turns.py picks the failed demo runs that end with exactly one joint half a turn off."""

import importlib.util
import os

import numpy as np

_PATH = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "half_turns.py")
_spec = importlib.util.spec_from_file_location("half_turns", _PATH)
half_turns = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(half_turns)


def _run(errors, success=False, **more):
    return {"robot": "fetch", "seed": 0, "success": success, "joint_errors": list(errors), **more}


def test_only_single_joint_half_turns_of_failed_runs_are_picked():
    assert half_turns.half_turned(_run([0.0, 0.01, 0.1, 0.0, 0.05, 0.02, 3.12])) == 6
    assert half_turns.half_turned(_run([3.0, 0.0, 0.0])) == 0
    assert half_turns.half_turned(_run([0.0, 0.01, 0.1, 0.0, 0.05, 0.02, 3.12], success=True)) is None
    assert half_turns.half_turned(_run([0.0, 0.3, 0.0, 3.1])) is None  # another joint is off too
    assert half_turns.half_turned(_run([0.0, 2.6, 0.0, 3.1])) is None  # two far joints
    assert half_turns.half_turned(_run([0.0, 0.0, 1.5])) is None  # a quarter turn


def test_the_final_pose_is_the_recorded_one_or_the_chosen_trees():
    q = [0.1, 0.2]
    np.testing.assert_array_equal(half_turns.final_pose(_run([0, 0], final_q=q)), q)
    attempts = [{"final_q": [9.0, 9.0], "chosen": False}, {"final_q": q, "chosen": True}]
    np.testing.assert_array_equal(half_turns.final_pose(_run([0, 0], attempts=attempts)), q)
    assert half_turns.final_pose(_run([0, 0])) is None


def test_model_preferred_runs_are_failures_the_model_scores_below_the_goal():
    run = _run([0.0, 0.01, 0.9], final_loss=1.0e-4, goal_loss=2.0e-4)
    assert half_turns.model_preferred(run) == 2  # the joint most off
    assert half_turns.model_preferred(dict(run, final_loss=3.0e-4)) is None  # the search's failure
    assert half_turns.model_preferred(dict(run, success=True)) is None
