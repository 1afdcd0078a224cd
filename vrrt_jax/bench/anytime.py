"""Anytime records and failure classes of benchmark results.

Every planner keeps an answer at each iteration: vRRT its best node, the
descent baselines their current iterate. ``runner`` returns that answer's
configuration and loss for every iteration (``Out.trace_q``,
``Out.trace_loss``) and this module turns them into what a record keeps:

* ``anytime``: the answer's mean joint error, loss and elapsed time at fixed
  iteration ``CHECKPOINTS`` (up to the run's own iterations) and at the stop.
  One run then gives the success rate against iterations and against seconds
  (``success_curve``), as the report tabulates and plots it.
* ``changes`` (vRRT): every iteration at which the best node changed, with its
  loss and error, so that any stop rule can be replayed on the record
  (``replay_stop``; the trajectory does not depend on when it stops).
* ``trace`` (descent baselines run with the stop rule off): the loss and
  error of every iterate, for the same replay (a descent run's answer changes
  at every iteration, so this is kept only where a replay is the point).

Elapsed time is an estimate: a batch's planning time spread evenly over its
iterations (``seconds_per_iteration``: batch seconds / the batch's most
iterations / problems in the batch), the same amortisation as a record's
``seconds``.

A failed task gets one ``failure`` class:

* ``collision``: the path collides (the planner's checker);
* ``model``: the true goal's loss under our Gaussians is above the final
  node's, so the model prefers the wrong pose (no search can fix it);
* ``search``: the true goal's loss is below the final node's: a better
  configuration existed and the search did not find it. The record's
  ``stop_reason`` says whether the search stalled (converged), hit the
  iteration limit or filled its tree.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from vrrt_jax.metrics import is_success
from vrrt_jax.planning import stopping

CHECKPOINTS = (25, 50, 100, 200, 400, 800, 1600)
FAILURES = ("collision", "model", "search")
_DIGITS = 6  # significant digits kept of losses and errors


def _round(x: float) -> float:
    return float(f"{float(x):.{_DIGITS}g}")


def joint_errors(trace_q: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
    """[L] mean absolute joint error of each row of ``trace_q`` [L, d]."""
    return np.mean(np.abs(np.asarray(trace_q, np.float64) - np.asarray(q_goal, np.float64)), axis=-1)


def anytime_entries(trace_q, trace_loss, points: int, iterations: int, q_goal, seconds_per_iteration: float) -> dict:
    """The anytime record: {"iteration", "error", "loss", "seconds"} lists at the
    checkpoints the run reached, then at its stop (``iterations``)."""
    points = int(points)
    if points <= 0:
        return {}
    errors = joint_errors(np.asarray(trace_q)[:points], q_goal)
    losses = np.asarray(trace_loss, np.float64)[:points]
    last = min(int(iterations), points - 1)
    its = [c for c in CHECKPOINTS if c < last] + [last]
    return {
        "iteration": its,
        "error": [_round(errors[t]) for t in its],
        "loss": [_round(losses[t]) for t in its],
        "seconds": [_round(t * seconds_per_iteration) for t in its],
    }


def change_points(trace_q, trace_loss, points: int, q_goal) -> list[list[float]]:
    """[[iteration, loss, error], ...] at iteration 0 and wherever the answer changed."""
    points = int(points)
    if points <= 0:
        return []
    q = np.asarray(trace_q, np.float64)[:points]
    losses = np.asarray(trace_loss, np.float64)[:points]
    moved = np.r_[True, np.any(q[1:] != q[:-1], axis=-1) | (losses[1:] != losses[:-1])]
    errors = joint_errors(q, q_goal)
    return [[int(t), _round(losses[t]), _round(errors[t])] for t in np.flatnonzero(moved)]


def full_trace(trace_q, trace_loss, points: int, q_goal) -> dict:
    """{"loss": [...], "error": [...]} of every row (a descent run's iterates)."""
    points = int(points)
    errors = joint_errors(np.asarray(trace_q)[:points], q_goal)
    return {"loss": [float(f"{x:.5g}") for x in np.asarray(trace_loss, np.float64)[:points]],
            "error": [float(f"{x:.5g}") for x in errors]}


def failure_class(success: bool, path_free: bool, final_loss: float, goal_loss: float | None) -> str | None:
    """One of ``FAILURES`` for a failed task, None for a success (see the module docstring)."""
    if success:
        return None
    if not path_free:
        return "collision"
    if goal_loss is None or not np.isfinite(goal_loss):
        return "search"
    return "model" if goal_loss > final_loss else "search"


# ------------------------------------------------------------------ reading records


def _answer_at(record: dict, iteration: int) -> tuple[float, float] | None:
    """(error, seconds) of the record's answer after ``iteration`` (the stop's if it stopped before)."""
    a = record.get("anytime") or {}
    its = a.get("iteration") or []
    if not its:
        return None
    if iteration >= its[-1]:
        return a["error"][-1], a["seconds"][-1]
    for t, e, s in zip(its, a["error"], a["seconds"]):
        if t == iteration:
            return e, s
    return None  # not a checkpoint of this record


def success_at(record: dict, iteration: int) -> bool | None:
    """Whether the record would count as a success had it stopped after ``iteration``.

    Motion tasks also need the final path to be collision-free; every path in
    a vRRT tree or of a descent run is checked edge by edge, so the record's
    ``path_free`` stands for the shorter runs too.
    """
    got = _answer_at(record, iteration)
    if got is None:
        return None
    return is_success(record.get("kind") != "motion" or record.get("path_free", True), got[0])


def success_curve(records: Sequence[dict], budgets: Iterable[int] = CHECKPOINTS) -> dict:
    """{"iterations": [...], "sr": [% at each budget], "seconds": [mean seconds], "n": tasks}.

    Records whose run stopped earlier count with their final answer (a budget
    past the stop buys nothing more).
    """
    out = {"iterations": [], "sr": [], "seconds": [], "n": len(records)}
    for b in budgets:
        vals = [(success_at(r, b), _answer_at(r, b)) for r in records]
        vals = [(ok, got) for ok, got in vals if ok is not None]
        if not vals or len(vals) < len(records):
            continue
        out["iterations"].append(int(b))
        out["sr"].append(100.0 * sum(ok for ok, _ in vals) / len(vals))
        out["seconds"].append(float(np.mean([got[1] for _, got in vals])))
    return out


def best_loss_curve(record: dict, iterations: int | None = None) -> np.ndarray:
    """[T + 1] best loss after each iteration, rebuilt from the record's ``changes``."""
    changes = record.get("changes") or []
    if not changes:
        raise ValueError(f"record {record.get('task_id')}/{record.get('method')} has no 'changes' to replay")
    T = int(record["iterations"]) if iterations is None else int(iterations)
    out = np.empty(T + 1)
    for (t, loss, _), nxt in zip(changes, list(changes[1:]) + [[T + 1, None, None]]):
        out[int(t): min(int(nxt[0]), T + 1)] = loss
    return out


def replayable(record: dict) -> bool:
    return bool(record.get("changes") or record.get("trace"))


def replay_stop(record: dict, tolerance: float, patience: int, relative: bool = True) -> dict:
    """What a run with another stop rule would have returned: {"iteration", "error", "success", "seconds"}.

    Exact for the stop iteration and the answer there (vRRT's tree, like a
    descent run, grows the same way whatever the rule: a run with the rule off
    holds every shorter run); the elapsed time is the record's per-iteration
    estimate. vRRT's rule watches the best loss; the descent baselines' the
    lowest loss so far (relative) or the iterate's loss (absolute), as
    ``planning.baselines`` does.
    """
    T = int(record["iterations"])
    if record.get("changes"):
        stop = stopping.replay(best_loss_curve(record), tolerance, patience, relative)
        t = T if stop is None else min(stop, T)
        error = None
        for it, _, e in record["changes"]:
            if it <= t:
                error = e
    elif record.get("trace"):
        losses = np.asarray(record["trace"]["loss"], np.float64)
        watched = np.minimum.accumulate(losses) if relative else losses
        stop = stopping.replay(watched, tolerance, patience, relative)
        t = min(T if stop is None else stop, len(losses) - 1)
        error = record["trace"]["error"][t]
    else:
        raise ValueError(f"record {record.get('task_id')}/{record.get('method')} has nothing to replay")
    per_it = record.get("seconds_per_iteration") or 0.0
    ok = is_success(record.get("kind") != "motion" or record.get("path_free", True), error)
    return {"iteration": t, "error": error, "success": ok, "seconds": t * per_it}
