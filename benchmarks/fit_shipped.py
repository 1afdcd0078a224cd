"""Fit the shipped robot Gaussians (run on the GPU machine).

    python benchmarks/fit_shipped.py --robots panda,ur5e,fetch --out DIR [--steps N] [--gaussians N]

The shipped models came from (on a CPU; about 10 CPU-minutes per robot):

    python benchmarks/fit_shipped.py --out DIR --gaussians 2000 --steps 300 --size 96 --zoom 1,5 \
        --poses 100 --views-per-pose 8 --eval-poses 8

For each robot: fit with the project's fitter, evaluate held-out PSNR at
480x480 on a white background (poses and cameras not used in fitting, plus
the default camera), and write ``DIR/<robot>.npz`` (versioned checkpoint with
the fit settings and the PSNR) and ``DIR/fit_<robot>.json`` (timings, PSNR).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.stamp import stamp
from vrrt_jax.render import checkpoint
from vrrt_jax.render.fit import FitConfig, evaluate, fit
from vrrt_jax.robots import get_robot


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--gaussians", type=int, default=10000)
    p.add_argument("--size", type=int, default=256, help="training image size")
    p.add_argument("--batch", type=int, default=8, help="views per step")
    p.add_argument("--poses", type=int, default=200)
    p.add_argument("--views-per-pose", type=int, default=12)
    p.add_argument("--eval-poses", type=int, default=16)
    p.add_argument("--zoom", default="1,3", help="lo,hi focal-length multiples of the training cameras")
    p.add_argument("--time-budget", type=float, default=None, help="seconds of optimisation per robot")
    p.add_argument("--supersample", type=int, default=FitConfig().supersample,
                   help="MuJoCo's samples per pixel side in the training and held-out images (1: plain renders)")
    p.add_argument("--init", help="start from this checkpoint ('{robot}': the robot's name) instead of the meshes")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    for name in args.robots.split(","):
        robot = get_robot(name)
        config = dataclasses.replace(FitConfig(), n_gaussians=args.gaussians, steps=args.steps, image_size=args.size,
                                     batch_size=args.batch, n_poses=args.poses,
                                     views_per_pose=args.views_per_pose, supersample=args.supersample,
                                     zoom=tuple(float(z) for z in args.zoom.split(",")))
        t0 = time.perf_counter()
        init = None if args.init is None else checkpoint.load(args.init.format(robot=name), robot)[0]
        rg, history = fit(robot, config, progress=False, log_every=100, time_budget_s=args.time_budget, init=init)
        fit_s = time.perf_counter() - t0
        ev = evaluate(rg, robot, n_poses=args.eval_poses, cameras=None, size=480, supersample=args.supersample)
        meta = {"fit": config.to_json(), "init": args.init, "heldout": {k: v for k, v in ev.items() if k != "per_view"},
                "history": {k: v for k, v in history.items() if k in ("step", "loss", "render_s", "train_s", "steps_done")}}
        path = checkpoint.save(os.path.join(args.out, f"{name}.npz"), rg, meta, robot=robot)
        report = {**stamp({"robot": name, **config.to_json(), "init": args.init}), "fit_seconds": fit_s, "heldout": meta["heldout"],
                  "final_loss": history["loss"][-1] if history["loss"] else None, "checkpoint": os.path.basename(path)}
        with open(os.path.join(args.out, f"fit_{name}.json"), "w") as f:
            json.dump(report, f, indent=2, default=float)
        print(f"{name}: {fit_s:.0f} s, {history.get('steps_done')} steps, held-out PSNR {ev.get('psnr', float('nan')):.2f} dB", flush=True)
        del rg, history


if __name__ == "__main__":
    main()
