"""benchmarks/polish_stop.py: what a stall rule replayed on a recorded descent costs, and the table it writes."""

import importlib.util
import json
import os
import sys

import numpy as np

_DIR = os.path.join(os.path.dirname(__file__), "..", "benchmarks")
sys.path.insert(0, _DIR)  # the script imports demo_rate.parse_seeds, as when run from benchmarks/
_spec = importlib.util.spec_from_file_location("polish_stop", os.path.join(_DIR, "polish_stop.py"))
polish_stop = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(polish_stop)


def _curve(losses, errors):
    return dict(robot="panda", seed=20, start="plain", losses=list(losses), errors=list(errors), search_seconds=1.0)


def test_a_plateau_then_a_late_drop_costs_what_the_rule_gives_up():
    # 1.0 down to 0.5 by step 10, flat until step 80, then 0.45 at step 90: patience 20 stops on the
    # plateau (at step 30) and misses the drop; patience 100 waits for it and stops only at the end.
    losses = np.concatenate([np.linspace(1.0, 0.5, 11), np.full(80, 0.5), np.full(20, 0.45)])
    errors = np.where(losses > 0.46, 0.03, 0.01)
    curve = _curve(losses, errors)
    steps, loss_ratio, error_excess = polish_stop.stop_effect(curve, 1e-3, 20)
    assert steps == 31 and abs(loss_ratio - 0.5 / 0.45) < 1e-9 and abs(error_excess - 0.02) < 1e-9
    steps, loss_ratio, error_excess = polish_stop.stop_effect(curve, 1e-3, 100)
    assert steps == len(losses) and loss_ratio == 1.0 and error_excess == 0.0


def test_the_table_names_every_rule_and_descent(tmp_path):
    curves = [_curve(np.linspace(1.0, 0.5, 60), np.linspace(0.1, 0.01, 60)),
              _curve(np.full(60, 0.3), np.full(60, 0.02))]
    meta = polish_stop.stamp(dict(robots="panda", seeds="20", refine="RefineConfig()"))
    polish_stop.write(curves, meta, str(tmp_path / "polish_stop_t"))
    md = (tmp_path / "polish_stop_t.md").read_text()
    for tol in polish_stop.TOLERANCES:
        assert f"| {tol:g} |" in md
    assert md.count("| panda | 20 | plain |") == 2
    with open(tmp_path / "polish_stop_t.json") as f:
        assert len(json.load(f)["curves"]) == 2
