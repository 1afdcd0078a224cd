"""Planner benchmark: time per problem and iterations per second.

    python benchmarks/bench_planner.py [--robots panda,ur5e,fetch] [--sizes 480,240] [--batches 1,8,32]
                                       [--iterations 200] [--models DIR] [--compositor xla|pallas]
                                       [--render-chunk K]

Problems are demo-style: a generated scene, a goal about 1 rad from the start
with a collision-free straight segment (C MuJoCo, meshes), its MuJoCo image.
For each robot, size and number of problems planned at once (``jax.vmap``
over problems), the planner runs a fixed number of iterations (the stop rule
off) so iterations per second are comparable; then one run with the paper's
stop rule reports time to stop and success. A measurement that runs out of
device memory is recorded as such (``--render-chunk`` bounds it). Writes
``benchmarks/results/planner_<device>.json`` and ``.md``.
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
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import sample_goal
from vrrt_jax.planning.validity import start_free_test
from vrrt_jax.planning.vrrt import STOP_REASONS, PlannerConfig, PlannerParams, plan
from vrrt_jax.render import checkpoint
from vrrt_jax.render.objective import planning_raster
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import generate_scene


def make_problems(robot, planner: Planner, n: int, size: int, seed: int = 0):
    """``n`` demo-style problems (scenes whose start is free in the planner's checker)."""
    accept = start_free_test(planner.checker, robot)
    problems, goals = [], []
    t0 = time.perf_counter()
    for k in range(n):
        rng = np.random.default_rng((seed, k))
        scene = generate_scene(robot, seed * 100 + k, accept=accept)
        q_goal = sample_goal(robot, scene, rng)
        with MujocoRenderer(robot, scene, width=size, height=size) as r:
            rgb = r.render(q_goal, robot.camera(size), depth=False).rgb
        problems.append(planner.problem(rgb, scene=scene))
        goals.append(q_goal)
    print(f"{robot.name} {size}: {n} problems in {time.perf_counter() - t0:.0f} s", flush=True)
    return problems, np.stack(goals)


def compiled_temp_gib(compiled) -> float | None:
    """The compiled plan's temporary buffers (GiB), as XLA reports them (None if it does not)."""
    try:
        return compiled.memory_analysis().temp_size_in_bytes / 2**30
    except (AttributeError, NotImplementedError, RuntimeError):
        return None


def _gib(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--sizes", default="480,240")
    p.add_argument("--batches", default="1,8,32")
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--models", help="folder with <robot>.npz (default: shipped models)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--capacity", type=int, default=8192, help="tree capacity (nodes)")
    p.add_argument("--compositor", choices=("xla", "pallas"), default="xla",
                   help="the rasterizer's compositor (RasterConfig.compositor) in the planner")
    p.add_argument("--render-chunk", type=int, default=0,
                   help="PlannerConfig.render_chunk: new nodes rendered at once per problem (0: all)")
    p.add_argument("--time-limit", type=float, default=float("inf"),
                   help="seconds; no new measurement starts after this (results so far are written)")
    args = p.parse_args(argv)
    config = PlannerConfig(capacity=args.capacity, batch_size=32, history_length=1024, render_chunk=args.render_chunk)
    rows, results = [], []
    t_start = time.perf_counter()
    meta = stamp({"config": dataclasses.asdict(config), "fixed_iterations": args.iterations,
                  "raster": {s: dataclasses.asdict(planning_raster(int(s), compositor=args.compositor))
                             for s in args.sizes.split(",")}})

    def write():  # after every measurement, so a run cut short keeps what it measured
        md = ("# Planner speed\n\n" + markdown_stamp(meta) + "\nFixed iteration count (stop rule off), "
              "problems planned at once with jax.vmap.\n\n"
              + markdown_table(["robot", "size", "problems", "iterations", "s (batch)", "s / problem",
                                "iterations / s (all)", "compile s", "temp memory (GiB)"], rows))
        stop_rows = [[r["robot"], r["size"], r["iterations"], r["stop_reason"], f"{r['seconds']:.2f}",
                      f"{r['mean_joint_error']:.3f}"] for r in results if r.get("stop_rule")]
        md += "\nWith the paper's stop rule (one problem):\n\n" + markdown_table(
            ["robot", "size", "iterations", "stop", "s", "mean joint error (rad)"], stop_rows)
        write_results(os.path.join(args.out, f"planner_{device_name()}{'' if args.compositor == 'xla' else '_' + args.compositor}"), {**meta, "results": results}, md)
        return md

    def out_of_time():
        return time.perf_counter() - t_start > args.time_limit

    for name in args.robots.split(","):
        robot = get_robot(name)
        rg = checkpoint.load(os.path.join(args.models, f"{name}.npz"), robot)[0] if args.models else None
        for size in [int(s) for s in args.sizes.split(",")]:
            planner = Planner(robot, rg, size=size, config=config,
                              raster=planning_raster(size, compositor=args.compositor))
            batches = [int(b) for b in args.batches.split(",")]
            problems, goals = make_problems(robot, planner, max(batches), size)
            fixed = PlannerParams(max_iterations=args.iterations, stop_tolerance=-1.0)
            for b in batches:
                if out_of_time():
                    break
                batch = jax.tree.map(lambda *xs: jnp.stack(xs), *problems[:b])
                keys = jax.random.split(jax.random.key(0), b)
                t0 = time.perf_counter()
                f = jax.jit(jax.vmap(lambda pr, k: plan(config, fixed, pr, k))).lower(batch, keys).compile()
                compile_s = time.perf_counter() - t0
                temp_gib = compiled_temp_gib(f)
                try:
                    jax.block_until_ready(f(batch, keys))  # warm-up
                except jax.errors.JaxRuntimeError as e:  # out of device memory: say so and go on
                    if "RESOURCE_EXHAUSTED" not in str(e):
                        raise
                    results.append(dict(robot=name, size=size, problems=b, error="out of memory", temp_gib=temp_gib,
                                        compile_s=compile_s, message=str(e).splitlines()[0][:300]))
                    rows.append([name, size, b, "-", "out of memory", "-", "-", f"{compile_s:.0f}", _gib(temp_gib)])
                    print(" | ".join(str(c) for c in rows[-1]), flush=True)
                    write()
                    continue
                t0 = time.perf_counter()
                r = jax.block_until_ready(f(batch, keys))
                dt = time.perf_counter() - t0
                its = float(np.mean(np.asarray(r.iterations)))
                results.append(dict(robot=name, size=size, problems=b, iterations=its, seconds=dt,
                                    seconds_per_problem=dt / b, iterations_per_s=its * b / dt, compile_s=compile_s,
                                    temp_gib=temp_gib))
                rows.append([name, size, b, f"{its:.0f}", f"{dt:.2f}", f"{dt / b:.3f}", f"{its * b / dt:.1f}",
                             f"{compile_s:.0f}", _gib(temp_gib)])
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
                write()
            if out_of_time():
                continue
            # The paper's stop rule, one problem at a time.
            r, dt, _ = planner.run(problems[0], seed=0)
            err = float(np.mean(np.abs(np.asarray(r.final_q) - goals[0])))
            results.append(dict(robot=name, size=size, problems=1, stop_rule="paper", seconds=dt,
                                iterations=int(r.iterations), stop_reason=STOP_REASONS[int(r.stop_reason)],
                                mean_joint_error=err))
            write()
    print(write())


if __name__ == "__main__":
    main()
