"""Anytime records (bench.anytime): checkpoints, best-node changes, replays of the stop rule, success curves."""

import numpy as np
import pytest

from vrrt_jax.bench import anytime
from vrrt_jax.planning import stopping


def _trace(n=300, seed=0, d=3):
    """A best-node trace that improves in steps: (trace_q [n+1, d], trace_loss [n+1], q_goal)."""
    rng = np.random.default_rng(seed)
    q_goal = rng.normal(size=d)
    q, loss = rng.normal(size=d) + q_goal, 1.0
    qs, losses = [], []
    for t in range(n + 1):
        if t and rng.uniform() < 0.1:
            q = q_goal + 0.8 * (q - q_goal)
            loss *= 0.8
        qs.append(q.copy())
        losses.append(loss)
    return np.asarray(qs, np.float32), np.asarray(losses, np.float32), q_goal


def test_checkpoints_and_changes_describe_the_trace():
    q, loss, goal = _trace()
    a = anytime.anytime_entries(q, loss, len(q), 300, goal, 0.01)
    assert a["iteration"] == [25, 50, 100, 200, 300]
    err = np.mean(np.abs(q.astype(np.float64) - goal), axis=1)
    assert a["error"] == pytest.approx(err[a["iteration"]], rel=1e-5)
    assert a["seconds"] == pytest.approx([0.25, 0.5, 1.0, 2.0, 3.0])
    ch = anytime.change_points(q, loss, len(q), goal)
    assert ch[0][0] == 0 and all(b[0] > a_[0] for a_, b in zip(ch, ch[1:]))
    record = {"iterations": 300, "changes": ch, "kind": "pose", "seconds_per_iteration": 0.01}
    np.testing.assert_allclose(anytime.best_loss_curve(record), loss, rtol=1e-5)
    # A run that stopped before a checkpoint keeps only the checkpoints it reached and its stop.
    short = anytime.anytime_entries(q, loss, 61, 60, goal, 0.01)
    assert short["iteration"] == [25, 50, 60]


@pytest.mark.parametrize("relative,tol", [(True, 0.05), (False, 1e-3)])
def test_replayed_stop_agrees_with_the_rule(relative, tol):
    q, loss, goal = _trace(seed=1)
    ch = anytime.change_points(q, loss, len(q), goal)
    record = {"iterations": 300, "changes": ch, "kind": "motion", "path_free": True, "seconds_per_iteration": 0.02}
    got = anytime.replay_stop(record, tol, 20, relative)
    want = stopping.replay(loss.astype(np.float64), tol, 20, relative)
    assert got["iteration"] == (300 if want is None else want)
    err = float(np.mean(np.abs(q[got["iteration"]].astype(np.float64) - goal)))
    assert got["error"] == pytest.approx(err, rel=1e-5) and got["seconds"] == pytest.approx(0.02 * got["iteration"])
    assert got["success"] == (err < 0.05)
    # A descent record (every iterate) replays the same way; the relative rule watches the lowest loss so far.
    errs = np.mean(np.abs(q.astype(np.float64) - goal), axis=1)
    trace = {"loss": loss.tolist(), "error": errs.tolist()}
    d = anytime.replay_stop({"iterations": 300, "trace": trace, "kind": "pose"}, tol, 20, relative)
    assert d["iteration"] == got["iteration"]
    with pytest.raises(ValueError, match="nothing to replay"):
        anytime.replay_stop({"iterations": 3, "task_id": "x", "method": "m"}, tol, 20, relative)


def test_success_curve_counts_runs_that_stopped_early_with_their_answer():
    def rec(its, errors, free=True):
        return {"kind": "motion", "path_free": free,
                "anytime": {"iteration": its, "error": errors, "seconds": [0.1 * t for t in its], "loss": errors}}

    records = [rec([25, 50, 100, 130], [0.2, 0.04, 0.03, 0.03]),  # succeeds from 50 on
               rec([25, 40], [0.3, 0.2]),  # stopped at 40, failing
               rec([25, 50, 100, 200], [0.1, 0.06, 0.02, 0.01], free=False)]  # collides: never a success
    c = anytime.success_curve(records, (25, 50, 100, 200))
    assert c["iterations"] == [25, 50, 100, 200] and c["n"] == 3
    assert c["sr"] == pytest.approx([0.0, 100 / 3, 100 / 3, 100 / 3])
    assert c["seconds"][0] == pytest.approx(2.5) and c["seconds"][-1] == pytest.approx((13.0 + 4.0 + 20.0) / 3)


def test_failure_classes():
    assert anytime.failure_class(True, True, 1.0, 2.0) is None
    assert anytime.failure_class(False, False, 1.0, 2.0) == "collision"
    assert anytime.failure_class(False, True, 1.0, 2.0) == "model"  # the goal scores worse than the answer
    assert anytime.failure_class(False, True, 2.0, 1.0) == "search"
    assert anytime.failure_class(False, True, 2.0, float("nan")) == "search"
