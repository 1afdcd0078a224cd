"""(tile, Gaussian) pairs per image: gsplat's 3-sigma square against the opacity extent and exact ellipse test.

    python benchmarks/bench_pairs.py [--robots panda,ur5e,fetch] [--sizes 240,480] [--batch 32]

For each robot and size, ``--batch`` random configurations of the shipped
Gaussians are binned into tiles with the rasterizer's settings for that size
(``RasterConfig()`` on accelerators, ``planning_raster`` as the planner uses
it) twice: with ``exact_tiles=False`` (a Gaussian paired with every tile its
3-sigma bounding square touches, as gsplat does) and with ``exact_tiles=True``
(the extent where its alpha falls below 1/255, sqrt(2 ln(255 o)) sigma, and
only tiles the ellipse meets). Counts only, no timing: any backend gives the
same numbers. Writes ``benchmarks/results/pairs_<device>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))

from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results  # noqa: E402
from vrrt_jax.kinematics import forward_kinematics, make_kinematics  # noqa: E402
from vrrt_jax.models import load_shipped  # noqa: E402
from vrrt_jax.render.gaussians import pose  # noqa: E402
from vrrt_jax.render.objective import planning_raster  # noqa: E402
from vrrt_jax.render.rasterize import RasterConfig, prepare_tiles  # noqa: E402
from vrrt_jax.robots import get_robot  # noqa: E402


def count(robot_name: str, size: int, raster: RasterConfig, batch: int) -> dict:
    """Mean pairs per image and the largest tile's count, square and exact."""
    robot = get_robot(robot_name)
    rg, kin = load_shipped(robot), make_kinematics(robot)
    camera = robot.camera(size)
    qs = jnp.asarray(robot.random_q(np.random.default_rng(0), batch), jnp.float32)
    out = {}
    for name, exact in (("square", False), ("exact", True)):
        cfg = dataclasses.replace(raster, exact_tiles=exact)
        tiles = jax.jit(jax.vmap(lambda q, cfg=cfg: prepare_tiles(pose(rg, forward_kinematics(kin, q), camera, cfg),
                                                                  camera, cfg)))(qs)
        counts, dropped = np.asarray(tiles.counts), np.asarray(tiles.overflow)
        # All pairs, those a static budget dropped included (the count of what binning found).
        pairs = counts.sum(axis=1) + dropped
        out[name] = {"pairs_per_image": float(pairs.mean()), "pairs_per_image_max": int(pairs.max()),
                     "slots": int(tiles.feats.shape[1]),
                     "busiest_tile_kept": int(counts.max()), "dropped_max": int(dropped.max())}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--sizes", default="96,240,480")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    rows, records = [], []
    for robot in args.robots.split(","):
        for size in map(int, args.sizes.split(",")):
            for label, raster in (("RasterConfig()", RasterConfig()), ("planning_raster", planning_raster(size))):
                c = count(robot, size, raster, args.batch)
                sq, ex = c["square"], c["exact"]
                records.append({"robot": robot, "size": size, "raster": label,
                                "tile_size": raster.tile_size, **c})
                rows.append([robot, size, f"{label}, {raster.tile_size}-px tiles", f"{sq['pairs_per_image']:.0f}",
                             f"{ex['pairs_per_image']:.0f}", f"{ex['pairs_per_image'] / sq['pairs_per_image']:.2f}",
                             f"{ex['pairs_per_image_max']} / {ex['slots']}",
                             f"{sq['dropped_max']} / {ex['dropped_max']}"])
    meta = stamp({"robots": args.robots, "sizes": args.sizes, "batch": args.batch})
    md = ("# (tile, Gaussian) pairs per image\n\n" + markdown_stamp(meta)
          + f"\nShipped Gaussians, {args.batch} random configurations per row, the robot's default camera "
            "(`benchmarks/bench_pairs.py`). Square: every tile the 3-sigma bounding square touches (gsplat). "
            "Exact: the opacity extent sqrt(2 ln(255 o)) sigma and only tiles the ellipse meets "
            "(`RasterConfig.exact_tiles`, the default).\n\n"
          + markdown_table(["robot", "size", "settings", "pairs, square", "pairs, exact", "exact / square",
                            "most pairs in an image, exact / slots of the flat list (which hold the bounding rectangles' candidates)",
                            "most pairs dropped by the tile budget, square / exact"], rows))
    write_results(os.path.join(args.out, f"pairs_{device_name()}"), {**meta, "rows": records}, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
