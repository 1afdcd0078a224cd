"""Aggregation of benchmark records over tasks (paper Sec. 4), as the paper's tables report them.

Each record's own metrics (success, mean joint error, PSNR) come from
``vrrt_jax.metrics``, the one place of the success rule and PSNR.

Per (robot, method, bin) (``summarize``), as in the paper's tables: SR over all
tasks; Time and PL over successful tasks only; mean joint error and PSNR over
all tasks (Tab. 2); the "Avg." column is the mean of the per-bin values
(that is how the paper's averages come out, e.g. Tab. 1 Franka Dr.Robot Time
(9.08 + 9.67 + 9.57 + 12.41 + 10.52) / 5 = 10.25).
"""

from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Sequence

import numpy as np


def _mean(values: Sequence[float]) -> float | None:
    vals = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def bin_key(b) -> str:
    """Bins as JSON keys: '0.5', '1.0', ..."""
    return f"{float(b):.1f}"


def cell(records: Sequence[dict]) -> dict:
    """Summary of the records of one (robot, method, bin)."""
    n = len(records)
    ok = [r for r in records if r.get("success")]
    return {
        "sr": 100.0 * len(ok) / n if n else None,
        "time_s": _mean([r.get("seconds") for r in ok]),
        "pl": _mean([r.get("path_length") for r in ok]),
        "n": n,
        "n_success": len(ok),
        "error": _mean([r.get("mean_joint_error") for r in records]),
        "psnr": _mean([r.get("psnr") for r in records]),
    }


def average(cells: Iterable[dict], keys=("sr", "time_s", "pl", "error", "psnr")) -> dict:
    """The paper's "Avg." column: the mean over bins of each per-bin value."""
    cells = list(cells)
    out = {k: _mean([c.get(k) for c in cells]) for k in keys}
    out["n"] = sum(c.get("n", 0) for c in cells)
    out["n_success"] = sum(c.get("n_success", 0) for c in cells)
    return out


def group(records: Iterable[dict], kind: str | None = None) -> dict:
    """``{robot: {method: {bin_key: [records]}}}`` (optionally one task kind only)."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in records:
        if kind is not None and r.get("kind") != kind:
            continue
        out[r["robot"]][r["method"]][bin_key(r["bin"])].append(r)
    return out


def summarize(records: Iterable[dict], kind: str | None = "motion", *, full: bool = False) -> dict:
    """``{robot: {method: {bin: {"sr": %, "time_s": mean, "pl": mean, "n": tasks}}}}``.

    With ``full``, each cell also has n_success, error (mean joint error) and
    psnr, and every method an "avg" entry.
    """
    out: dict = {}
    for robot, methods in sorted(group(records, kind).items()):
        out[robot] = {}
        for method, bins in sorted(methods.items()):
            cells = {b: cell(rs) for b, rs in sorted(bins.items(), key=lambda kv: float(kv[0]))}
            if full:
                out[robot][method] = {**cells, "avg": average(cells.values())}
            else:
                out[robot][method] = {b: {k: c[k] for k in ("sr", "time_s", "pl", "n")} for b, c in cells.items()}
    return out
