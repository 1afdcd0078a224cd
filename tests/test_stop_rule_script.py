"""benchmarks/stop_rule.py chooses the soonest-stopping rule that keeps every success, over patience and tolerance."""

import importlib.util
import json
import os

_PATH = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "stop_rule.py")
_spec = importlib.util.spec_from_file_location("stop_rule", _PATH)
stop_rule = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stop_rule)


def _record(task, changes, iterations=600):
    """A vRRT record grown with the rule off: ``changes`` are (iteration, best loss, error) rows."""
    error = changes[-1][2]
    return {"schema": "vrrt-bench-run/1", "task_id": task, "method": "vrrt", "robot": "panda", "bin": 1.0, "seed": 0, "kind": "motion", "path_free": True, "iterations": iterations,
            "success": error < 0.05, "mean_joint_error": error, "seconds_per_iteration": 0.01,
            "image_size": 32, "device": "test", "changes": [list(c) for c in changes]}


def test_longer_patience_is_chosen_when_a_success_comes_after_a_plateau(tmp_path):
    # Task a converges at once. Task b plateaus for 150 iterations, then drops 10 % and succeeds:
    # any rule with patience 100 stops it on the plateau, so only patience 200 keeps both successes.
    a = _record("a", [(0, 1.0, 0.9), (10, 0.5, 0.01)])
    b = _record("b", [(0, 1.0, 0.9), (20, 0.6, 0.5), (170, 0.54, 0.02)])
    path = tmp_path / "runs.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in (a, b)))
    assert stop_rule.main(["--results", str(path), "--patience", "100,200", "--tolerances", "0.001,0.2",
                           "--min-successes", "1", "--out", str(tmp_path), "--tag", "t"]) == 0
    with open(tmp_path / "stop_rule_t.json") as f:
        data = json.load(f)
    # 0.2 over 200 fires on b at iteration 200 (the 10 % drop is under 20 %) but after its success:
    # both succeed and it stops sooner than 0.001 over 200, which waits until 370 on b.
    assert data["chosen"] == {"patience": 200, "stop_tolerance": 0.2}
    rel = data["results"]["vrrt"]["relative"]
    assert rel["100/0.001"]["n_success"] == 1 and rel["200/0.001"]["n_success"] == 2
    assert rel["200/0.2"]["iteration"] < rel["200/0.001"]["iteration"]


def test_nothing_is_chosen_when_every_rule_loses_a_success():
    results = {"vrrt": {"full": {"n_success": 2, "n": 2},
                        "relative": {"100/0.01": {"n_success": 1, "iteration": 100.0}}}}
    assert stop_rule.choose(results, [(100, 0.01)], max_loss=0, min_successes=1) is None
    assert stop_rule.choose(results, [(100, 0.01)], max_loss=1, min_successes=1) == (100, 0.01)


def test_evaluate_marks_the_given_rule_without_choosing(tmp_path):
    b = _record("b", [(0, 1.0, 0.9), (20, 0.6, 0.5), (170, 0.54, 0.02)])
    path = tmp_path / "runs.jsonl"
    path.write_text(json.dumps(b) + "\n")
    stop_rule.main(["--results", str(path), "--patience", "200", "--tolerances", "0.2", "--evaluate", "100/0.001",
                    "--out", str(tmp_path), "--tag", "h"])
    with open(tmp_path / "stop_rule_h.json") as f:
        data = json.load(f)
    assert data["evaluated"] == {"patience": 100, "stop_tolerance": 0.001} and "chosen" not in data
    assert data["results"]["vrrt"]["relative"]["100/0.001"]["n_success"] == 0  # stopped on the plateau
