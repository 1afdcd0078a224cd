"""How long should vRRT search? Success by iteration budget and by stop tolerance.

    python benchmarks/search_budget.py --dataset DIR [--robot panda] [--bins 0.5,1.0] [--per-bin 4]
                                       [--size 96] [--capacity 8192] [--problems 4]

Grows each task's tree with the stop rule off until the tree is full (or the
iteration limit), with the benchmark's vRRT settings (``bench.methods``
``vrrt``), then replays
(``bench.budget``) what every shorter budget and every stop tolerance would
have returned: the best node, its mean joint error to the true goal, and the
iteration at which the paper's rule (best loss moved less than the tolerance
for 100 iterations) fires. Also reports the loss at the true goal: a best
loss above it means the search, not the model, is short. Writes
``benchmarks/results/search_budget_<device>.json`` (with each task's best-loss
and error curves) and ``.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.api import Planner
from vrrt_jax.bench.budget import best_by_iteration, stop_iteration
from vrrt_jax.bench.dataset import MOTION, load_tasks
from vrrt_jax.bench.methods import get_method
from vrrt_jax.metrics import SUCCESS_JOINT_ERROR
from vrrt_jax.bench.context import resize_image
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.io import read_image
from vrrt_jax.planning.vrrt import plan
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import Scene

TOLERANCES = (1e-4, 1e-5, 1e-6, 1e-7)


def select_tasks(dataset: str, robot: str, bins, per_bin: int, task_ids=None):
    """The motion tasks given by id, or else the first ``per_bin`` of each bin."""
    tasks = [t for t in load_tasks(dataset, [robot]) if t.kind == MOTION]
    if task_ids:
        return [t for t in tasks if t.task_id in task_ids]
    return [t for b in bins for t in [u for u in tasks if u.bin == b][:per_bin]]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--dataset", required=True)
    p.add_argument("--robot", default="panda")
    p.add_argument("--bins", default="0.5,1.0,1.5")
    p.add_argument("--per-bin", type=int, default=4)
    p.add_argument("--tasks", help="comma-separated task ids (instead of --bins / --per-bin)")
    p.add_argument("--tag", default="", help="suffix of the results file name")
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--capacity", type=int, default=8192)
    p.add_argument("--problems", type=int, default=4, help="problems planned at once (vmap)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)

    method = get_method("vrrt")
    config = dataclasses.replace(method.planner_config(), capacity=args.capacity)
    params = dataclasses.replace(method.planner_params(), stop_tolerance=-1.0)
    patience = int(params.patience)
    robot = get_robot(args.robot)
    planner = Planner(robot, size=args.size, config=config)
    tasks = select_tasks(args.dataset, args.robot, [float(b) for b in args.bins.split(",")], args.per_bin,
                         args.tasks.split(",") if args.tasks else None)
    folder = os.path.join(args.dataset, args.robot)
    solve = jax.jit(jax.vmap(lambda pr, k: plan(config, params, pr, k)))
    loss_at = jax.jit(lambda pr, q: pr.objective.value(q))
    # Rejected proposals (limits, collisions) leave slots empty, so a tree fills after more than
    # capacity / batch_size iterations; a tree full before a budget is reported at its last iteration.
    budgets = [b for b in (50, 100, 150, 200, 300, 400, 500, 750, 1000) if b <= int(params.max_iterations)]
    meta = stamp({"robot": args.robot, "exploit_once": config.exploit_once, "size": args.size,
                  "config": dataclasses.asdict(config), "patience": patience,
                  "dataset": os.path.abspath(args.dataset), "tolerances": TOLERANCES, "budgets": budgets})
    records = []
    t_start = time.perf_counter()
    for start in range(0, len(tasks), args.problems):
        chunk = tasks[start:start + args.problems]
        probs = [planner.problem(resize_image(read_image(os.path.join(folder, t.image)), args.size),
                                 scene=Scene.load(os.path.join(folder, t.scene))) for t in chunk]
        while len(probs) < args.problems:  # pad the last batch (results of the copies are dropped)
            probs.append(probs[0])
        batch = jax.tree.map(lambda *xs: jnp.stack(xs), *probs)
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(start, start + args.problems))
        t0 = time.perf_counter()
        r = jax.tree.map(np.asarray, jax.block_until_ready(solve(batch, keys)))
        seconds = time.perf_counter() - t0
        for i, t in enumerate(chunk):
            n = int(r.iterations[i])
            tree = jax.tree.map(lambda x: x[i], r.tree)
            best, idx = best_by_iteration(tree.loss, tree.iteration, np.arange(len(tree.loss)) < tree.count, n)
            err = np.abs(tree.q[idx] - np.asarray(t.q_goal)[None]).mean(axis=1)  # [n + 1]
            goal_loss = float(loss_at(probs[i], jnp.asarray(t.q_goal, jnp.float32)))
            rec = dict(task_id=t.task_id, bin=t.bin, iterations=n, goal_loss=goal_loss, final_loss=float(best[-1]),
                       error_by_budget={b: float(err[min(b, n)]) for b in budgets},
                       best_loss_curve=best.tolist(), error_curve=err.tolist(),
                       stops={str(tol): (lambda s: dict(iteration=s if s is not None else n,
                                                         error=float(err[s if s is not None else n]),
                                                         fired=s is not None))(stop_iteration(best, tol, patience, relative=False))
                              for tol in TOLERANCES},
                       batch_seconds=seconds)
            records.append(rec)
            print(f"{t.task_id}: {n} it, error {err[50 if n > 50 else n]:.3f} @50 -> {err[-1]:.3f} @{n}; paper rule at "
                  f"{rec['stops']['0.0001']['iteration']}; loss {best[-1]:.2e} vs goal {goal_loss:.2e}", flush=True)

        md = report(meta, records, budgets)
        write_results(os.path.join(args.out, f"search_budget_{device_name()}{args.tag}"),
                      {**meta, "seconds": time.perf_counter() - t_start, "records": records}, md)
    print(md)


def report(meta, records, budgets) -> str:
    ok = lambda e: e < SUCCESS_JOINT_ERROR  # noqa: E731  (every tree edge is collision-checked: paths are free)
    bins = sorted({r["bin"] for r in records})
    rows = []
    for b in bins:
        rs = [r for r in records if r["bin"] == b]
        rows.append([b, len(rs), f"{np.mean([r['iterations'] for r in rs]):.0f}"]
                    + [f"{sum(ok(r['error_by_budget'][k]) for r in rs)}/{len(rs)}" for k in budgets])
    st = meta["settings"]
    md = ("# Search budget\n\n" + markdown_stamp(meta)
          + f"\n{st['robot']} at {st['size']}², benchmark vRRT settings, trees grown to capacity "
            f"({st['config']['capacity']} nodes). Success = mean joint error < {SUCCESS_JOINT_ERROR} rad at the best node "
            "after that many iterations.\n\n"
          + markdown_table(["bin", "tasks", "iterations to a full tree"] + [f"{k} it" for k in budgets], rows))
    rows = []
    for tol in st["tolerances"]:
        s = [r["stops"][str(tol)] for r in records]
        rows.append([f"{tol:g}", f"{np.mean([x['iteration'] for x in s]):.0f}", f"{sum(x['fired'] for x in s)}/{len(s)}",
                     f"{sum(ok(x['error']) for x in s)}/{len(s)}", f"{np.median([x['error'] for x in s]):.3f}"])
    md += (f"\nThe stop rule (patience {st['patience']}) replayed on the same trees:\n\n"
           + markdown_table(["tolerance", "mean stop iteration", "fired", "success", "median error (rad)"], rows))
    above = sum(r["final_loss"] > r["goal_loss"] for r in records)
    md += (f"\nAt the full budget the best loss is above the loss at the true goal in {above}/{len(records)} tasks "
           "(the search, not the model, is short there).\n")
    return md


if __name__ == "__main__":
    main()
