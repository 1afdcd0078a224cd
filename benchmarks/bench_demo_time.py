"""``vrrt demo`` as a new user runs it: from an empty cache, then again with the cache filled.

    python benchmarks/bench_demo_time.py [--robots panda,fetch] [--seed 0] [--tag _x]

Each robot's demo runs twice as a subprocess (``vrrt --compile-cache DIR demo``)
on one new cache folder: the first finds it empty (cold: every program is
traced and compiled), the second finds the planner's programs stored there
(warm: loaded without tracing, ``vrrt_jax.program_store``). The wall time is the subprocess's, interpreter
start and imports included; compile and planning seconds come from its
``result.json``. Writes ``benchmarks/results/demo_time_<device><tag>.json``
and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import default_settings


def run(robot: str, seed: int, cache: str, out: str, views: int | None = None) -> dict:
    cmd = [sys.executable, "-m", "vrrt_jax.cli", "--compile-cache", cache, "demo", "--robot", robot, "--seed",
           str(seed), "--out", out, "--quiet"] + ([] if views is None else ["--views", str(views)])
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "VRRT_COMPILE_CACHE")}
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    with open(os.path.join(out, "result.json")) as f:
        r = json.load(f)
    return dict(wall_seconds=wall, compile_seconds=r["compile_seconds"], plan_seconds=r["seconds"],
                iterations=r["iterations"], stop_reason=r["stop_reason"], success=r["success"],
                mean_joint_error=r["mean_joint_error"])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda,fetch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--tag", default="", help="suffix of the results file name")
    p.add_argument("--views", help="comma-separated camera counts to time each robot with (`vrrt demo --views`; "
                                   "default: the demo's own)")
    args = p.parse_args(argv)
    views = [None] if not args.views else [int(v) for v in args.views.split(",")]
    meta = stamp({"robots": args.robots, "seed": args.seed, "views": args.views or "the demo's",
                  "loadavg_start": os.getloadavg()})
    rows = []
    for robot in args.robots.split(","):
        for n in views:
            with tempfile.TemporaryDirectory() as tmp:
                cache = os.path.join(tmp, "cache")
                for start in ("cold", "warm"):
                    r = run(robot, args.seed, cache, os.path.join(tmp, start), n)
                    shown = n or default_settings(robot=robot).views
                    rows.append(dict(robot=robot, views=shown, start=start, **r))
                    print(f"{robot}, {shown} view(s), {start}: {r['wall_seconds']:.0f} s (compile "
                          f"{r['compile_seconds']:.0f} s, planning {r['plan_seconds']:.0f} s, {r['iterations']} "
                          "iterations)", flush=True)
    meta["loadavg_end"] = os.getloadavg()
    md = ("# `vrrt demo`: wall time from an empty and from a filled cache\n\n" + markdown_stamp(meta)
          + "\nOne subprocess per row (`benchmarks/bench_demo_time.py`), seed "
          + f"{args.seed}; the warm run reuses the cold run's cache folder. Targets (issue 21): cold at most "
            "120 s, warm at most 60 s.\n\n"
          + markdown_table(["robot", "cameras", "cache", "wall (s)", "compile or load (s)", "planning (s)", "iterations",
                            "stop", "success", "error (rad)"],
                           [[r["robot"], r["views"], r["start"], f"{r['wall_seconds']:.0f}", f"{r['compile_seconds']:.1f}",
                             f"{r['plan_seconds']:.0f}", r["iterations"], r["stop_reason"],
                             "yes" if r["success"] else "no", f"{r['mean_joint_error']:.3f}"] for r in rows]))
    write_results(os.path.join(args.out, f"demo_time_{device_name()}{args.tag}"), {**meta, "results": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
