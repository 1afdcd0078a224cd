"""Per-tile compositing as Pallas kernels (``RasterConfig(compositor="pallas")``).

The same math as the XLA compositor (``composite``: ``_forward_chunk`` /
``_backward_chunk`` under ``composite_custom``), written for the Pallas GPU
(Triton) backend so that nothing per pixel and per Gaussian reaches HBM:

* Forward: one program per tile (its ``tile_size**2`` pixels are the vector
  lanes). A ``while_loop`` over the tile's chunks of ``chunk_size`` Gaussians
  runs while the tile has Gaussians left (the trip count comes from the tile's
  count) and some pixel has not stopped; inside a chunk a ``fori_loop`` steps
  through the Gaussians front to back, each one's ten features read as
  scalars from the tile's row of the gathered table. Per pixel:
  ``alpha = min(max_alpha, o exp(-sigma))``, skipped if ``sigma < 0`` or
  ``alpha < min_alpha``, and the pixel stops (that Gaussian excluded) once
  ``T (1 - alpha) <= min_transmittance``. Outputs: premultiplied rgb,
  ``sum w z``, the final transmittance and the index of the stopping Gaussian
  (the backward's residuals); the background is added by ``rasterize``.
* Backward: one program per tile walks from ``min(count, max stop)`` back to
  front, recovering the transmittance in front of each Gaussian by dividing
  by ``1 - alpha`` and carrying ``R = sum_behind w q + g_T T_final`` (gsplat's
  approach, as ``_backward_chunk``). Each Gaussian's ten cotangents are
  summed over the tile's pixels, collected per chunk in [chunk] vectors and
  stored with one slice store per feature; slots never reached are zeroed.
  The result is the cotangent of the gathered table [tiles, budget, F]; the
  scatter back to Gaussians stays in XLA.

The kernels use only what the Triton lowering supports: ``pl.program_id``
through the block index maps, power-of-two vectors (``tile_size**2`` pixels,
``chunk_size`` slots), scalar and slice loads/stores at dynamic offsets into
the tile's own block, ``while_loop``/``fori_loop``, elementwise math and
sum/min/max reductions; no sort, gather or dynamic shapes; float32 only.

What is verified: on CPU the kernels run in Pallas interpret mode (chosen
automatically when the default backend is CPU), where tests/test_pallas_composite.py
checks images and gradients against the XLA compositor; and the kernels lower
to Triton IR for ``cuda`` on a CPU-only jaxlib (the Pallas->Triton-IR step,
not Triton's PTX compiler). Neither kernel is vmapped: under ``jax.vmap`` the
batch is folded into the tile axis (``_fold_batch``), one grid of ``batch *
tiles`` programs, because XLA's GPU compiler failed on a vmapped forward
kernel (what ran on an H100: ``benchmarks/BENCHMARKS.md``, section 12). That path has not run on a GPU yet. Their
speed is unmeasured; ``num_warps`` and ``num_stages`` below are untuned guesses.
"""

from __future__ import annotations

import functools
import inspect

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl

try:  # Triton compiler parameters (renamed in jax 0.7.0).
    from jax.experimental.pallas import triton as _pl_triton

    _TritonParams = getattr(_pl_triton, "CompilerParams", None) or getattr(_pl_triton, "TritonCompilerParams")
except (ImportError, AttributeError):  # pragma: no cover - jax without the Triton backend
    _TritonParams = None

from vrrt_jax.render.features import (
    BLUE,
    CONIC_A,
    CONIC_B,
    CONIC_C,
    DEPTH,
    GREEN,
    MEAN_X,
    MEAN_Y,
    NUM_FEATURES,
    OPACITY,
    RED,
)

# 4 warps = 128 threads for a 16x16 tile (2 pixels a thread). Untuned.
NUM_WARPS = 4
NUM_STAGES = 1


def interpret_mode() -> bool:
    """Interpret the kernels (no Triton) when JAX's default backend is the CPU."""
    return jax.default_backend() == "cpu"


def _is_pow2(n: int) -> bool:
    return n >= 1 and n & (n - 1) == 0


def _check(config, feats, pix):
    T, budget, F = feats.shape
    P = pix.shape[1]
    if F != NUM_FEATURES:
        raise ValueError(f"pallas compositor: expected {NUM_FEATURES} features per Gaussian, got {F}")
    if not (_is_pow2(P) and _is_pow2(config.chunk_size)):
        raise ValueError(f"pallas compositor: tile pixels ({P}) and chunk_size ({config.chunk_size}) must be powers of two")
    for name, x in (("features", feats), ("pixel centres", pix)):
        if x.dtype != jnp.float32:
            raise ValueError(f"pallas compositor: {name} must be float32, got {x.dtype}")


def _call(kernel, out_shape, in_specs, out_specs, num_tiles, interpret):
    params = {}
    if not interpret:  # pin the Triton backend (not Mosaic GPU, whatever jax_pallas_use_mosaic_gpu says)
        if _TritonParams is not None:
            params["compiler_params"] = _TritonParams(num_warps=NUM_WARPS, num_stages=NUM_STAGES)
        if "backend" in inspect.signature(pl.pallas_call).parameters:
            params["backend"] = "triton"
    return pl.pallas_call(
        kernel,
        out_shape=out_shape,
        grid=(num_tiles,),
        in_specs=in_specs,
        out_specs=out_specs,
        interpret=interpret,
        **params,
    )


def _fold_batch(fn):
    """``fn(config, *arrays, interpret)`` whose arrays share a leading tile axis,
    made so that ``jax.vmap`` folds the batch into that axis (one kernel launch
    over ``batch * tiles`` programs) instead of batching the kernel."""

    @functools.lru_cache(maxsize=None)
    def folded(config, interpret):
        @jax.custom_batching.custom_vmap
        def call(*arrays):
            return fn(config, *arrays, interpret)

        @call.def_vmap
        def rule(axis_size, in_batched, *arrays):
            arrays = [a if b else jnp.broadcast_to(a, (axis_size, *a.shape)) for a, b in zip(arrays, in_batched)]
            outs = call(*(a.reshape(-1, *a.shape[2:]) for a in arrays))  # nested vmaps fold again
            outs = jax.tree.map(lambda o: o.reshape(axis_size, -1, *o.shape[1:]), outs)
            return outs, jax.tree.map(lambda _: True, outs)

        return call

    @functools.wraps(fn)
    def wrapper(config, *arrays, interpret=None):
        if interpret is None:  # fn's signature: interpret is the last positional argument
            *arrays, interpret = arrays
        return folded(config, interpret)(*arrays)

    return wrapper


def _tile_spec(*block):
    """The block of tile ``t``: leading tile axis squeezed, the rest whole."""
    return pl.BlockSpec((None, *block), lambda t: (t,) + (0,) * len(block))


def _gaussian_alpha(config, feats_ref, j, px, py):
    """Per-pixel terms of Gaussian slot ``j`` (as ``composite._chunk_alpha``)."""
    dx = feats_ref[MEAN_X, j] - px
    dy = feats_ref[MEAN_Y, j] - py
    ca, cb, cc = feats_ref[CONIC_A, j], feats_ref[CONIC_B, j], feats_ref[CONIC_C, j]
    sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
    vis = jnp.exp(-jnp.maximum(sigma, 0.0))
    raw = feats_ref[OPACITY, j] * vis
    alpha = jnp.minimum(raw, config.max_alpha)
    ok = (sigma >= 0.0) & (alpha >= config.min_alpha)
    return dx, dy, ca, cb, cc, vis, raw, alpha, ok


# ---------------------------------------------------------------------------
# Forward.


def _forward_kernel(config, feats_ref, count_ref, pix_ref, rgb_ref, depth_ref, trans_ref, stop_ref):
    """One tile. feats_ref [F, budget], count_ref [1], pix_ref [2, P] ->
    rgb_ref [3, P], depth_ref [P], trans_ref [P], stop_ref [P] (int32)."""
    C = config.chunk_size
    budget = feats_ref.shape[1]
    count = count_ref[0]
    px, py = pix_ref[0, :], pix_ref[1, :]
    P = px.shape[0]

    def gaussian(j, s):
        T, done, stop, r, g, b, d = s
        *_, alpha, ok = _gaussian_alpha(config, feats_ref, j, px, py)
        ok = ok & ~done
        T_next = T * (1.0 - jnp.where(ok, alpha, 0.0))
        stops = ok & (T_next <= config.min_transmittance)
        a = jnp.where(ok & ~stops, alpha, 0.0)
        w = a * T
        return (
            T * (1.0 - a),
            done | stops,
            jnp.where(stops, j, stop),
            r + w * feats_ref[RED, j],
            g + w * feats_ref[GREEN, j],
            b + w * feats_ref[BLUE, j],
            d + w * feats_ref[DEPTH, j],
        )

    def chunk(state):
        k, _, s = state
        first = k * C
        s = lax.fori_loop(first, jnp.minimum(first + C, count), gaussian, s)
        alive = jnp.min(s[1].astype(jnp.int32)) == 0  # some pixel still composites
        return k + 1, alive, s

    num_chunks = lax.div(count + (C - 1), C)
    zeros = jnp.zeros((P,), jnp.float32)
    init = (jnp.ones((P,), jnp.float32), jnp.zeros((P,), jnp.bool_), jnp.full((P,), budget, jnp.int32), zeros, zeros, zeros, zeros)
    _, _, (T, _, stop, r, g, b, d) = lax.while_loop(
        lambda state: (state[0] < num_chunks) & state[1], chunk, (0, True, init)
    )
    rgb_ref[0, :] = r
    rgb_ref[1, :] = g
    rgb_ref[2, :] = b
    depth_ref[...] = d
    trans_ref[...] = T
    stop_ref[...] = stop


@_fold_batch
def _forward(config, feats_t, counts, pix_t, interpret):
    """feats_t [T, F, budget], counts [T, 1], pix_t [T, 2, P] -> rgb_t [T, 3, P], depth, trans, stop [T, P]."""
    num_tiles, F, budget = feats_t.shape
    P = pix_t.shape[-1]
    f32 = jnp.float32
    return _call(
        functools.partial(_forward_kernel, config),
        out_shape=(
            jax.ShapeDtypeStruct((num_tiles, 3, P), f32),
            jax.ShapeDtypeStruct((num_tiles, P), f32),
            jax.ShapeDtypeStruct((num_tiles, P), f32),
            jax.ShapeDtypeStruct((num_tiles, P), jnp.int32),
        ),
        in_specs=[_tile_spec(F, budget), _tile_spec(1), _tile_spec(2, P)],
        out_specs=(_tile_spec(3, P), _tile_spec(P), _tile_spec(P), _tile_spec(P)),
        num_tiles=num_tiles,
        interpret=interpret,
    )(feats_t, counts, pix_t)


# ---------------------------------------------------------------------------
# Backward.


def _backward_kernel(
    config, feats_ref, count_ref, pix_ref, trans_ref, stop_ref, g_rgb_ref, g_depth_ref, g_trans_ref, grad_ref
):
    """One tile, back to front. grad_ref [F, budget] receives the cotangent of feats_ref."""
    C = config.chunk_size
    F, budget = feats_ref.shape
    count = count_ref[0]
    px, py = pix_ref[0, :], pix_ref[1, :]
    stop = stop_ref[...]
    T_final = trans_ref[...]
    g_r, g_g, g_b = g_rgb_ref[0, :], g_rgb_ref[1, :], g_rgb_ref[2, :]
    g_d = g_depth_ref[...]
    g_T = g_trans_ref[...]
    # Slots at or past min(count, last stop) never contributed.
    last = jnp.minimum(count, jnp.max(stop))
    num_chunks = lax.div(last + (C - 1), C)
    zeros = jnp.zeros((C,), jnp.float32)
    lane = lax.broadcasted_iota(jnp.int32, (C,), 0)

    def zero_chunk(k, carry):
        first = pl.multiple_of(k * C, C)
        for f in range(F):
            grad_ref[f, pl.ds(first, C)] = zeros
        return carry

    lax.fori_loop(num_chunks, budget // C, zero_chunk, 0)

    def chunk(i, carry):
        first = pl.multiple_of((num_chunks - 1 - i) * C, C)
        end = jnp.minimum(first + C, last)

        def gaussian(i2, s):
            T_after, R_after, acc = s
            j = end - 1 - i2
            dx, dy, ca, cb, cc, vis, raw, alpha, ok = _gaussian_alpha(config, feats_ref, j, px, py)
            keep = ok & (j < stop)
            alpha = jnp.where(keep, alpha, 0.0)
            one_minus = 1.0 - alpha
            T = T_after / one_minus  # >= T_final > min_transmittance: safe
            w = alpha * T
            cr, cg, cb_, z = feats_ref[RED, j], feats_ref[GREEN, j], feats_ref[BLUE, j], feats_ref[DEPTH, j]
            q = g_r * cr + g_g * cg + g_b * cb_ + g_d * z
            g_alpha = T * q - R_after / one_minus
            g_raw = jnp.where(keep & (raw < config.max_alpha), g_alpha, 0.0)
            g_sigma = -g_raw * raw
            values = (
                jnp.sum(g_sigma * (ca * dx + cb * dy)),
                jnp.sum(g_sigma * (cb * dx + cc * dy)),
                jnp.sum(g_sigma * 0.5 * dx * dx),
                jnp.sum(g_sigma * dx * dy),
                jnp.sum(g_sigma * 0.5 * dy * dy),
                jnp.sum(g_raw * vis),
                jnp.sum(w * g_r),
                jnp.sum(w * g_g),
                jnp.sum(w * g_b),
                jnp.sum(w * g_d),
            )
            here = lane == j - first
            acc = tuple(jnp.where(here, v, a) for v, a in zip(values, acc))
            return T, R_after + w * q, acc

        T, R, acc = lax.fori_loop(0, end - first, gaussian, (*carry, (zeros,) * F))
        for f in range(F):
            grad_ref[f, pl.ds(first, C)] = acc[f]
        return T, R

    lax.fori_loop(0, num_chunks, chunk, (T_final, g_T * T_final))


@_fold_batch
def _backward(config, feats_t, counts, pix_t, trans, stop, g_rgb_t, g_depth, g_trans, interpret):
    num_tiles, F, budget = feats_t.shape
    P = pix_t.shape[-1]
    return _call(
        functools.partial(_backward_kernel, config),
        out_shape=jax.ShapeDtypeStruct(feats_t.shape, jnp.float32),
        in_specs=[
            _tile_spec(F, budget),
            _tile_spec(1),
            _tile_spec(2, P),
            _tile_spec(P),
            _tile_spec(P),
            _tile_spec(3, P),
            _tile_spec(P),
            _tile_spec(P),
        ],
        out_specs=_tile_spec(F, budget),
        num_tiles=num_tiles,
        interpret=interpret,
    )(feats_t, counts, pix_t, trans, stop, g_rgb_t, g_depth, g_trans)


# ---------------------------------------------------------------------------
# The compositor (``composite.composite_custom``'s signature).


def _prepare(config, feats, counts, pix):
    _check(config, feats, pix)
    feats_t = jnp.swapaxes(feats, 1, 2)  # [T, F, budget]: one row per feature
    counts = counts.astype(jnp.int32)[:, None]  # [T, 1]
    pix_t = jnp.swapaxes(pix, 1, 2)  # [T, 2, P]
    return feats_t, counts, pix_t


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def composite(config, feats, counts, pix):
    """Composite all tiles: feats [T, B, F] (float32), counts [T], pix [T, P, 2] ->
    rgb [T, P, 3], depth [T, P] (sum w z), transmittance [T, P]."""
    out, _ = _composite_fwd(config, feats, counts, pix)
    return out


def _composite_fwd(config, feats, counts, pix):
    feats_t, counts_2d, pix_t = _prepare(config, feats, counts, pix)
    rgb_t, depth, trans, stop = _forward(config, feats_t, counts_2d, pix_t, interpret_mode())
    return (jnp.swapaxes(rgb_t, 1, 2), depth, trans), (feats_t, counts_2d, pix_t, trans, stop)


def _composite_bwd(config, res, cotangents):
    feats_t, counts_2d, pix_t, trans, stop = res
    g_rgb, g_depth, g_trans = cotangents
    grads_t = _backward(
        config,
        feats_t,
        counts_2d,
        pix_t,
        trans,
        stop,
        jnp.swapaxes(g_rgb, 1, 2).astype(jnp.float32),
        g_depth.astype(jnp.float32),
        g_trans.astype(jnp.float32),
        interpret_mode(),
    )
    return jnp.swapaxes(grads_t, 1, 2), None, None


composite.defvjp(_composite_fwd, _composite_bwd)
