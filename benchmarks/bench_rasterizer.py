"""Rasterizer benchmark: image loss + gradient for a batch of 32 configurations.

    python benchmarks/bench_rasterizer.py [--model FILE] [--sizes 480,240] [--batch 32] [--no-gsplat]
        [--compositors xla,pallas]

Like for like with gsplat (same GPU, same run): the posed Gaussians of the
shipped Panda model at 32 random configurations, the L2 image loss against
32 goal renders, and its gradient with respect to the posed Gaussians'
parameters (means, quats, scales, opacities, colours) on both sides. Our
full chain, loss and gradient with respect to the joint angles (MJX
kinematics + posing + rasterizer), is timed separately, and so are the
stages of ours: tile preparation alone (projection, binning, the gather into
per-tile tables) and the forward render without a gradient. Each compositor
named (``RasterConfig.compositor``: ``xla``, the reference, and ``pallas``,
the per-tile kernels) is one row per size. Writes
``benchmarks/results/rasterizer.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.stamp import markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.kinematics import forward_kinematics, make_kinematics
from vrrt_jax.render.gaussians import pose, render_q
from vrrt_jax.render.rasterize import Gaussians, RasterConfig, prepare_tiles, rasterize
from vrrt_jax.robots import get_robot


def median_time(fn, repeats: int = 20, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def posed_batch(rg, kin, qs, camera):
    def one(q):
        return pose(rg, forward_kinematics(kin, q), camera)

    return jax.jit(jax.vmap(one))(qs)


def bench_jax(g: Gaussians, camera, goals, raster: RasterConfig):
    bg = jnp.ones(3)

    def loss(g, goal):
        out = rasterize(g, camera, bg, raster)
        return jnp.mean(jnp.square(out.rgb - goal)), out.overflow

    def batch_loss(g, goals):
        losses, overflow = jax.vmap(loss)(g, goals)
        return jnp.sum(losses), overflow

    f = jax.jit(jax.value_and_grad(batch_loss, has_aux=True))
    (val, overflow), grads = f(g, goals)
    jax.block_until_ready(grads)
    ms = 1e3 * median_time(lambda: jax.block_until_ready(f(g, goals)))
    return ms, float(val), int(jnp.max(overflow))


def bench_stages(g: Gaussians, camera, raster: RasterConfig):
    """(tile preparation ms, forward render ms) for the batch, no gradient."""
    bg = jnp.ones(3)
    prep = jax.jit(jax.vmap(lambda g: prepare_tiles(g, camera, raster)))
    fwd = jax.jit(jax.vmap(lambda g: rasterize(g, camera, bg, raster).rgb))
    out = []
    for f in (prep, fwd):
        jax.block_until_ready(f(g))
        out.append(1e3 * median_time(lambda: jax.block_until_ready(f(g))))
    return tuple(out)


def bench_chain(rg, kin, qs, camera, goals, raster):
    bg = jnp.ones(3)

    def loss(q, goal):
        return jnp.mean(jnp.square(render_q(rg, kin, q, camera, bg, raster).rgb - goal))

    f = jax.jit(jax.vmap(jax.value_and_grad(loss)))
    jax.block_until_ready(f(qs, goals))
    return 1e3 * median_time(lambda: jax.block_until_ready(f(qs, goals)))


def bench_fk(kin, qs):
    f = jax.jit(jax.vmap(lambda q: forward_kinematics(kin, q).pos))
    jax.block_until_ready(f(qs))
    return 1e3 * median_time(lambda: jax.block_until_ready(f(qs)))


def bench_gsplat(g: Gaussians, camera, goals):
    import gsplat
    import torch

    dev = torch.device("cuda")
    t = lambda x: torch.tensor(np.asarray(x), device=dev, dtype=torch.float32)  # noqa: E731
    params = [t(g.means), t(g.quats), t(g.scales), t(g.opacities), t(g.colors)]
    for p in params:
        p.requires_grad_(True)
    B = params[0].shape[0]
    viewmats = t(np.broadcast_to(np.asarray(camera.T_cam_world), (B, 1, 4, 4)).copy())
    K = np.asarray(camera.intrinsics())
    Ks = t(np.broadcast_to(K, (B, 1, 3, 3)).copy())
    goal_t = t(goals)[:, None]
    bg = torch.ones((B, 1, 3), device=dev)

    def step():
        for p in params:
            p.grad = None
        img, _, _ = gsplat.rasterization(*params, viewmats, Ks, camera.width, camera.height, near_plane=0.01,
                                         eps2d=0.3, packed=False, tile_size=16, backgrounds=bg)
        loss = ((img - goal_t) ** 2).mean(dim=(1, 2, 3, 4)).sum()
        loss.backward()
        torch.cuda.synchronize()
        return loss

    val = float(step())
    ms = 1e3 * median_time(step)
    return ms, val


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--model", help="Gaussian checkpoint (default: the shipped Panda model)")
    p.add_argument("--sizes", default="480,240")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--budget", type=int, default=512, help="max Gaussians per tile")
    p.add_argument("--active-tile-fraction", type=float, default=0.5,
                   help="composite only the busiest tiles (the planner's default 0.5; 1.0: every tile)")
    p.add_argument("--compositors", default="xla",
                   help="comma-separated RasterConfig.compositor values (xla, pallas), one row each")
    p.add_argument("--no-gsplat", action="store_true")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--name", default="rasterizer", help="output file stem under --out")
    args = p.parse_args(argv)
    from vrrt_jax.models import load_shipped
    from vrrt_jax.render import checkpoint

    compositors = args.compositors.split(",")
    robot = get_robot("panda")
    rg, meta = checkpoint.load(args.model, robot) if args.model else load_shipped(robot, with_meta=True)
    kin = make_kinematics(robot)
    rng = np.random.default_rng(0)
    qs = jnp.asarray(robot.random_q(rng, args.batch), jnp.float32)
    q_goal = jnp.asarray(robot.random_q(rng, args.batch), jnp.float32)
    rasters = {c: RasterConfig(max_gaussians_per_tile=args.budget, active_tile_fraction=args.active_tile_fraction,
                               compositor=c) for c in compositors}
    rows, results = [], []
    fk_ms = bench_fk(kin, qs)
    meta_out = stamp({"robot": "panda", "batch": args.batch, "max_gaussians_per_tile": args.budget,
                      "active_tile_fraction": args.active_tile_fraction, "compositors": compositors,
                      "model": args.model or "shipped", "n_gaussians": int(rg.means.shape[0])})

    def write():  # after every measurement, so a run cut short keeps what it measured
        payload = {**meta_out, "device": meta_out["device"]["device_kind"], "device_info": meta_out["device"],
                   "results": results, "fk_ms": fk_ms}
        md = (f"# Rasterizer: loss + gradient, batch of {args.batch} Panda configurations\n\n" + markdown_stamp(meta_out)
              + "\n" + markdown_table(["size", "compositor", "ours ms (w.r.t. Gaussians)", "gsplat ms", "ratio",
                                        "ours ms (w.r.t. q, full chain)", "tile preparation ms", "forward ms",
                                        "overflow"], rows)
              + f"\nMJX kinematics alone for the batch: {fk_ms:.3f} ms. Tile preparation = projection, binning "
              "and the gather into per-tile tables; forward = the render without a gradient.\n")
        write_results(os.path.join(args.out, args.name), payload, md)
        return md

    for size in [int(s) for s in args.sizes.split(",")]:
        camera = robot.camera(size)
        goals = jax.jit(jax.vmap(lambda q: render_q(rg, kin, q, camera, jnp.ones(3), rasters["xla"] if "xla" in
                                                    rasters else rasters[compositors[0]]).rgb))(q_goal)
        g = posed_batch(rg, kin, qs, camera)
        gs_ms, gs_loss = (None, None) if args.no_gsplat else bench_gsplat(g, camera, goals)
        if gs_ms is not None:
            print(f"{size}: gsplat {gs_ms:.2f} ms", flush=True)
        for name, raster in rasters.items():
            t0 = time.perf_counter()
            try:
                jax_ms, jax_loss, overflow = bench_jax(g, camera, goals, raster)
                prep_ms, fwd_ms = bench_stages(g, camera, raster)
                chain_ms = bench_chain(rg, kin, qs, camera, goals, raster)
            except Exception as e:  # noqa: BLE001 - one compositor failing must not lose the others' rows
                print(f"{size} {name}: FAILED {type(e).__name__}: {str(e)[:2000]}", flush=True)
                results.append(dict(size=size, compositor=name, error=f"{type(e).__name__}: {str(e)[:500]}"))
                continue
            ratio = None if gs_ms is None else jax_ms / gs_ms
            print(f"{size} {name}: ours {jax_ms:.2f} ms (prep {prep_ms:.2f}, fwd {fwd_ms:.2f}, chain {chain_ms:.2f};"
                  f" overflow {overflow}; {time.perf_counter() - t0:.0f} s with compile)"
                  + ("" if ratio is None else f", ratio {ratio:.2f}"), flush=True)
            results.append(dict(size=size, compositor=name, batch=args.batch, n_gaussians=int(rg.means.shape[0]),
                                jax_ms=jax_ms, gsplat_ms=gs_ms, ratio=ratio, jax_chain_ms=chain_ms,
                                prepare_ms=prep_ms, forward_ms=fwd_ms, overflow=overflow, jax_loss=jax_loss,
                                gsplat_loss=gs_loss))
            rows.append([size, name, f"{jax_ms:.2f}", "-" if gs_ms is None else f"{gs_ms:.2f}",
                         "-" if ratio is None else f"{ratio:.2f}", f"{chain_ms:.2f}", f"{prep_ms:.2f}",
                         f"{fwd_ms:.2f}", overflow])
            write()
    print(write())


if __name__ == "__main__":
    main()
