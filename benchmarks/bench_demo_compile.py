"""Trace and compile time of each program the ``vrrt demo`` planner builds.

    python benchmarks/bench_demo_compile.py [--robot panda] [--tag _before]

The demo's ``Planner`` (embedded CPU or GPU defaults, polish included) builds
five programs (``api._PROGRAMS``): the search's start and its chunk of
iterations, the path, the final path check and the polish.
``Planner.compile`` traces each and compiles it on a worker thread; here they
are traced and compiled one after the other, with no persistent cache and no
kept executables, so each one's seconds and StableHLO size show where a cold
demo's compile time goes.
Writes ``benchmarks/results/demo_compile_<device><tag>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.api import _PROGRAMS, Planner
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.collision import make_checker
from vrrt_jax.demo import default_settings, demo_cameras
from vrrt_jax.robots import get_robot


def measure(robot_name: str) -> list[dict]:
    robot = get_robot(robot_name)
    s = default_settings(robot=robot_name)
    planner = Planner(robot, cameras=demo_cameras(robot, s.size, s.views), config=s.config, params=s.params,
                      checker=make_checker(robot, n_slots=10), refine_size=s.refine_size)
    goal = np.ones((s.views, s.goal_size, s.goal_size, 3), np.float32)
    problem, fine = planner._goal_problem(goal, None, None, (1.0, 1.0, 1.0), None, None)
    key, params, where = jax.random.key(0), s.params.as_arrays(), problem.q_start.sharding
    placed = lambda shapes: jax.tree.map(  # noqa: E731  (as Planner._compile places them)
        lambda z: jax.ShapeDtypeStruct(z.shape, z.dtype, sharding=where), shapes)
    scalar = jax.ShapeDtypeStruct((), jnp.int32, sharding=where)
    rows = []

    def timed(name, *args):
        static = planner.static_args(name)
        t0 = time.perf_counter()
        lowered = _PROGRAMS[name].lower(*static, *args)
        t1 = time.perf_counter()
        lowered.compile()
        t2 = time.perf_counter()
        rows.append(dict(robot=robot_name, program=name, lower_s=t1 - t0, compile_s=t2 - t1,
                         stablehlo_lines=lowered.as_text().count("\n")))
        print(f"{robot_name} {name}: lower {t1 - t0:.1f} s, compile {t2 - t1:.1f} s", flush=True)
        return placed(lowered.out_info)

    state = timed("start", params, problem, key)
    state = timed("advance", params, problem, state, scalar)
    out = timed("finish", params, state, problem.validity)
    timed("path_free", planner.checker, out.path, problem.validity.boxes, scalar)
    if fine is not None:
        timed("refine", params, out, fine, problem.validity, key)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="panda")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--tag", default="", help="suffix of the results file name (e.g. _before)")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)
    meta = stamp({"robot": args.robot, "demo": "default_settings()", "loadavg_start": os.getloadavg()})
    rows = measure(args.robot)
    total = sum(r["lower_s"] + r["compile_s"] for r in rows)
    md = ("# `vrrt demo`'s programs: trace and compile time\n\n" + markdown_stamp(meta)
          + "\nTraced and compiled one after the other, no persistent cache "
            "(`benchmarks/bench_demo_compile.py`).\n\n"
          + markdown_table(["robot", "program", "trace (s)", "compile (s)", "StableHLO lines"],
                           [[r["robot"], r["program"], f"{r['lower_s']:.1f}", f"{r['compile_s']:.1f}",
                             r["stablehlo_lines"]] for r in rows])
          + f"\nIn all: {total:.1f} s.\n")
    write_results(os.path.join(args.out, f"demo_compile_{device_name()}{args.tag}"), {**meta, "results": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
