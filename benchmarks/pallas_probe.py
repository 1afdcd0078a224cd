"""Which parts of the Pallas compositor compile and run on this GPU.

    python benchmarks/pallas_probe.py [--cases a,b,...] [--timeout 120]

Each case runs in its own process (a Triton crash takes the process with it)
with ``faulthandler`` on, so a segfault still names where it happened. Cases
from small to whole: minimal kernels that each use one construct of the
compositor (scalar loads at dynamic offsets from a [10, B] block or a
power-of-two [16, B] one, a boolean vector carried through ``while_loop``),
then the real forward and backward kernels at a small and at the default
configuration, each compared with the same kernel in Pallas interpret mode.
Prints one line per case: ok (with the largest difference), or the exit
status and the end of its error output.
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import subprocess
import sys
import time

CASES = ("scalar_loads_f10", "scalar_loads_f16", "bool_carry", "forward_small", "backward_small",
         "forward_default", "backward_default", "forward_vmap", "backward_vmap", "rasterize_grad_vmap")


def _minimal(case: str):
    import jax
    import jax.numpy as jnp
    from jax import lax
    from jax.experimental import pallas as pl

    from vrrt_jax.render import pallas_composite as pc

    T, B, P = 4, 32, 256
    rng = jax.random.key(0)
    if case.startswith("scalar_loads"):
        F = 10 if case.endswith("f10") else 16

        def kernel(f_ref, n_ref, o_ref):
            x = lax.broadcasted_iota(jnp.float32, (P,), 0)

            def body(j, acc):
                return acc + f_ref[0, j] * x + f_ref[F - 1, j]

            o_ref[...] = lax.fori_loop(0, n_ref[0], body, jnp.zeros((P,), jnp.float32))

        f = jax.random.uniform(rng, (T, F, B))
        n = jnp.array([[3], [B], [0], [17]], jnp.int32)
        args = (f, n)
        specs = [pc._tile_spec(F, B), pc._tile_spec(1)]
    else:  # bool_carry

        def kernel(f_ref, n_ref, o_ref):
            x = f_ref[0, :]
            n = n_ref[0]

            def cond(s):
                k, alive, _ = s
                return (k < n) & alive

            def body(s):
                k, _, done = s
                done = done | (x < 0.1 * (k + 1).astype(jnp.float32))
                return k + 1, jnp.min(done.astype(jnp.int32)) == 0, done

            _, _, done = lax.while_loop(cond, body, (0, True, jnp.zeros((P,), jnp.bool_)))
            o_ref[...] = done.astype(jnp.float32)

        f = jax.random.uniform(rng, (T, 1, P))
        n = jnp.array([[3], [20], [0], [5]], jnp.int32)
        args = (f, n)
        specs = [pc._tile_spec(1, P), pc._tile_spec(1)]

    def call(interpret):
        return pc._call(kernel, jax.ShapeDtypeStruct((T, P), jnp.float32), specs, pc._tile_spec(P), T, interpret)

    out = jax.jit(call(False))(*args)
    ref = jax.jit(call(True))(*args)
    return float(jnp.max(jnp.abs(out - ref)))


def _real(case: str):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from vrrt_jax.render import pallas_composite as pc
    from vrrt_jax.render.rasterize import RasterConfig, _tile_pixel_centres

    if case == "rasterize_grad_vmap":
        return _rasterize_grad()
    cfg = (RasterConfig(chunk_size=8, max_gaussians_per_tile=32) if case.endswith("small") else RasterConfig())
    cfg = RasterConfig(**{**cfg.__dict__, "compositor": "pallas"})
    T, B, ts = 8, cfg.max_gaussians_per_tile, cfg.tile_size
    P = ts * ts
    rng = np.random.default_rng(0)
    pix = np.asarray(_tile_pixel_centres(T, 1, ts), np.float32)  # tiles side by side
    feats = np.zeros((T, B, 10), np.float32)
    for t in range(T):
        feats[t, :, 0] = rng.uniform(t * ts - 4, (t + 1) * ts + 4, B)
        feats[t, :, 1] = rng.uniform(-4, ts + 4, B)
        feats[t, :, 2] = rng.uniform(0.05, 0.5, B)
        feats[t, :, 3] = rng.uniform(-0.02, 0.02, B)
        feats[t, :, 4] = rng.uniform(0.05, 0.5, B)
        feats[t, :, 5] = rng.uniform(0.2, 0.9, B)
        feats[t, :, 6:9] = rng.uniform(size=(B, 3))
        feats[t, :, 9] = np.sort(rng.uniform(1, 3, B))
    counts = np.minimum(rng.integers(0, B + 1, T), B).astype(np.int32)
    counts[0], counts[1] = 0, B
    ft, cn, pt = pc._prepare(cfg, jnp.asarray(feats), jnp.asarray(counts), jnp.asarray(pix))
    # "_vmap": a batch of 2 problems through jax.vmap (pallas_call's batching rule adds a grid axis).
    wrap = (lambda f: jax.vmap(f)) if case.endswith("vmap") else (lambda f: f)
    batch = (lambda *a: tuple(jnp.stack([x, x[::-1]]) for x in a)) if case.endswith("vmap") else (lambda *a: a)
    ft, cn, pt = batch(ft, cn, pt)
    if case.startswith("forward"):
        out = jax.jit(wrap(lambda *a: pc._forward(cfg, *a, interpret=False)))(ft, cn, pt)
        ref = jax.jit(wrap(lambda *a: pc._forward(cfg, *a, interpret=True)))(ft, cn, pt)
    else:
        trans, stop = jax.jit(wrap(lambda *a: pc._forward(cfg, *a, interpret=True)))(ft, cn, pt)[2:]
        g = [jnp.asarray(rng.normal(size=trans.shape[:-1] + s), jnp.float32) for s in ((3, P), (P,), (P,))]
        out = jax.jit(wrap(lambda *a: pc._backward(cfg, *a, interpret=False)))(ft, cn, pt, trans, stop, *g)
        ref = jax.jit(wrap(lambda *a: pc._backward(cfg, *a, interpret=True)))(ft, cn, pt, trans, stop, *g)
    out, ref = jax.tree.leaves(out), jax.tree.leaves(ref)
    return max(float(jnp.max(jnp.abs(a.astype(jnp.float32) - b.astype(jnp.float32)))) for a, b in zip(out, ref))


def _rasterize_grad():
    """Loss and gradient of the shipped Panda model, batch of 4 at 96², Pallas vs the XLA compositor."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.models import load_shipped
    from vrrt_jax.render.gaussians import render_q
    from vrrt_jax.render.objective import planning_raster
    from vrrt_jax.robots import get_robot

    robot = get_robot("panda")
    rg, kin, cam = load_shipped(robot), make_kinematics(robot), robot.camera(96)
    rng = np.random.default_rng(0)
    qs = jnp.asarray(robot.random_q(rng, 4), jnp.float32)
    goals = jnp.asarray(rng.uniform(size=(4, 96, 96, 3)), jnp.float32)

    def grads(raster):
        def loss(q, goal):
            return jnp.mean(jnp.square(render_q(rg, kin, q, cam, jnp.ones(3), raster).rgb - goal))

        return jax.jit(jax.vmap(jax.value_and_grad(loss)))(qs, goals)

    out = grads(planning_raster(96, compositor="pallas"))
    ref = grads(planning_raster(96))
    return max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(out, ref))


def run_case(case: str) -> None:
    faulthandler.enable()
    t0 = time.perf_counter()
    err = (_real if case.startswith(("forward", "backward")) else _minimal)(case)
    print(f"RESULT max|triton - interpret| = {err:.3g} ({time.perf_counter() - t0:.1f} s)", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--timeout", type=float, default=120.0)
    p.add_argument("--case", help=argparse.SUPPRESS)  # the child process
    args = p.parse_args(argv)
    if args.case:
        run_case(args.case)
        return 0
    for case in args.cases.split(","):
        t0 = time.perf_counter()
        try:
            r = subprocess.run([sys.executable, __file__, "--case", case], capture_output=True, text=True,
                               timeout=args.timeout, env={**os.environ, "PYTHONFAULTHANDLER": "1"})
        except subprocess.TimeoutExpired:
            print(f"{case}: TIMEOUT after {args.timeout:.0f} s", flush=True)
            continue
        lines = [ln for ln in (r.stdout + r.stderr).splitlines() if "Warning" not in ln]
        res = [ln for ln in lines if ln.startswith("RESULT")]
        if r.returncode == 0 and res:
            print(f"{case}: ok, {res[-1][7:]}", flush=True)
        else:
            tail = "\n    ".join(lines[-25:])
            print(f"{case}: FAILED rc {r.returncode} after {time.perf_counter() - t0:.0f} s\n    {tail}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
