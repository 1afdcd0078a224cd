"""The planner's render on the CPU, this checkout against an earlier commit, in one run.

    python benchmarks/bench_cpu_render.py [--baseline e587250] [--sizes 96,192] [--robots panda] [--batch 32]

For each robot and size: the image loss and its gradient with respect to the
joint angles (MJX kinematics, posing and the rasterizer with the planner's
``planning_raster`` settings) for a batch of ``--batch`` random
configurations against goal renders of other random configurations, as the
planner evaluates them: all at once under ``jax.vmap`` (the planner's only
way before ``PlannerConfig.render_chunk`` defaulted to one at a time on the
CPU) and one after another under ``lax.map``. Also the forward render alone
and the (tile, Gaussian) pairs composited per image. The baseline runs the
same measurement from a git worktree of ``--baseline`` in a subprocess, so
both rows come from the same machine and minutes. Timings are the fastest of
``--repeats`` calls after a warm-up (this machine's CPU is shared and noisy:
the minimum is the stable statistic). Writes
``benchmarks/results/cpu_render_<device>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def measure(robot_name: str, size: int, batch: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import vrrt_jax  # noqa: F401
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.models import load_shipped
    from vrrt_jax.render.gaussians import pose, render_q
    from vrrt_jax.render.objective import planning_raster
    from vrrt_jax.render.rasterize import prepare_tiles
    from vrrt_jax.kinematics import forward_kinematics
    from vrrt_jax.robots import get_robot

    robot = get_robot(robot_name)
    rg, kin = load_shipped(robot), make_kinematics(robot)
    camera, raster = robot.camera(size), planning_raster(size)
    rng = np.random.default_rng(0)
    qs = jnp.asarray(robot.random_q(rng, batch), jnp.float32)
    goals = jax.jit(jax.vmap(lambda q: render_q(rg, kin, q, camera, jnp.ones(3), raster).rgb))(
        jnp.asarray(robot.random_q(rng, batch), jnp.float32))

    def fastest(fn, *args):
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - t0)
        return 1e3 * min(times)

    loss_grad = jax.value_and_grad(lambda q, goal: jnp.mean(jnp.square(
        render_q(rg, kin, q, camera, jnp.ones(3), raster).rgb - goal)))
    forward = lambda q: render_q(rg, kin, q, camera, jnp.ones(3), raster).rgb  # noqa: E731
    t0 = time.perf_counter()
    out = {
        "robot": robot_name, "size": size, "batch": batch, "n_gaussians": int(rg.means.shape[0]),
        "raster": {k: v for k, v in vars(raster).items()},
        "loss_grad_vmap_ms": fastest(jax.jit(jax.vmap(loss_grad)), qs, goals),
        "loss_grad_map_ms": fastest(jax.jit(lambda q, g: jax.lax.map(lambda a: loss_grad(*a), (q, g))), qs, goals),
        "forward_map_ms": fastest(jax.jit(lambda q: jax.lax.map(forward, q)), qs),
    }
    tiles = jax.jit(jax.vmap(lambda q: prepare_tiles(pose(rg, forward_kinematics(kin, q), camera, raster), camera,
                                                     raster)))(qs)
    out["pairs_per_image"] = float(np.mean(np.sum(np.asarray(tiles.counts), axis=1)))
    out["overflow_max"] = int(np.max(np.asarray(tiles.overflow)))
    if "exact_tiles" in vars(raster):  # pairs with gsplat's 3-sigma square, for comparison
        import dataclasses

        square = dataclasses.replace(raster, exact_tiles=False)
        t = jax.jit(jax.vmap(lambda q: prepare_tiles(pose(rg, forward_kinematics(kin, q), camera, square), camera,
                                                     square)))(qs)
        out["pairs_per_image_square"] = float(np.mean(np.sum(np.asarray(t.counts), axis=1)))
    out["seconds_with_compile"] = time.perf_counter() - t0
    return out


def worker(args) -> int:
    rows = [measure(r, s, args.batch, args.repeats) for r in args.robots.split(",") for s in map(int, args.sizes.split(","))]
    print("RESULT " + json.dumps(rows, default=str), flush=True)
    return 0


def run_in(tree: str, args) -> list[dict]:
    env = dict(os.environ, PYTHONPATH=tree, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--robots", args.robots, "--sizes", args.sizes,
           "--batch", str(args.batch), "--repeats", str(args.repeats)]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"worker in {tree} failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default="e587250", help="git commit to compare with (a worktree is made of it)")
    p.add_argument("--robots", default="panda")
    p.add_argument("--sizes", default="96,192")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    if args.worker:
        return worker(args)
    repo = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
    sys.path.insert(0, repo)
    from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results

    base = tempfile.mkdtemp(prefix="vrrt-baseline-")
    subprocess.run(["git", "worktree", "add", "--detach", base, args.baseline], cwd=repo, check=True, capture_output=True)
    try:
        old = run_in(base, args)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", base], cwd=repo, capture_output=True)
    new = run_in(repo, args)
    meta = stamp({"baseline": args.baseline, "robots": args.robots, "sizes": args.sizes, "batch": args.batch,
                  "repeats": args.repeats})
    rows = []
    for o, n in zip(old, new):
        before, after = o["loss_grad_vmap_ms"], n["loss_grad_map_ms"]
        rows.append([o["robot"], o["size"], f"{o['loss_grad_vmap_ms']:.0f}", f"{o['loss_grad_map_ms']:.0f}",
                     f"{n['loss_grad_vmap_ms']:.0f}", f"{n['loss_grad_map_ms']:.0f}", f"**{before / after:.1f}x**",
                     f"{o['forward_map_ms']:.0f} / {n['forward_map_ms']:.0f}",
                     f"{o['pairs_per_image']:.0f} / {n.get('pairs_per_image_square', float('nan')):.0f} / "
                     f"{n['pairs_per_image']:.0f}", f"{o['overflow_max']} / {n['overflow_max']}"])
    md = ("# The planner's render on the CPU: before and after\n\n" + markdown_stamp(meta)
          + f"\nLoss + gradient w.r.t. q for {args.batch} configurations (ms, fastest of {args.repeats}), baseline "
            f"commit {args.baseline} against this checkout, same run (`benchmarks/bench_cpu_render.py`). "
            "vmap: all renders at once (the planner before); map: one after another (the planner's CPU default "
            "now). Speed-up: the baseline's vmap over this checkout's map, what a planning iteration gains.\n\n"
          + markdown_table(["robot", "size", "before, vmap", "before, map", "after, vmap", "after, map", "speed-up",
                            "forward (map) before / after", "pairs per image: before / 3-sigma square / exact",
                            "overflow max before / after"], rows))
    write_results(os.path.join(args.out, f"cpu_render_{device_name()}"),
                  {**meta, "before": old, "after": new}, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
