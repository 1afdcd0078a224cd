"""Which stop rule should ``vrrt demo`` use? Every candidate's exact outcome from one run per seed.

    python benchmarks/demo_stop_rules.py --robots panda,fetch --seeds 20-29 [--tag _tune]

The demo's search is grown with the stop rule off, one iteration per call
(``Planner``'s chunked search). The tree does not depend on the rule, so a
run stopped by a rule at iteration t holds exactly the state this run holds
after t iterations: when a candidate rule (relative tolerance, patience) would
fire (``stopping.replay`` on the best losses so far), that state is finished
and polished as the demo would (the path, the 192² polish, the path check) and
its success and error recorded. The last row per seed is the iteration limit
(the demo's behaviour when no rule fires). Choose on seeds the README does not
report. Writes ``benchmarks/results/demo_stop_rules_<device><tag>.json`` and
``.md``.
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
from demo_rate import parse_seeds  # benchmarks/ is on the path of a script run from it
from vrrt_jax.api import Planner
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import default_settings, demo_planner, demo_problem
from vrrt_jax.planning.stopping import replay
from vrrt_jax.robots import get_robot

CANDIDATES = [(2e-3, 40), (5e-3, 30), (5e-3, 40), (1e-2, 30), (1e-2, 40), (1e-2, 50), (2e-2, 40)]


def outcome(planner: Planner, programs, params, state, problem, fine, seed: int, q_goal) -> dict:
    """Finish, polish and check ``state`` as ``Planner.plan`` does; success against ``q_goal``."""
    result = programs["finish"](params, state, problem.validity)
    refinement = None
    if fine is not None:
        refinement, result, _ = planner.refine_result(result, fine, problem, seed=seed, params=params)
    out = planner.output(result, problem, 0.0, 0.0, q_goal, refinement)
    return dict(success=bool(out.success), mean_joint_error=float(out.mean_joint_error), final_loss=out.final_loss)


def run_seed(planner: Planner, robot, settings, seed: int, checker) -> list[dict]:
    scene, q_goal, _, goal_rgb = demo_problem(robot, seed, settings, checker)
    params = dataclasses.replace(settings.params, stop_tolerance=-1.0).as_arrays()
    problem, fine = planner._goal_problem(goal_rgb, None, scene, (1.0, 1.0, 1.0), None, None)
    key = jax.random.key(seed)
    programs, _ = planner._compile(params, problem, key, fine)
    limit = int(settings.params.max_iterations)
    state = programs["start"](params, problem, key)
    losses, rows, pending, search_s = [], [], set(CANDIDATES), 0.0
    for done in range(1, limit + 1):
        t0 = time.perf_counter()
        state = programs["advance"](params, problem, state, jnp.asarray(done, jnp.int32))
        if not losses:
            losses.append(float(state.tree.loss[0]))  # the root's, from the first trip
        losses.append(float(state.best_loss))
        search_s += time.perf_counter() - t0
        for tol, patience in sorted(pending):
            if replay(np.asarray(losses), tol, patience) is not None:
                pending.discard((tol, patience))
                rows.append(dict(tolerance=tol, patience=patience, iteration=done, search_seconds=search_s,
                                 **outcome(planner, programs, params, state, problem, fine, seed, q_goal)))
        if int(state.iteration) < done:  # the tree is full
            break
    rows.append(dict(tolerance=None, patience=None, iteration=int(state.iteration), search_seconds=search_s,
                     **outcome(planner, programs, params, state, problem, fine, seed, q_goal)))
    for tol, patience in sorted(pending):  # never fired: the limit's outcome
        rows.append(dict(rows[-1], tolerance=tol, patience=patience))
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda,fetch")
    p.add_argument("--seeds", default="20-29")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--tag", default="")
    args = p.parse_args(argv)
    settings = default_settings()
    meta = stamp({"seeds": args.seeds, "robots": args.robots, "candidates": CANDIDATES, "size": settings.size,
                  "refine_size": settings.refine_size, "params": repr(settings.params),
                  "loadavg_start": os.getloadavg()})
    records = []
    for name in args.robots.split(","):
        robot, settings = get_robot(name), default_settings(robot=name)
        planner = demo_planner(robot, settings)
        checker = planner.checker
        for seed in parse_seeds(args.seeds):
            rows = run_seed(planner, robot, settings, seed, checker)
            records += [dict(robot=name, seed=seed, **r) for r in rows]
            print(f"{name} seed {seed}: " + ", ".join(
                f"{r['tolerance']}/{r['patience']}@{r['iteration']}:{'ok' if r['success'] else 'x'}" for r in rows),
                flush=True)
            write(args.out, meta, records, args.tag)


def write(out_dir: str, meta: dict, records: list[dict], tag: str) -> None:
    rules = [(None, None)] + sorted(CANDIDATES)
    table = []
    for name in dict.fromkeys(r["robot"] for r in records):
        for tol, patience in rules:
            rs = [r for r in records if r["robot"] == name and r["tolerance"] == tol and r["patience"] == patience]
            if not rs:
                continue
            table.append([name, "off (iteration limit)" if tol is None else f"{tol:g} over {patience}",
                          f"{sum(r['success'] for r in rs)} / {len(rs)}",
                          f"{np.median([r['mean_joint_error'] for r in rs]):.3f}",
                          f"{np.median([r['iteration'] for r in rs]):.0f}",
                          f"{np.median([r['search_seconds'] for r in rs]):.0f}"])
    md = ("# `vrrt demo`: outcome under each stop rule (exact, from one rule-off run per seed)\n\n"
          + markdown_stamp(meta)
          + "\n`benchmarks/demo_stop_rules.py`. A rule 'τ over P' stops once the best loss improved by less than "
            "the fraction τ over P iterations. Search seconds: the rule-off run's time to that iteration.\n\n"
          + markdown_table(["robot", "stop rule", "success", "median error (rad)", "median stop iteration",
                            "median search (s)"], table))
    write_results(os.path.join(out_dir, f"demo_stop_rules_{device_name()}{tag}"), {**meta, "records": records}, md)


if __name__ == "__main__":
    main()
