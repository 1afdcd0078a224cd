"""The benchmark report (``vrrt bench report``): the paper's tables from result files.

Reads ``vrrt bench run`` records (JSONL, ``results.SCHEMA``), by default every
results file under ``benchmarks/results/``, and writes markdown tables in the
paper's layout with the paper's numbers (``paper.py``) in rows marked
"paper" right below ours, plus success-rate-by-bin plots:

* Tab. 1: motion planning SR / Time / PL per bin and average, per robot and method;
* Tab. 2: pose reconstruction SR / mean joint error / PSNR;
* Tab. 5: noisy goal hint; Fig. 6: the r and eta ablations (the paper has
  plots only: no paper rows but the default setting's); Tab. S1 (frontier
  strategies), Tab. S2 (optimizer states), Tab. 4 (beta1 / beta2);
* Tab. S3: RRT* path length to each method's recovered goals;
* success against budget: each method's SR after 25, 50, ... iterations and
  the mean seconds to get there (``bench.anytime``), beside the paper's SR and
  time, as a table and as plots (SR against iterations and against seconds);
* failure classes: why the failed tasks failed (collision; model: the goal's
  loss is above the final node's; search, by stop reason).

The same (task, method, seed) found in several files counts once (the last
file read wins; ``load_records`` says how many were dropped).
"""

from __future__ import annotations

import glob
import json
import os
from typing import Iterable, Sequence

from vrrt_jax.bench import anytime, metrics, paper
from vrrt_jax.bench import methods as M
from vrrt_jax.bench.results import SCHEMA, read_results

BIN_KEYS = paper.BINS
ROBOT_ORDER = ("panda", "ur5e", "ur5e_robotiq", "fetch")


def default_results_dir() -> str:
    """``benchmarks/results`` of the source checkout (else of the working folder)."""
    here = os.path.dirname(os.path.abspath(__file__))
    repo = os.path.abspath(os.path.join(here, "..", "..", "benchmarks", "results"))
    return repo if os.path.isdir(repo) else os.path.join(os.getcwd(), "benchmarks", "results")


def _is_results_file(path: str) -> bool:
    try:
        with open(path) as f:
            for line in f:
                if line.strip():
                    rec = json.loads(line)
                    return isinstance(rec, dict) and rec.get("schema") == SCHEMA
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return False
    return False


def find_results(paths: Sequence[str] | None = None) -> list[str]:
    """Results files among ``paths`` (files or folders searched recursively)."""
    paths = [default_results_dir()] if not paths else list(paths)
    files = []
    for p in paths:
        if os.path.isdir(p):
            files += [f for f in sorted(glob.glob(os.path.join(p, "**", "*.jsonl"), recursive=True)) if _is_results_file(f)]
        elif os.path.isfile(p):
            if not _is_results_file(p):
                raise ValueError(f"--results: {p!r} is not a {SCHEMA} results file")
            files.append(p)
        else:
            raise ValueError(f"--results: {p!r} does not exist")
    return files


def load_records(paths: Sequence[str] | None = None, *, device: str | None = None) -> tuple[list[dict], dict]:
    """All records of the results files (deduplicated), and notes about them."""

    files = find_results(paths)
    if not files:
        where = ", ".join(paths) if paths else default_results_dir()
        raise ValueError(f"--results: no {SCHEMA} results files found in {where}")
    keyed: dict[tuple, dict] = {}
    n_read = 0
    found = set()
    for f in files:
        for r in read_results(f, "--results"):
            found.add(str(r.get("device")))
            if device is not None and r.get("device") != device:
                continue
            n_read += 1
            keyed[(r["task_id"], r["method"], int(r.get("seed", 0)))] = dict(r, _file=f)
    if not keyed:
        raise ValueError(f"--device: no records of device {device!r} (the results have: {', '.join(sorted(found))})")
    records = list(keyed.values())
    # One table row is one (method, robot) under one setting: refuse to average runs of other settings
    # (image size, stop rule, model, ...), as the runner refuses to resume into them.
    hashes: dict[tuple, dict] = {}
    for r in records:
        if r.get("settings_hash") is not None:
            hashes.setdefault((r["method"], r["robot"]), {}).setdefault(r["settings_hash"], r.get("_file"))
    for (method, robot), by_hash in sorted(hashes.items()):
        if len(by_hash) > 1:
            where = "; ".join(f"{h} in {f}" for h, f in by_hash.items())
            raise ValueError(f"--results: records of {method} on {robot} have {len(by_hash)} different settings ({where}); "
                             "report them separately (--results FILE) or move the other runs out of the folder")
    for r in records:
        r.pop("_file", None)
    devices = sorted({str(r.get("device")) for r in records})
    return records, {"files": files, "read": n_read, "duplicates_dropped": n_read - len(records), "devices": devices}


# ------------------------------------------------------------------ formatting


def _fmt(v, digits: int) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _row(cells: Iterable) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _header(first: Sequence[str]) -> list[str]:
    cols = list(first) + list(BIN_KEYS) + ["Avg.", "n"]
    return [_row(cols), _row(["---"] * len(cols))]


DIGITS = {"sr": 1, "time_s": 2, "pl": 2, "error": 3, "psnr": 2, "psnr_mujoco": 2}
METRIC_LABEL = {"sr": "SR", "time_s": "Time", "pl": "PL", "error": "Error", "psnr": "PSNR",
                "psnr_mujoco": "PSNR (MuJoCo)"}


def _cells(summary_m: dict | None, metric: str) -> tuple[list[str], str]:
    """Per-bin values, then Avg. (mean over bins), of one method's summary."""
    if not summary_m:
        return ["–"] * (len(BIN_KEYS) + 1), "0"
    vals = [summary_m.get(b, {}).get(metric) for b in BIN_KEYS]
    avg = summary_m.get("avg", {}).get(metric)
    ns = [summary_m.get(b, {}).get("n", 0) for b in BIN_KEYS]
    n = "/".join(str(x) for x in ns)
    return [_fmt(v, DIGITS[metric]) for v in vals] + [_fmt(avg, DIGITS[metric])], n


def _paper_cells(values: Sequence[float] | None, metric: str) -> list[str]:
    if values is None:
        return ["–"] * (len(BIN_KEYS) + 1)
    return [_fmt(v, DIGITS[metric]) for v in values]


def _full_summary(records: Sequence[dict], kind: str) -> dict:
    """summarize(full) plus psnr_mujoco per cell."""
    out = metrics.summarize(records, kind, full=True)
    grouped = metrics.group(records, kind)
    for robot, ms in out.items():
        for method, bins in ms.items():
            per_bin = []
            for b, rs in grouped[robot][method].items():
                v = metrics._mean([r.get("psnr_mujoco") for r in rs])
                bins[b]["psnr_mujoco"] = v
                per_bin.append(v)
            bins["avg"]["psnr_mujoco"] = metrics._mean(per_bin)
    return out


def _robots(summary: dict) -> list[str]:
    return [r for r in ROBOT_ORDER if r in summary] + sorted(r for r in summary if r not in ROBOT_ORDER)


def _label(method: str) -> str:
    m = M.METHODS.get(method)
    return m.label if m is not None and m.label else method


# --------------------------------------------------------------------- tables


def table1(records: Sequence[dict]) -> str:
    s = _full_summary(records, "motion")
    lines = ["### Tab. 1: visual-goal motion planning",
             "",
             "SR (%) over all tasks; Time (s, amortised per task of a batch) and PL (rad) over successful tasks; "
             "Avg. = mean over bins; n = tasks per bin. Rows marked *paper* are the paper's numbers "
             "(Tab. 1 of visual-rrt.tex, RTX 4090), not ours.",
             ""]
    lines += _header(["Robot", "Method", "Metric"])
    any_rows = False
    for robot in _robots(s) or []:
        # + RRT* to the true goal (a reference) and our extensions, each its own row, if run
        for method in M.TABLE1_METHODS + ("rrt_star",) + M.EXTENSION_METHODS:
            if method not in s[robot]:
                continue
            any_rows = True
            for metric in ("sr", "time_s", "pl"):
                vals, n = _cells(s[robot][method], metric)
                lines.append(_row([paper.ROBOT_LABELS.get(robot, robot), _label(method), METRIC_LABEL[metric], *vals, n]))
                pv = paper.TABLE1.get(robot, {}).get(method, {}).get(metric)
                if pv is not None:
                    lines.append(_row(["", "", f"{METRIC_LABEL[metric]} *paper*", *_paper_cells(pv, metric), ""]))
    if not any_rows:
        return ""
    return "\n".join(lines) + "\n"


def table2(records: Sequence[dict]) -> str:
    s = _full_summary(records, "pose")
    lines = ["### Tab. 2: visual-goal pose reconstruction (no obstacles)",
             "",
             "SR (%): mean joint error < 0.05 rad; Error: mean absolute joint error (rad) and PSNR (dB, robot "
             "Gaussians at the final q vs the goal image) over all tasks; PSNR (MuJoCo): MuJoCo's render at the "
             "final q vs the goal image. Rows marked *paper* are the paper's (Tab. 2), not ours.",
             ""]
    lines += _header(["Robot", "Method", "Metric"])
    any_rows = False
    for robot in _robots(s):
        for method in M.TABLE2_METHODS + tuple(m for m in sorted(s[robot]) if m not in M.TABLE2_METHODS):
            if method not in s[robot]:
                continue
            any_rows = True
            for metric in ("sr", "error", "psnr", "psnr_mujoco"):
                vals, n = _cells(s[robot][method], metric)
                lines.append(_row([paper.ROBOT_LABELS.get(robot, robot), _label(method), METRIC_LABEL[metric], *vals, n]))
                pv = paper.TABLE2.get(robot, {}).get(method, {}).get(metric)
                if pv is not None:
                    lines.append(_row(["", "", f"{METRIC_LABEL[metric]} *paper*", *_paper_cells(pv, metric), ""]))
    return "\n".join(lines) + "\n" if any_rows else ""


def sr_table(records: Sequence[dict], rows: Sequence[tuple[str, str]], title: str, note: str, paper_rows: dict,
             robot: str, first: str = "Setting") -> str:
    """Success rates per bin of several methods on one robot (the ablation tables)."""
    s = _full_summary(records, "motion").get(robot, {})
    if not any(m in s for m, _ in rows if m != "vrrt"):  # the default alone is Tab. 1, not an ablation
        return ""
    lines = [f"### {title} ({paper.ROBOT_LABELS.get(robot, robot)})", "", note, ""]
    lines += _header([first, "Metric"])
    for method, label in rows:
        vals, n = _cells(s.get(method), "sr")
        lines.append(_row([label, "SR", *vals, n]))
        pv = paper_rows.get(method)
        if pv is not None:
            lines.append(_row(["", "SR *paper*", *_paper_cells(pv, "sr"), ""]))
    return "\n".join(lines) + "\n"


def table_s3(records: Sequence[dict]) -> str:
    """RRT* path length to each method's recovered goals, over tasks where the
    method succeeded and RRT* reached the recovered goal."""
    by_key = {(r["task_id"], r["method"], int(r.get("seed", 0))): r for r in records}
    rows_out = []
    for robot in ROBOT_ORDER + tuple(sorted({r["robot"] for r in records} - set(ROBOT_ORDER))):
        for method, label in M.S3_ROWS:
            rs = []
            for r in records:
                if r["robot"] != robot or r["method"] != method or r.get("kind") != "motion":
                    continue
                if not r.get("goal_reached"):
                    continue
                if method == "dr_robot_rrt_star":
                    ok = r.get("success")
                else:
                    src = by_key.get((r["task_id"], r.get("source", "vrrt"), int(r.get("seed", 0))))
                    ok = src is not None and src.get("success")
                if ok:
                    rs.append(dict(r, success=True))
            if not rs and not any(r["robot"] == robot and r["method"] == method for r in records):
                continue
            cells = {b: metrics.cell(v) for b, v in metrics.group(rs)[robot][method].items()} if rs else {}
            summ = {**cells, "avg": metrics.average(cells.values())} if cells else {}
            vals, n = _cells(summ, "pl")
            rows_out.append(_row([paper.ROBOT_LABELS.get(robot, robot), label, *vals, n]))
            pv = paper.TABLE_S3.get(robot, {}).get(method)
            if pv is not None:
                rows_out.append(_row(["", f"{label} *paper*", *_paper_cells(pv, "pl"), ""]))
    if not rows_out:
        return ""
    lines = ["### Tab. S3: RRT* path length (rad) to each method's recovered goals", "",
             "Over tasks where the method succeeded and RRT* reached its recovered goal (w/ Dr.Robot goal: "
             "Dr.Robot + RRT*'s successes; w/ vRRT goal: method rrt_star_to_vrrt on vRRT's successes); n = such "
             "tasks per bin. Rows marked *paper* are the paper's (Tab. S3), not ours.", ""]
    lines += _header(["Robot", "RRT*"])
    return "\n".join(lines + rows_out) + "\n"


def anytime_table(records: Sequence[dict]) -> str:
    """SR (%) and mean seconds after each iteration budget, per robot, method and bin."""
    lines = []
    for kind, methods_, ptable in (("motion", M.TABLE1_METHODS + M.EXTENSION_METHODS, paper.TABLE1),
                                   ("pose", M.TABLE2_METHODS + M.EXTENSION_METHODS, paper.TABLE2)):
        grouped = metrics.group(records, kind)
        for robot in [r for r in ROBOT_ORDER if r in grouped] + sorted(set(grouped) - set(ROBOT_ORDER)):
            for method in [m for m in methods_ if m in grouped[robot]]:
                bins = grouped[robot][method]
                curves = {b: anytime.success_curve(rs) for b, rs in bins.items()}
                budgets = sorted({t for c in curves.values() for t in c["iterations"]})
                if not budgets:
                    continue
                if not lines:
                    lines = ["### Success against budget", "",
                             "SR (%) had each run stopped after that many iterations (a run that stopped earlier "
                             "counts with its final answer), and below it the mean seconds per task to get there "
                             "(amortised over a batch). *paper*: the paper's SR and Time at its own stop rule.", ""]
                cols = ["Robot", "Method", "Bin", "n"] + [f"{t} it" for t in budgets] + ["at stop", "*paper* SR / Time"]
                lines += [f"{kind} tasks, {paper.ROBOT_LABELS.get(robot, robot)}, {_label(method)}:", "", _row(cols),
                          _row(["---"] * len(cols))]
                ps = ptable.get(robot, {}).get(method, {})
                for b in sorted(bins, key=float):
                    c = curves[b]
                    by_t = dict(zip(c["iterations"], zip(c["sr"], c["seconds"])))
                    final = metrics.cell(bins[b])
                    i = BIN_KEYS.index(b) if b in BIN_KEYS else None
                    psr = ps.get("sr", [None] * 6)[i] if i is not None else None
                    ptime = ps.get("time_s", [None] * 6)[i] if i is not None else None
                    pcell = "–" if psr is None else f"{psr:.1f} / {_fmt(ptime, 2)}"
                    sr_cells = [_fmt(by_t[t][0], 1) if t in by_t else "–" for t in budgets]
                    s_cells = [_fmt(by_t[t][1], 2) + " s" if t in by_t else "" for t in budgets]
                    mean_s = metrics._mean([r.get("seconds") for r in bins[b]])
                    lines.append(_row([paper.ROBOT_LABELS.get(robot, robot), _label(method), b, final["n"], *sr_cells,
                                       _fmt(final["sr"], 1), pcell]))
                    lines.append(_row(["", "", "", "", *s_cells, _fmt(mean_s, 2) + " s", ""]))
                lines.append("")
    return "\n".join(lines) + "\n" if lines else ""


FAILURE_COLUMNS = (("collision", "collision"), ("model", "model"), ("search:converged", "search (stalled)"),
                   ("search:max_iterations", "search (iteration limit)"), ("search:capacity", "search (full tree)"),
                   ("search:goal_reached", "search (explicit goal reached)"))


def failure_table(records: Sequence[dict]) -> str:
    """Counts of each failure class per robot, method and bin (records with a ``failure`` field)."""
    rows = []
    for kind in ("motion", "pose"):
        grouped = metrics.group([r for r in records if "failure" in r], kind)
        for robot in [r for r in ROBOT_ORDER if r in grouped] + sorted(set(grouped) - set(ROBOT_ORDER)):
            for method in sorted(grouped[robot]):
                for b, rs in sorted(grouped[robot][method].items(), key=lambda kv: float(kv[0])):
                    counts = {key: 0 for key, _ in FAILURE_COLUMNS}
                    for r in rs:
                        f = r.get("failure")
                        if f == "search":
                            f = f"search:{r.get('stop_reason')}"
                        if f in counts:
                            counts[f] += 1
                    n_fail = sum(1 for r in rs if not r.get("success"))
                    rows.append(_row([kind, paper.ROBOT_LABELS.get(robot, robot), _label(method), b, len(rs), n_fail,
                                      *(counts[k] for k, _ in FAILURE_COLUMNS)]))
    if not rows:
        return ""
    cols = ["Kind", "Robot", "Method", "Bin", "n", "failed"] + [label for _, label in FAILURE_COLUMNS]
    return "\n".join(["### Failure classes", "",
                      "Why failed tasks failed: *model*: the true goal's loss under our Gaussians is above the final "
                      "configuration's (the model prefers the wrong pose); *search*: it is below (a better "
                      "configuration existed), by the run's stop reason; *collision*: the path collides.", "",
                      _row(cols), _row(["---"] * len(cols)), *rows]) + "\n"


def build_report(records: Sequence[dict], notes: dict | None = None, *, ablation_robot: str = "ur5e") -> str:
    parts = ["# vrrt_jax benchmark report", ""]
    if notes:
        parts += [f"Results files: {', '.join(os.path.relpath(f) for f in notes['files'])}; devices: "
                  f"{', '.join(notes['devices'])}; {notes['read']} records read, {notes['duplicates_dropped']} "
                  "duplicates dropped.", ""]
    r = ablation_robot
    ablation_note = "SR (%) over all tasks; n = tasks per bin."
    sections = [
        table1(records),
        table2(records),
        sr_table(records, M.HINT_ROWS, "Tab. 5: noisy goal hint", ablation_note + " Hint q_goal + N(0, std^2 I), "
                 f"hint_ratio {M.HINT_RATIO}. Rows marked *paper*: Tab. 5, not ours.", paper.TABLE5, r, "Noise std."),
        sr_table(records, M.R_ROWS, "Fig. 6a: exploration ratio r", ablation_note + " The paper plots this ablation "
                 "(no numbers); its default row is Tab. 1's UR5e vRRT.", {"vrrt": paper.DEFAULT_UR5E_SR}, r),
        sr_table(records, M.ETA_ROWS, "Fig. 6b: frontier ratio eta", ablation_note + " The paper plots this ablation "
                 "(no numbers); its default row is Tab. 1's UR5e vRRT.", {"vrrt": paper.DEFAULT_UR5E_SR}, r),
        sr_table(records, M.S1_ROWS, "Tab. S1: frontier sampling strategies", ablation_note +
                 " Rows marked *paper*: Tab. S1, not ours.", paper.TABLE_S1, r, "Frontier sampling"),
        sr_table(records, M.S2_ROWS, "Tab. S2: inherited optimizer state", ablation_note + " Momentum as the paper's "
                 "Eq. (S1) (step alpha (1 - mu) on optax.trace). Rows marked *paper*: Tab. S2, not ours.",
                 paper.TABLE_S2, r, "Inherited optimizer state"),
        sr_table(records, M.BETA_ROWS, "Tab. 4: Adam moments", ablation_note + " Rows marked *paper*: Tab. 4, not ours.",
                 paper.TABLE_BETA, r, "beta1, beta2"),
        table_s3(records),
        anytime_table(records),
        failure_table(records),
    ]
    body = [s for s in sections if s]
    if not body:
        return "\n".join(parts + ["No records match any table."]) + "\n"
    return "\n".join(parts) + "\n" + "\n".join(body)


def tab1_json(records: Sequence[dict], kind: str = "motion") -> dict:
    """``{robot: {method: {bin: {"sr": %, "time_s": mean, "pl": mean, "n": tasks}}}}``."""
    return metrics.summarize(records, kind)


def write_plots(records: Sequence[dict], out_dir: str, *, ablation_robot: str = "ur5e") -> list[str]:
    """Success rate by bin: per robot for Tab. 1 and Tab. 2 methods, and the r / eta ablations."""
    from vrrt_jax.viz.plots import plot_success_by_bin, plot_success_curves  # matplotlib: only when plots are asked for

    files = []
    for kind, methods_, tag in (("motion", M.TABLE1_METHODS + M.EXTENSION_METHODS, "motion"),
                                ("pose", M.TABLE2_METHODS + M.EXTENSION_METHODS, "pose")):
        s = metrics.summarize(records, kind)
        for robot in _robots(s):
            data = {_label(m): {b: c["sr"] for b, c in s[robot][m].items()} for m in methods_ if m in s[robot]}
            if data:
                path = os.path.join(out_dir, f"sr_by_bin_{tag}_{robot}.png")
                files.append(plot_success_by_bin(data, path, title=f"{paper.ROBOT_LABELS.get(robot, robot)}: {tag} SR by bin"))
    for kind, methods_, ptable in (("motion", M.TABLE1_METHODS, paper.TABLE1), ("pose", M.TABLE2_METHODS, paper.TABLE2)):
        grouped = metrics.group(records, kind)
        for robot in _robots(grouped):
            curves = {}
            for m in methods_:
                for b, rs in grouped[robot].get(m, {}).items():
                    c = anytime.success_curve(rs)
                    if c["iterations"]:
                        i = BIN_KEYS.index(b) if b in BIN_KEYS else None
                        ps = ptable.get(robot, {}).get(m, {})
                        c["paper_sr"] = ps.get("sr", [None] * 6)[i] if i is not None else None
                        c["paper_time"] = ps.get("time_s", [None] * 6)[i] if i is not None else None
                        curves[(_label(m), b)] = c
            if curves:
                path = os.path.join(out_dir, f"sr_by_budget_{kind}_{robot}.png")
                files.append(plot_success_curves(curves, path, title=f"{paper.ROBOT_LABELS.get(robot, robot)}: "
                                                 f"{kind} SR against budget"))
    s = metrics.summarize(records, "motion").get(ablation_robot, {})
    for tag, rows in (("r", M.R_ROWS), ("eta", M.ETA_ROWS)):
        data = {label: {b: c["sr"] for b, c in s[m].items()} for m, label in rows if m in s}
        if len(data) > 1:
            path = os.path.join(out_dir, f"sr_by_bin_{tag}_{ablation_robot}.png")
            files.append(plot_success_by_bin(data, path, title=f"{paper.ROBOT_LABELS.get(ablation_robot, ablation_robot)}: {tag} ablation"))
    return files
