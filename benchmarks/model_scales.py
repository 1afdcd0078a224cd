"""How well do Gaussian checkpoints match MuJoCo at the sizes the planner uses?

    python benchmarks/model_scales.py [--robots panda,fetch,ur5e_robotiq] [--candidates DIR] [--tag _x]

For the shipped model of each robot and every candidate checkpoint ``DIR/<name>/<robot>.npz``, PSNR
(dB) against MuJoCo on held-out poses (``fit.evaluate``'s streams, which no fit draws from):

* at 480² from the default camera and 3 random sphere cameras (the shipping criterion), against plain
  renders (one sample a pixel, the figure recorded before 2026-12-24) and against 4 x 4 supersampled
  ones (edges as a camera sees them);
* from the default camera alone at 96² and 192², supersampled: the CPU demo's search and polish.

Writes ``benchmarks/results/model_scales_<device><tag>.{json,md}``.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.models import shipped_path
from vrrt_jax.render import checkpoint
from vrrt_jax.render.fit import evaluate
from vrrt_jax.robots import get_robot

COLUMNS = (("480", dict(size=480, supersample=1, cameras=None)),
           ("480 aa", dict(size=480, supersample=4, cameras=None)),
           ("default 96 aa", dict(size=96, supersample=4, cameras="default")),
           ("default 192 aa", dict(size=192, supersample=4, cameras="default")))


def scores(robot, path: str, n_poses: int) -> dict:
    rg, meta = checkpoint.load(path, robot)
    row = {"path": os.path.relpath(path), "n_gaussians": int(rg.num_gaussians),
           "sha256": hashlib.sha256(open(path, "rb").read()).hexdigest(),
           "fit": {k: (meta.get("fit") or {}).get(k) for k in ("image_size", "steps", "zoom", "supersample")}}
    for name, kw in COLUMNS:
        cams = [robot.camera(kw["size"])] if kw["cameras"] == "default" else None
        ev = evaluate(rg, robot, n_poses=n_poses, cameras=cams, size=kw["size"], supersample=kw["supersample"])
        row[name] = {"psnr": ev["psnr"], "psnr_min": ev["psnr_min"], "overflow": ev["overflow"]}
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda,fetch,ur5e_robotiq")
    p.add_argument("--candidates", help="folder of candidate folders, each holding <robot>.npz")
    p.add_argument("--poses", type=int, default=8, help="held-out poses per column")
    p.add_argument("--tag", default="")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    rows = []
    for name in args.robots.split(","):
        robot = get_robot(name)
        paths = [("shipped", shipped_path(name))]
        if args.candidates:
            paths += [(os.path.basename(os.path.dirname(f)), f)
                      for f in sorted(glob.glob(os.path.join(args.candidates, "*", f"{name}.npz")))]
        for label, path in paths:
            rows.append({"robot": name, "model": label, **scores(robot, path, args.poses)})
            print(json.dumps({k: rows[-1][k] for k in ("robot", "model", *(c for c, _ in COLUMNS))}), flush=True)
    meta = stamp({"robots": args.robots, "candidates": args.candidates, "poses": args.poses})
    md = ("# Gaussian checkpoints against MuJoCo at the planner's sizes\n\n" + markdown_stamp(meta)
          + f"\n`benchmarks/model_scales.py`: mean PSNR (dB) over {args.poses} held-out poses. '480': the default "
            "camera and 3 random sphere cameras at 480², against plain MuJoCo renders (one sample a pixel) and "
            "against 4 x 4 supersampled ones ('aa'); 'default N aa': the default camera alone at N², supersampled "
            "(the CPU demo searches at 96² and polishes at 192²). Fit: training size, steps, zoom, supersampling.\n\n"
          + markdown_table(["robot", "model", "Gaussians", "fit", *(c for c, _ in COLUMNS)],
                           [[r["robot"], r["model"], r["n_gaussians"],
                             f"{r['fit']['image_size']}², {r['fit']['steps']}, x{r['fit']['zoom']}, "
                             f"{r['fit']['supersample'] or 1}",
                             *(f"{r[c]['psnr']:.2f}" for c, _ in COLUMNS)] for r in rows]))
    write_results(os.path.join(args.out, f"model_scales_{device_name()}{args.tag}"), {**meta, "rows": rows}, md)


if __name__ == "__main__":
    main()
