"""Choose the stop rule's tolerance from runs grown with the rule off.

    python benchmarks/stop_rule.py --results RUN.jsonl [RUN.jsonl ...] [--patience 100,200,300]
                                   [--tolerances 0.001,0.003,...] [--max-loss 0] [--out DIR]

Reads ``vrrt bench run`` records of runs made with ``stop_tolerance=-1`` (the
rule off): vRRT's records keep every change of the best node, the descent
baselines' every iterate (``bench.anytime``). A run with the rule off contains
every shorter run, so ``anytime.replay_stop`` says exactly when each rule
would have fired and what it would have returned. For every method this
tabulates, per patience and tolerance (relative rule, and the paper's absolute
1e-4): the success rate, the mean iteration and the mean seconds at the stop,
against the full budget's success rate.

The choice (printed and recorded): of the relative rules (patience,
tolerance) that lose at most ``--max-loss`` successes to the full budget,
summed over the methods given, the one that stops soonest (smallest mean stop
iteration over all records). Run it on tuning tasks (a dataset made with
another seed), never on the tasks a report shows.

Writes ``benchmarks/results/stop_rule_<tag>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict

import numpy as np

from vrrt_jax.bench import anytime
from vrrt_jax.bench.results import read_results
from vrrt_jax.bench.stamp import markdown_table, stamp, write_results
from vrrt_jax.planning.stopping import PAPER_STOP

TOLERANCES = (0.0001, 0.0003, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


def evaluate(records, tolerances, patiences):
    """{method: {"full": {...}, "relative": {"P/tol": {...}}, "paper": {...}}} over the records."""
    by_method = defaultdict(list)
    for r in records:
        if anytime.replayable(r):
            by_method[r["method"]].append(r)
    out = {}
    for method, rs in sorted(by_method.items()):
        full = {"sr": 100.0 * np.mean([r["success"] for r in rs]), "iteration": float(np.mean([r["iterations"] for r in rs])),
                "seconds": float(np.mean([r["iterations"] * (r.get("seconds_per_iteration") or 0.0) for r in rs])),
                "n": len(rs), "error": float(np.median([r["mean_joint_error"] for r in rs]))}

        def summary(replays):
            return {"sr": 100.0 * np.mean([x["success"] for x in replays]),
                    "iteration": float(np.mean([x["iteration"] for x in replays])),
                    "seconds": float(np.mean([x["seconds"] for x in replays])),
                    "error": float(np.median([x["error"] for x in replays])),
                    "fired": int(sum(x["iteration"] < r["iterations"] for x, r in zip(replays, rs))),
                    "n_success": int(sum(x["success"] for x in replays))}

        rel = {rule_key(p, t): summary([anytime.replay_stop(r, t, p, True) for r in rs])
               for p in patiences for t in tolerances}
        paper = summary([anytime.replay_stop(r, PAPER_STOP["stop_tolerance"], PAPER_STOP["patience"], False) for r in rs])
        out[method] = {"full": {**full, "n_success": int(sum(r["success"] for r in rs))}, "relative": rel,
                       "paper": paper}
    return out


def rule_key(patience: int, tolerance: float) -> str:
    return f"{patience}/{tolerance:g}"


def choose(results, rules, max_loss, min_successes):
    """The rule ``(patience, tolerance)`` of ``rules`` that stops soonest (mean stop iteration over every
    record) among those losing at most ``max_loss`` successes (summed over methods) to the full budget;
    None if the full budget succeeds on fewer than ``min_successes`` tasks (then losing or not losing a
    success or two says nothing about when the search stalls) or no rule qualifies."""
    if sum(m["full"]["n_success"] for m in results.values()) < min_successes:
        return None
    best, best_cost = None, np.inf
    for rule in rules:
        key = rule_key(*rule)
        lost = sum(m["full"]["n_success"] - m["relative"][key]["n_success"] for m in results.values())
        cost = sum(m["relative"][key]["iteration"] * m["full"]["n"] for m in results.values())
        if lost <= max_loss and cost < best_cost:
            best, best_cost = rule, cost
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", nargs="+", required=True)
    p.add_argument("--patience", default="100,200,300", help="comma-separated patiences (iterations)")
    p.add_argument("--tolerances", default=",".join(map(str, TOLERANCES)))
    p.add_argument("--max-loss", type=int, default=0, help="successes the chosen rule may lose, all methods")
    p.add_argument("--min-successes", type=int, default=5,
                   help="choose nothing unless the full budget succeeds on at least this many tasks, all methods")
    p.add_argument("--evaluate", metavar="P/TOL",
                   help="mark this rule (chosen on other tasks) instead of choosing one: held-out tasks")
    p.add_argument("--tag", default="")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    tolerances = sorted(float(x) for x in args.tolerances.split(","))
    patiences = sorted(int(x) for x in args.patience.split(","))
    evaluated = None
    if args.evaluate:
        p_text, t_text = args.evaluate.split("/")
        evaluated = (int(p_text), float(t_text))
        patiences, tolerances = sorted({*patiences, evaluated[0]}), sorted({*tolerances, evaluated[1]})
    rules = [(p, t) for p in patiences for t in tolerances]
    records = [r for f in args.results for r in read_results(f, "--results")]
    results = evaluate(records, tolerances, patiences)
    if not results:
        raise SystemExit("no replayable records (run with --set stop_tolerance=-1)")
    chosen = evaluated or choose(results, rules, args.max_loss, args.min_successes)
    label = "evaluated" if evaluated else "chosen"
    devices = sorted({str(r.get("device")) for r in records})
    sizes = sorted({int(r.get("image_size", 0)) for r in records})
    tasks = sorted({r["task_id"] for r in records})
    meta = stamp({"results": [os.path.relpath(f) for f in args.results], "patiences": patiences,
                  "tolerances": tolerances, "max_loss": args.max_loss, "min_successes": args.min_successes, "record_devices": devices,
                  "image_sizes": sizes, "tasks": tasks})
    rows = []
    for method, m in results.items():
        f = m["full"]
        rows.append([method, "full budget (rule off)", f["n"], f"{f['sr']:.1f}", f"{f['iteration']:.0f}",
                     f"{f['seconds']:.2f}", f"{f['error']:.3f}", "–"])
        for rule in rules:
            x = m["relative"][rule_key(*rule)]
            mark = f" **({label})**" if rule == chosen else ""
            rows.append(["", f"relative {rule[1]:g} over {rule[0]}{mark}", f["n"], f"{x['sr']:.1f}", f"{x['iteration']:.0f}",
                         f"{x['seconds']:.2f}", f"{x['error']:.3f}", x["fired"]])
        x = m["paper"]
        rows.append(["", "paper: absolute 1e-4", f["n"], f"{x['sr']:.1f}", f"{x['iteration']:.0f}", f"{x['seconds']:.2f}",
                     f"{x['error']:.3f}", x["fired"]])
    md = ("# Stop rule: tolerance chosen on runs grown with the rule off\n\n"
          + f"Records: {', '.join(meta['settings']['results'])} ({len(tasks)} tasks; devices {', '.join(devices)}; "
            f"image size {', '.join(map(str, sizes))}). Replayed (`benchmarks/stop_rule.py`, `bench.anytime.replay_stop`); "
            "'relative τ over P': stop once the best loss improved by less than the fraction τ over P iterations; "
            "seconds are amortised per task.\n\n"
          + markdown_table(["method", "rule", "tasks", "SR (%)", "mean stop iteration", "mean seconds",
                           "median error (rad)", "fired"], rows)
          + (f"\nEvaluated: relative **{evaluated[1]:g} over {evaluated[0]}** iterations, chosen on other tasks; "
             "these tasks only measure it.\n" if evaluated else
             f"\nChosen: relative **{chosen[1]:g} over {chosen[0]}** iterations (of the rules losing at most "
             f"{args.max_loss} successes, all methods together, against the full budget, the one that stops "
             "soonest).\n" if chosen is not None else
             f"\nNothing chosen: the full budget succeeds on fewer than {args.min_successes} of these tasks (all methods "
             "together), or no rule keeps enough of its successes.\n"))
    stem = os.path.join(args.out, "stop_rule" + (f"_{args.tag}" if args.tag else ""))
    chosen_json = None if chosen is None else {"patience": chosen[0], "stop_tolerance": chosen[1]}
    write_results(stem, {**meta, "results": results, label: chosen_json}, md)
    print(md)
    print(json.dumps({label: chosen_json}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
