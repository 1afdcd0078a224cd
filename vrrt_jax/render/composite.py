"""The XLA compositor: tiles' Gaussians composited front to back in chunks, and its custom backward.

Step 3 of ``rasterize`` (its module docstring has the whole pipeline). Tiles
sorted busiest first are split into ``RasterConfig.tile_groups`` groups; in a
group all tiles step through the same chunk index (each chunk, gathered from
the flat list of ``rasterize.prepare_tiles``, is vmapped over tiles), and its
loop ends after the group's busiest tile's last chunk or once every pixel has
stopped. ``composite_custom`` (a ``jax.custom_vjp``) walks the chunks back to
front in the backward pass and recovers the transmittance by dividing by
``1 - alpha`` (gsplat's approach), so nothing per pixel and per Gaussian is
stored; ``composite_autodiff`` is the same forward as a checkpointed scan,
the reference for that backward. ``vrrt_jax.render.pallas_composite`` runs
the same math as Pallas kernels.

Both take ``(config, feats [M, F], starts [T], counts [T], pix [T, P, 2])``
and return ``(rgb [T, P, 3], depth [T, P], transmittance [T, P])``; the rows
of ``feats`` are laid out as ``vrrt_jax.render.features`` says.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from vrrt_jax.render.features import CONIC_A, CONIC_B, CONIC_C, COLOR, DEPTH, MEAN_X, MEAN_Y, OPACITY

if TYPE_CHECKING:  # (rasterize imports this module)
    from vrrt_jax.render.rasterize import RasterConfig

# Full float32 products, as in ``rasterize`` (GPUs may otherwise use TF32 for f32 dots).
_matmul = functools.partial(jnp.matmul, precision=lax.Precision.HIGHEST)


class _Carry(NamedTuple):
    """Compositing state of one tile's P pixels (with a leading [T] over tiles)."""

    T: jax.Array  # [P] transmittance
    done: jax.Array  # [P] bool, the pixel has stopped
    stop: jax.Array  # [P] int32 index of the Gaussian that stopped it (budget if none)
    rgb: jax.Array  # [P, 3] sum_i w_i c_i
    depth: jax.Array  # [P] sum_i w_i z_i


_LN2_HI, _LN2_LO = 0.693145751953125, 1.4286068203094172e-06  # ln 2 = hi + lo, hi exact in 9 bits
_INV_FACTORIALS = tuple(1.0 / math.factorial(k) for k in range(8))


@jax.custom_jvp
def exp_neg(x: jax.Array) -> jax.Array:
    """exp(x) for float32 x <= 0, faster than ``jnp.exp`` on XLA's CPU backend (BENCHMARKS.md, section 12).

    Cody-Waite reduction x = n ln 2 + r with |r| <= ln(2) / 2, a degree-7
    Taylor polynomial for e^r (remainder under 6e-9) and 2^n from the exponent
    bits: relative error about 2e-7 (``tests/test_rasterize.py``). Results
    below 2^-126 flush to zero. Compositing evaluates one per pixel and
    Gaussian, forward and backward; on a 2-core CPU ``jnp.exp`` was the
    largest single cost of the backward pass.
    """
    x = jnp.maximum(x, -87.0)
    n = jnp.round(x * (1.0 / math.log(2.0)))
    r = (x - n * _LN2_HI) - n * _LN2_LO
    p = _INV_FACTORIALS[7]
    for c in _INV_FACTORIALS[6::-1]:
        p = p * r + c
    scale = lax.bitcast_convert_type((n.astype(jnp.int32) + 127) << 23, jnp.float32)
    return p * scale


@exp_neg.defjvp
def _exp_neg_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = exp_neg(x)
    return y, y * jnp.where(x > -87.0, dx, 0.0)


def _chunk_alpha(config: RasterConfig, f: jax.Array, valid: jax.Array, pix: jax.Array):
    """Alpha of a chunk of Gaussians ``f`` [C, F] at pixel centres ``pix`` [P, 2]."""
    dx = f[None, :, MEAN_X] - pix[:, 0:1]  # [P, C]
    dy = f[None, :, MEAN_Y] - pix[:, 1:2]
    ca, cb, cc = f[:, CONIC_A], f[:, CONIC_B], f[:, CONIC_C]
    sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
    vis = exp_neg(-jnp.maximum(sigma, 0.0))
    raw = f[:, OPACITY] * vis
    alpha = jnp.minimum(raw, config.max_alpha)
    ok = valid[None, :] & (sigma >= 0) & (alpha >= config.min_alpha)
    return dx, dy, vis, raw, alpha, ok


def _forward_chunk(config: RasterConfig, f, valid, pix, first, carry: _Carry) -> _Carry:
    """Composite Gaussians ``f`` [C, F] (tile slots ``first ...``) behind ``carry``."""
    *_, alpha, ok = _chunk_alpha(config, f, valid, pix)
    alpha = jnp.where(ok, alpha, 0.0)
    # The transmittance after each Gaussian is non-increasing, so the stopping
    # test marks a suffix of the chunk and a prefix is composited; within that
    # prefix the transmittance in front of Gaussian i is T_incl[i - 1].
    T_incl = carry.T[:, None] * jnp.cumprod(1.0 - alpha, axis=1)
    stopped = (T_incl <= config.min_transmittance) | carry.done[:, None]
    alpha = jnp.where(stopped, 0.0, alpha)
    T_excl = jnp.concatenate([carry.T[:, None], T_incl[:, :-1]], axis=1)
    w = alpha * T_excl
    newly = stopped[:, -1] & ~carry.done
    return _Carry(
        T=carry.T * jnp.prod(1.0 - alpha, axis=1),
        done=stopped[:, -1],
        stop=jnp.where(newly, first + jnp.argmax(stopped, axis=1).astype(jnp.int32), carry.stop),
        rgb=carry.rgb + _matmul(w, f[:, COLOR]),
        depth=carry.depth + _matmul(w, f[:, DEPTH]),
    )


def _backward_chunk(config: RasterConfig, f, valid, pix, first, stop, g_rgb, g_depth, T_after, R_after):
    """Cotangents [C, F] of chunk ``f`` of one tile, given the state behind it.

    ``T_after`` [P] is the transmittance behind the chunk and ``R_after`` [P]
    the value behind it, R = sum_{j behind} w_j q_j + g_T T_final, where
    q_j = g_rgb . c_j + g_depth z_j. The cotangent of alpha_i is
    T_i q_i - R_i / (1 - alpha_i), and T_i = T_{i+1} / (1 - alpha_i).
    Returns the cotangents and (T, R) in front of the chunk.
    """
    dx, dy, vis, raw, alpha, ok = _chunk_alpha(config, f, valid, pix)
    j = first + jnp.arange(f.shape[0], dtype=jnp.int32)
    keep = ok & (j[None, :] < stop[:, None])
    alpha = jnp.where(keep, alpha, 0.0)
    one_minus = 1.0 - alpha
    suffix_prod = jnp.flip(jnp.cumprod(jnp.flip(one_minus, 1), axis=1), 1)  # prod_{j>=i}
    T = T_after[:, None] / suffix_prod  # >= T_final > min_transmittance: safe
    w = alpha * T
    q = _matmul(g_rgb, f[:, COLOR].T) + g_depth[:, None] * f[None, :, DEPTH]  # [P, C]
    wq = w * q
    R = R_after[:, None] + (jnp.flip(jnp.cumsum(jnp.flip(wq, 1), axis=1), 1) - wq)
    g_alpha = T * q - R / one_minus
    g_raw = jnp.where(keep & (raw < config.max_alpha), g_alpha, 0.0)
    g_sigma = -g_raw * raw
    # Sums over the tile's pixels as products with pixel-coordinate moments: with d = m - u (u relative to
    # the tile's centre, so the terms stay small), sum g dx = m S_1 - S_u, sum g dx^2 = m^2 S_1 -
    # 2 m S_u + S_uu, ...: one [C, P] x [P, 6] product instead of five reductions over [P, C].
    origin = 0.5 * (pix[0] + pix[-1])
    u, v = pix[:, 0] - origin[0], pix[:, 1] - origin[1]
    moments = jnp.stack([jnp.ones_like(u), u, v, u * u, u * v, v * v], axis=1)  # [P, 6]
    s1, su, sv, suu, suv, svv = _matmul(g_sigma.T, moments).T  # each [C]
    mx, my = f[:, MEAN_X] - origin[0], f[:, MEAN_Y] - origin[1]
    sdx, sdy = mx * s1 - su, my * s1 - sv
    sdxx = (mx * mx) * s1 - 2.0 * mx * su + suu
    sdyy = (my * my) * s1 - 2.0 * my * sv + svv
    sdxy = (mx * my) * s1 - mx * sv - my * su + suv
    ca, cb, cc = f[:, CONIC_A], f[:, CONIC_B], f[:, CONIC_C]
    colour_depth = _matmul(w.T, jnp.concatenate([g_rgb, g_depth[:, None]], axis=1))  # [C, 4]
    g_chunk = jnp.concatenate(
        [
            jnp.stack([ca * sdx + cb * sdy, cb * sdx + cc * sdy, 0.5 * sdxx, sdxy, 0.5 * sdyy,
                       jnp.sum(g_raw * vis, axis=0)], axis=-1),
            colour_depth,
        ],
        axis=-1,
    )
    return g_chunk, T_after / suffix_prod[:, 0], R[:, 0] + wq[:, 0]


def _init_carry(budget: int, pix: jax.Array) -> _Carry:
    """Empty state for tiles with pixel centres ``pix`` [T, P, 2]."""
    shape = pix.shape[:2]
    return _Carry(
        T=jnp.ones(shape, pix.dtype),
        done=jnp.zeros(shape, bool),
        stop=jnp.full(shape, budget, jnp.int32),
        rgb=jnp.zeros((*shape, 3), pix.dtype),
        depth=jnp.zeros(shape, pix.dtype),
    )


def _chunk_slots(feats, starts, counts, k, chunk):
    """Slots [T, C] of chunk ``k`` of every tile in the flat list, their validity [T, C], the first index."""
    first = k * chunk
    j = first + jnp.arange(chunk, dtype=jnp.int32)
    valid = j[None, :] < counts[:, None]
    slots = jnp.where(valid, starts[:, None] + j[None, :], feats.shape[0])  # out of range where invalid
    return slots, valid, first


def _chunk_inputs(feats, starts, counts, k, chunk):
    """Chunk ``k`` of every tile: features [T, C, F] (gathered from the flat [M, F] list), validity [T, C],
    the first index, and the slots."""
    slots, valid, first = _chunk_slots(feats, starts, counts, k, chunk)
    f = jnp.take(feats, slots, axis=0, mode="fill", fill_value=0.0)
    return f, valid, first, slots


# All tiles of a group advance through the same chunk index k (a scalar); each chunk is vmapped over tiles.
_TILES = (0, 0, 0, None, 0)


def _groups(config: RasterConfig, num_tiles: int) -> list[tuple[int, int]]:
    edges = tile_group_edges(num_tiles, config.tile_groups)
    return list(zip(edges, edges[1:]))


def _composite_loop(config: RasterConfig, feats, starts, counts, pix) -> _Carry:
    """Front to back over chunks until every tile's list ends or all pixels stop."""
    chunk = config.chunk_size
    num_chunks = (jnp.max(counts) + chunk - 1) // chunk
    step = jax.vmap(functools.partial(_forward_chunk, config), in_axes=_TILES)

    def cond(state):
        k, carry = state
        return (k < num_chunks) & ~jnp.all(carry.done)

    def body(state):
        k, carry = state
        f, valid, first, _ = _chunk_inputs(feats, starts, counts, k, chunk)
        return k + 1, step(f, valid, pix, first, carry)

    _, carry = lax.while_loop(cond, body, (jnp.int32(0), _init_carry(config.max_gaussians_per_tile, pix)))
    return carry


def _composite_groups(config: RasterConfig, feats, starts, counts, pix) -> _Carry:
    """``_composite_loop`` over each group of tiles (busiest first), concatenated."""
    parts = [_composite_loop(config, feats, starts[a:b], counts[a:b], pix[a:b]) for a, b in _groups(config, len(counts))]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def composite_custom(config: RasterConfig, feats, starts, counts, pix):
    """Composite tiles: feats [M, F] the flat front-to-back list, starts and counts [T] each tile's
    range in it (tiles sorted busiest first, see ``RasterConfig.tile_groups``), pix [T, P, 2] ->
    rgb [T, P, 3], depth [T, P] (sum w z), transmittance [T, P]."""
    carry = _composite_groups(config, feats, starts, counts, pix)
    return carry.rgb, carry.depth, carry.T


def _composite_custom_fwd(config: RasterConfig, feats, starts, counts, pix):
    carry = _composite_groups(config, feats, starts, counts, pix)
    return (carry.rgb, carry.depth, carry.T), (feats, starts, counts, pix, carry.T, carry.stop)


def _composite_custom_bwd(config: RasterConfig, res, cotangents):
    """Back to front over chunks, group by group into one cotangent of the flat list; nothing per
    pixel and Gaussian was stored."""
    feats, starts, counts, pix, T_final, stop = res
    g_rgb, g_depth, g_T = cotangents
    chunk = config.chunk_size
    step = jax.vmap(functools.partial(_backward_chunk, config), in_axes=(*_TILES, 0, 0, 0, 0))
    grads = jnp.zeros_like(feats)
    for a, b in _groups(config, len(counts)):
        g_starts, g_counts, g_pix, g_stop = starts[a:b], counts[a:b], pix[a:b], stop[a:b]
        g_cot = (g_rgb[a:b], g_depth[a:b])

        def body(state, g_starts=g_starts, g_counts=g_counts, g_pix=g_pix, g_stop=g_stop, g_cot=g_cot):
            k, T_after, R_after, grads = state
            f, valid, first, slots = _chunk_inputs(feats, g_starts, g_counts, k, chunk)
            g_chunk, T_before, R_before = step(f, valid, g_pix, first, g_stop, *g_cot, T_after, R_after)
            grads = grads.at[slots].set(g_chunk, mode="drop")  # every valid slot belongs to one tile and chunk
            return k - 1, T_before, R_before, grads

        # Slots at or past min(count, last stop) never contributed to a tile.
        last = jnp.max(jnp.minimum(g_counts, jnp.max(g_stop, axis=1)))
        init = ((last + chunk - 1) // chunk - 1, T_final[a:b], g_T[a:b] * T_final[a:b], grads)
        *_, grads = lax.while_loop(lambda s: s[0] >= 0, body, init)
    return grads, None, None, None


composite_custom.defvjp(_composite_custom_fwd, _composite_custom_bwd)


def composite_autodiff(config: RasterConfig, feats, starts, counts, pix):
    """The same forward as a checkpointed scan over all chunks of all tiles (reverse-mode friendly)."""
    chunk = config.chunk_size
    budget = config.max_gaussians_per_tile
    step = jax.vmap(functools.partial(_forward_chunk, config), in_axes=_TILES)

    @jax.checkpoint
    def body(carry, k):
        f, valid, first, _ = _chunk_inputs(feats, starts, counts, k, chunk)
        return step(f, valid, pix, first, carry), None

    ks = jnp.arange(budget // chunk, dtype=jnp.int32)
    carry, _ = lax.scan(body, _init_carry(budget, pix), ks)
    return carry.rgb, carry.depth, carry.T


def tile_group_edges(num_tiles: int, groups: int) -> list[int]:
    """Static edges ``[0, ..., num_tiles]`` of ``RasterConfig.tile_groups`` groups of tiles sorted busiest first:
    the group edges are ``ceil(num_tiles / 2**k)`` for k = groups - 1 ... 1 (empty groups dropped)."""
    edges = [0] + [math.ceil(num_tiles / 2**k) for k in range(groups - 1, 0, -1)] + [num_tiles]
    return sorted(set(edges))
