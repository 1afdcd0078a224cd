"""benchmarks/demo_rate.py's results files: joining seed slices, and success up to look-alike turns."""

import importlib.util
import json
import os
import sys

import pytest

_DIR = os.path.join(os.path.dirname(__file__), "..", "benchmarks")
sys.path.insert(0, os.path.abspath(_DIR))  # (its sibling scripts import it by name)
_spec = importlib.util.spec_from_file_location("demo_rate", os.path.join(_DIR, "demo_rate.py"))
demo_rate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(demo_rate)


def _run(robot, seed, success, errors, free=True):
    return dict(robot=robot, seed=seed, success=success, mean_joint_error=sum(errors) / len(errors),
                path_collision_free=free, stop_reason="converged", iterations=100, wall_seconds=1.0,
                plan_seconds=1.0, compile_seconds=0.0, refinement=None, goal_loss=2e-4, final_loss=1e-4,
                final_q=[0.0] * len(errors), attempts=None, best_loss_history=[1e-3], joint_errors=errors)


def _file(path, seeds, runs, **settings):
    meta = {"device": {"platform": "cpu", "device_kind": "cpu"}, "versions": {}, "commit": "abc",
            "timestamp": "t", "settings": {"size": 96, "restarts": 0, "seeds": seeds, **settings}}
    with open(path, "w") as f:
        json.dump({**meta, "runs": runs}, f)
    return str(path)


def test_merge_joins_slices_in_order_and_refuses_repeats_and_other_settings(tmp_path):
    a = _file(tmp_path / "a.json", "0-1", [_run("panda", 0, True, [0.01] * 7), _run("panda", 1, False, [0.3] * 7)])
    b = _file(tmp_path / "b.json", "2", [_run("panda", 2, True, [0.02] * 7)])
    demo_rate.merge([a, b], str(tmp_path / "out"), "_joined")
    joined = json.load(open(tmp_path / "out" / "demo_rate_cpu_joined.json"))
    assert [r["seed"] for r in joined["runs"]] == [0, 1, 2]
    assert joined["settings"]["seeds"] == "0-1 + 2"
    assert [m["runs"] for m in joined["settings"]["merged_from"]] == [2, 1]
    assert "| panda | 2 / 3 |" in open(tmp_path / "out" / "demo_rate_cpu_joined.md").read()
    with pytest.raises(SystemExit, match="more than one file"):
        demo_rate.merge([a, a], str(tmp_path / "out"), "_twice")
    c = _file(tmp_path / "c.json", "3", [_run("panda", 3, True, [0.01] * 7)], restarts=2)
    with pytest.raises(SystemExit, match="restarts"):
        demo_rate.merge([a, c], str(tmp_path / "out"), "_mixed")


def test_success_up_to_look_alike_turns_folds_only_the_declared_joint():
    half_turned = [0.0, 0.01, 0.02, 0.0, 0.03, 3.13]  # wrist 3 half a turn off: looks the same
    quarter = [0.0, 0.01, 0.02, 0.0, 0.03, 1.57]
    elbow = [0.0, 0.01, 3.14, 0.0, 0.03, 0.0]  # not a look-alike joint
    runs = [_run("ur5e_robotiq", 0, False, half_turned), _run("ur5e_robotiq", 1, False, quarter),
            _run("ur5e_robotiq", 2, False, elbow), _run("ur5e_robotiq", 3, False, half_turned, free=False),
            _run("panda", 0, False, [3.14] + [0.0] * 6)]
    rows = demo_rate.look_alike_rows(runs)
    assert len(rows) == 1  # Panda declares no look-alike turns
    name, turns, paper, folded = rows[0]
    assert (name, paper, folded) == ("ur5e_robotiq", "0 / 4", "1 / 4")
    assert "wrist_3_joint" in turns
