"""Compile cost of the planner: trace (lower) and XLA compile times, program size.

    python benchmarks/bench_compile.py [--robots panda] [--size 96] [--problems 2] [--tag _before]

Every new (robot, image size, capacity, batch) shape compiles the whole plan
once; on a GPU that was 83-125 s per shape (``bench_planner.py``'s compile
column), most of a short benchmark call. This measures, for ``jax.vmap`` of
``plan`` over a few demo-style problems with the benchmark's settings: the
seconds to trace and lower, the seconds XLA takes to compile, the lines of
StableHLO, and the optimised HLO's size (instructions, while loops, fusions).
Writes ``benchmarks/results/compile_<device><tag>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp

import vrrt_jax  # noqa: F401
from vrrt_jax.api import Planner
from vrrt_jax.bench.methods import BASE_CONFIG
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams, plan
from vrrt_jax.render.objective import planning_raster
from vrrt_jax.robots import get_robot

from bench_planner import make_problems


def measure(robot_name: str, size: int, n: int) -> dict:
    robot = get_robot(robot_name)
    config = PlannerConfig(**BASE_CONFIG)
    planner = Planner(robot, None, size=size, config=config, raster=planning_raster(size))
    problems, _ = make_problems(robot, planner, n, size)
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *problems)
    keys = jax.random.split(jax.random.key(0), n)
    params = PlannerParams(max_iterations=20, stop_tolerance=-1.0)
    t0 = time.perf_counter()
    lowered = jax.jit(jax.vmap(lambda pr, k: plan(config, params, pr, k))).lower(batch, keys)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    hlo = compiled.as_text()
    return dict(robot=robot_name, size=size, problems=n, lower_s=t1 - t0, compile_s=t2 - t1,
                stablehlo_lines=lowered.as_text().count("\n"), hlo_lines=hlo.count("\n"),
                hlo_while_loops=hlo.count(" while("), hlo_fusions=hlo.count(" fusion("))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda")
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--problems", type=int, default=2)
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--tag", default="", help="suffix of the results file name (e.g. _before)")
    args = p.parse_args(argv)
    meta = stamp({"config": BASE_CONFIG, "size": args.size, "problems": args.problems,
                  "loadavg_start": os.getloadavg()})
    results = []
    for name in args.robots.split(","):
        results.append(measure(name, args.size, args.problems))
        r = results[-1]
        print(f"{name}: lower {r['lower_s']:.1f} s, compile {r['compile_s']:.1f} s, "
              f"{r['stablehlo_lines']} StableHLO lines", flush=True)
    rows = [[r["robot"], r["size"], r["problems"], f"{r['lower_s']:.1f}", f"{r['compile_s']:.1f}",
             f"{r['lower_s'] + r['compile_s']:.1f}", r["stablehlo_lines"], r["hlo_lines"], r["hlo_while_loops"],
             r["hlo_fusions"]] for r in results]
    md = ("# Planner compile cost\n\n" + markdown_stamp(meta)
          + "\n`jax.jit(jax.vmap(plan))` with the benchmark's PlannerConfig, lowered and compiled once.\n\n"
          + markdown_table(["robot", "size", "problems", "lower (s)", "compile (s)", "total (s)", "StableHLO lines",
                            "HLO lines", "HLO while loops", "HLO fusions"], rows))
    write_results(os.path.join(args.out, f"compile_{device_name()}{args.tag}"), {**meta, "results": results}, md)
    print(md)


if __name__ == "__main__":
    main()
