"""Batched forward kinematics (``vrrt_jax.kinematics``): configurations per second per robot.

    python benchmarks/bench_kinematics.py [--batches 1,32,256,4096] [--out benchmarks/results]

Writes ``kinematics_<device>_jax<version>.json`` and ``.md``. Run it under
several JAX versions to see the CPU regression that the ``cpu`` extra's pin
avoids (``benchmarks/results/kinematics_jax_versions.md`` compares them).
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.kinematics import forward_kinematics, make_kinematics
from vrrt_jax.robots import ROBOT_NAMES, get_robot


def time_fn(fn, *args, repeats: int = 5, min_time: float = 0.2) -> float:
    """Median seconds per call after compilation."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        n, t0 = 0, time.perf_counter()
        while True:
            jax.block_until_ready(fn(*args))
            n += 1
            if time.perf_counter() - t0 > min_time / repeats:
                break
        times.append((time.perf_counter() - t0) / n)
    return float(np.median(times))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batches", default="1,32,256,4096")
    p.add_argument("--robots", default=",".join(ROBOT_NAMES))
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    rows, results = [], []
    for name in args.robots.split(","):
        robot = get_robot(name)
        kin = make_kinematics(robot)
        fk = jax.jit(jax.vmap(lambda q: forward_kinematics(kin, q).pos))
        rng = np.random.default_rng(0)
        for b in batches:
            q = jnp.asarray(robot.random_q(rng, b), jnp.float32)
            t0 = time.perf_counter()
            jax.block_until_ready(fk(q))
            compile_s = time.perf_counter() - t0
            dt = time_fn(fk, q)
            results.append(dict(robot=name, batch=b, seconds_per_call=dt, us_per_config=1e6 * dt / b,
                                configs_per_s=b / dt, compile_s=compile_s))
            rows.append([name, b, f"{1e6 * dt / b:.2f}", f"{b / dt:,.0f}", f"{compile_s:.1f}"])
    meta = stamp({"batches": batches})
    stem = os.path.join(args.out, f"kinematics_{device_name()}_jax{jax.__version__}")
    md = "# Forward kinematics\n\n" + markdown_stamp(meta) + "\n" + markdown_table(
        ["robot", "batch", "µs / config", "configs / s", "compile s"], rows)
    write_results(stem, {**meta, "results": results}, md)
    print(md)


if __name__ == "__main__":
    main()
