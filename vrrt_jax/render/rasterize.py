"""Tile-based 3D Gaussian splatting in pure JAX, with gsplat's 3DGS rules.

``rasterize`` is jit-, vmap- and grad-compatible, and every shape is static:

1. ``project_gaussians``: EWA projection of each Gaussian (world -> camera ->
   pixels), 0.3 px^2 low-pass dilation, culling. Its square extent is 3 sigma
   (gsplat's), or less where the opacity is low: alpha = o exp(-Q/2) falls
   below ``min_alpha`` at Q = 2 ln(o / min_alpha) (``exact_tiles``).
2. Binning: one depth argsort per image gives integer ranks; every
   (tile, Gaussian) candidate of a Gaussian's square gets the int32 key
   ``tile * N + rank``, or a sentinel where no pixel centre of the tile lies
   inside the ellipse Q <= 2 ln(o / min_alpha) (``exact_tiles``: such a tile
   would only skip the Gaussian at every pixel). One sort of the keys orders
   the hits by tile, then front to back, in one flat [M] list;
   ``searchsorted`` gives each tile's ``[start, start + count)`` range, of
   which at most ``max_gaussians_per_tile`` are composited.
3. Compositing, front to back in chunks of ``chunk_size`` Gaussians. Tiles
   sorted busiest first are split into ``tile_groups`` groups; in a group all
   tiles step through the same chunk index (each chunk, gathered from the
   flat list, is vmapped over tiles), and its loop ends after the group's
   busiest tile's last chunk or once every pixel has stopped. A
   ``jax.custom_vjp`` walks the chunks back to front in the backward pass and
   recovers the transmittance by dividing by ``1 - alpha`` (gsplat's
   approach), so nothing per pixel and per Gaussian is stored.
   ``RasterConfig(compositor="pallas")`` runs the same math as per-tile Pallas
   kernels instead (``vrrt_jax.render.pallas_composite``); this XLA loop stays
   the default and the reference.

Pixel conventions are ``vrrt_jax.camera``'s: OpenCV axes, continuous pixel
coordinates, pixel ``(v, u)`` evaluated at its centre ``(u + 0.5, v + 0.5)``.

Per pixel, Gaussians ``i`` in increasing depth composite as
``alpha_i = min(max_alpha, o_i exp(-sigma_i))``, ``sigma_i = 0.5 d^T conic d``;
a Gaussian is skipped if ``alpha_i < min_alpha`` or ``sigma_i < 0``, and the
pixel stops (that Gaussian and all later ones excluded) as soon as
``T (1 - alpha_i) <= min_transmittance`` (gsplat's test).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from vrrt_jax.camera import Camera

# Layout of the per-Gaussian feature rows gathered into tiles.
_MX, _MY, _CA, _CB, _CC, _OPACITY = 0, 1, 2, 3, 4, 5
_COLOR = slice(6, 9)
_DEPTH = 9

# Full float32 products everywhere (GPUs may otherwise use TF32 for f32 dots,
# which moves projected centres by fractions of a pixel).
_matmul = functools.partial(jnp.matmul, precision=lax.Precision.HIGHEST)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Gaussians:
    """World-frame 3D Gaussians (all fields traced).

    Attributes:
      means: [N, 3] centres in metres, world frame.
      quats: [N, 4] orientations (w, x, y, z); need not be normalised (a zero
        quaternion means identity).
      scales: [N, 3] standard deviations along the local axes, metres.
      opacities: [N] in [0, 1].
      colors: [N, 3] RGB in [0, 1] (view dependence is evaluated upstream).
    """

    means: jax.Array
    quats: jax.Array
    scales: jax.Array
    opacities: jax.Array
    colors: jax.Array


@dataclasses.dataclass(frozen=True)
class RasterConfig:
    """Static rasterizer settings (hashable: pass as a static argument).

    Attributes:
      tile_size: tile edge in pixels.
      max_gaussians_per_tile: static per-tile budget; a multiple of
        ``chunk_size``. Hits beyond it (the back-most) are dropped and counted
        in ``RenderOutput.overflow``.
      chunk_size: Gaussians composited per step.
      intersections_per_gaussian: the static number of (tile, Gaussian) hits
        is ``N * intersections_per_gaussian + num_tiles`` (the extra
        ``num_tiles`` lets one Gaussian cover the whole image). The back-most
        Gaussians' hits beyond it are dropped and counted in ``overflow``.
      near: Gaussians with camera-frame depth below this (metres) are culled.
      eps2d: low-pass dilation added to the 2D covariance diagonal (px^2).
      max_alpha: alpha clamp (3DGS's 0.99; gsplat's kernels use 0.999).
      min_alpha: Gaussians with alpha below this are skipped at a pixel.
      min_transmittance: a pixel stops once its transmittance would fall to or
        below this.
      jacobian_clip: gsplat's clamp of the projection Jacobian: x/z and y/z are
        clipped to the frustum widened by this fraction of tan(fov/2).
      active_tile_fraction: composite only the busiest ``ceil(fraction *
        num_tiles)`` tiles (a static bound; the rest show the background).
        A robot covers a small part of the image, so most tiles are empty and
        compositing them all wastes most of the work. Hits of non-empty tiles
        left out are dropped and counted in ``overflow``. 1.0 composites every
        tile (the default: exact). The planner uses 0.5
        (``objective.planning_raster``).
      tile_groups: tiles are composited busiest first in this many groups of
        growing size (the last holds half of the tiles, the one before a
        quarter, ...; the first two the busiest ``1 / 2**(groups - 1)`` each),
        and each group's chunk loop runs only to its own busiest tile. A robot
        fills a few tiles densely and most sparsely (the shipped Panda at
        480^2: busiest tile about 500 hits, mean 19), so one loop for all
        tiles would do the busiest tile's work everywhere. The image is the
        same for any value; 1 is a single group.
      custom_vjp: use the hand-written back-to-front backward pass. If False,
        compositing is differentiated by autodiff through a checkpointed scan
        over chunks (slower; a reference for the custom backward).
      compositor: ``"xla"`` (the default and the reference: the chunked loop
        below) or ``"pallas"``: the same math as per-tile Pallas kernels,
        forward and backward (``pallas_composite``), which keep the per pixel x
        Gaussian terms out of HBM. Interpreted on CPU; on GPU it targets the
        Triton backend (see that module).
        Needs ``custom_vjp``, a power-of-two ``tile_size`` and ``chunk_size``,
        and float32 inputs.
      exact_tiles: pair a Gaussian with a tile only if its alpha reaches
        ``min_alpha`` at some pixel centre of the tile: the square extent
        shrinks to ``min(3, sqrt(2 ln(o / min_alpha)))`` sigma and an exact
        ellipse-rectangle test drops the tiles of the square that the ellipse
        misses. The image is the same (those pairs composite nothing); fewer
        pairs are composited (about a fifth fewer for the shipped robots at
        96^2). False: gsplat's 3-sigma square.
    """

    tile_size: int = 16
    max_gaussians_per_tile: int = 256
    chunk_size: int = 32
    intersections_per_gaussian: int = 8
    near: float = 0.01
    eps2d: float = 0.3
    max_alpha: float = 0.99
    min_alpha: float = 1.0 / 255.0
    min_transmittance: float = 1e-4
    jacobian_clip: float = 0.3
    active_tile_fraction: float = 1.0
    tile_groups: int = 5
    custom_vjp: bool = True
    compositor: str = "xla"
    exact_tiles: bool = True

    def __post_init__(self):
        if self.tile_size < 1 or self.chunk_size < 1:
            raise ValueError("tile_size and chunk_size must be positive")
        if self.max_gaussians_per_tile < 1 or self.max_gaussians_per_tile % self.chunk_size:
            raise ValueError(
                f"max_gaussians_per_tile ({self.max_gaussians_per_tile}) must be a positive "
                f"multiple of chunk_size ({self.chunk_size})"
            )
        if self.intersections_per_gaussian < 0:
            raise ValueError("intersections_per_gaussian must be >= 0")
        if not 0.0 < self.active_tile_fraction <= 1.0:
            raise ValueError(f"active_tile_fraction must be in (0, 1], got {self.active_tile_fraction}")
        if self.tile_groups < 1:
            raise ValueError(f"tile_groups must be >= 1, got {self.tile_groups}")
        if self.compositor not in ("xla", "pallas"):
            raise ValueError(f"compositor must be 'xla' or 'pallas', got {self.compositor!r}")
        if self.compositor == "pallas":
            if not self.custom_vjp:
                raise ValueError("compositor='pallas' has its own backward pass: it needs custom_vjp=True")
            for name in ("tile_size", "chunk_size"):
                v = getattr(self, name)
                if v & (v - 1):
                    raise ValueError(f"compositor='pallas' needs a power-of-two {name}, got {v}")
            need = pallas_block_bytes(self)
            if need > PALLAS_BLOCK_BYTES:
                raise ValueError(
                    f"compositor='pallas': a tile of {self.tile_size}x{self.tile_size} px with chunks of "
                    f"{self.chunk_size} needs about {need // 1024} KiB of on-chip memory per program, more than "
                    f"the {PALLAS_BLOCK_BYTES // 1024} KiB a block may have (Hopper: 227 KiB); use smaller tiles "
                    "or chunks")


# On-chip memory one thread block may use on the GPUs the Pallas kernels target (Hopper: 227 KiB of
# shared memory). A Triton kernel that needs more made XLA's compiler crash instead of raising.
PALLAS_BLOCK_BYTES = 227 * 1024


def pallas_block_bytes(config: RasterConfig) -> int:
    """An upper estimate of the on-chip bytes one tile program of ``pallas_composite`` holds: its
    per-pixel vectors (pixel centres, transmittance, colour, depth, stop index, the backward's
    cotangents and carries: 16 of ``tile_size**2`` float32) and its per-chunk cotangent vectors
    (10 features of ``chunk_size``), double-buffered."""
    pixels = config.tile_size * config.tile_size
    return 2 * 4 * (16 * pixels + 10 * config.chunk_size)


class Projected(NamedTuple):
    """Gaussians projected into one camera.

    Attributes:
      means2d: [N, 2] centres in continuous pixel coordinates (u, v).
      conics: [N, 3] upper triangle (a, b, c) of the inverse dilated 2D
        covariance, px^-2.
      depths: [N] camera-frame z of the centres, metres.
      radii: [N] square extent in pixels (integer-valued float, no gradient):
        3 sigma, or less at low opacity (``RasterConfig.exact_tiles``); 0 where culled.
      valid: [N] bool, not culled.
      cutoff: [N] the largest Q = d^T conic d (d in px) at which the alpha
        still reaches ``min_alpha`` (inf without ``exact_tiles``; no gradient).
    """

    means2d: jax.Array
    conics: jax.Array
    depths: jax.Array
    radii: jax.Array
    valid: jax.Array
    cutoff: jax.Array


class RenderOutput(NamedTuple):
    """Attributes:

    rgb: [H, W, 3] composited over the background.
    alpha: [H, W] accumulated opacity ``1 - T_final``, in [0, 1].
    depth: [H, W] alpha-normalised expected depth ``sum_i w_i z_i / alpha``,
      metres; 0 where nothing was composited.
    overflow: [] int32, (tile, Gaussian) hits dropped because a static budget
      was exceeded (0 means the image is exact).
    """

    rgb: jax.Array
    alpha: jax.Array
    depth: jax.Array
    overflow: jax.Array


# ---------------------------------------------------------------------------
# Projection.


def quat_to_rotmat(quats: jax.Array) -> jax.Array:
    """Rotation matrices [..., 3, 3] from quaternions [..., 4] (w, x, y, z).

    Quaternions are normalised; a (near-)zero one maps to the identity, with a
    finite gradient.
    """
    n2 = jnp.sum(quats * quats, axis=-1, keepdims=True)
    ok = n2 > 1e-20
    identity = jnp.array([1.0, 0.0, 0.0, 0.0], quats.dtype)
    q = jnp.where(ok, quats, identity)
    q = q * lax.rsqrt(jnp.sum(q * q, axis=-1, keepdims=True))
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def project_gaussians(
    gaussians: Gaussians, camera: Camera, config: RasterConfig = RasterConfig()
) -> Projected:
    """EWA-project world Gaussians into ``camera`` (gsplat's pinhole model).

    The 2D covariance is ``J R_cw Sigma R_cw^T J^T + eps2d I`` with
    ``Sigma = R S S^T R^T`` and ``J`` the perspective Jacobian at the centre
    (with x/z, y/z clipped as in gsplat). Gaussians are culled if their depth
    is below ``near``, the covariance is degenerate, or their square
    ``mean +- radius`` misses the image.
    """
    dtype = jnp.result_type(gaussians.means.dtype, jnp.float32)
    means = gaussians.means.astype(dtype)
    R_cw = camera.R_cam_world.astype(dtype)
    p = _matmul(means, R_cw.T) + camera.t_cam_world.astype(dtype)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    in_front = z >= config.near
    z = jnp.where(in_front, z, 1.0)  # safe before dividing
    rz = 1.0 / z

    # Camera-frame 3D covariance: M M^T with M = R_cw R S.
    M = _matmul(R_cw, quat_to_rotmat(gaussians.quats.astype(dtype))) * gaussians.scales.astype(dtype)[:, None, :]
    cov = _matmul(M, jnp.swapaxes(M, -1, -2))

    fx, fy = jnp.asarray(camera.fx, dtype), jnp.asarray(camera.fy, dtype)
    cx, cy = jnp.asarray(camera.cx, dtype), jnp.asarray(camera.cy, dtype)
    W, H = camera.width, camera.height
    tan_x, tan_y = 0.5 * W / fx, 0.5 * H / fy
    clip = config.jacobian_clip
    tx = z * jnp.clip(x * rz, -(cx / fx + clip * tan_x), (W - cx) / fx + clip * tan_x)
    ty = z * jnp.clip(y * rz, -(cy / fy + clip * tan_y), (H - cy) / fy + clip * tan_y)
    zero = jnp.zeros_like(z)
    J = jnp.stack(
        [
            jnp.stack([fx * rz, zero, -fx * tx * rz * rz], axis=-1),
            jnp.stack([zero, fy * rz, -fy * ty * rz * rz], axis=-1),
        ],
        axis=-2,
    )  # [N, 2, 3]
    cov2d = _matmul(_matmul(J, cov), jnp.swapaxes(J, -1, -2))
    a = cov2d[:, 0, 0] + config.eps2d
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + config.eps2d
    det = a * c - b * b
    ok_det = det > 0
    det = jnp.where(ok_det, det, 1.0)
    conics = jnp.stack([c / det, -b / det, a / det], axis=-1)
    means2d = jnp.stack([fx * x * rz + cx, fy * y * rz + cy], axis=-1)

    # Extent from the larger eigenvalue (gsplat: 3 sigma, floor 0.01 under the sqrt); at opacity o the
    # alpha o exp(-Q / 2) reaches min_alpha only where Q <= 2 ln(o / min_alpha).
    a_, c_, det_ = (lax.stop_gradient(v) for v in (a, c, det))
    half_trace = 0.5 * (a_ + c_)
    lambda_max = half_trace + jnp.sqrt(jnp.maximum(0.01, half_trace * half_trace - det_))
    if config.exact_tiles:
        o = lax.stop_gradient(jnp.asarray(gaussians.opacities, dtype))
        cutoff = 2.0 * jnp.log(jnp.maximum(o, 1e-30) / config.min_alpha)
        cutoff = jnp.where(o > 0, cutoff, -1.0)
        sigmas = jnp.sqrt(jnp.clip(cutoff, 0.0, 9.0))
    else:
        cutoff = jnp.full_like(z, jnp.inf)
        sigmas = 3.0
    radius = jnp.ceil(sigmas * jnp.sqrt(jnp.maximum(lambda_max, 0.0)))
    u, v = lax.stop_gradient(means2d[:, 0]), lax.stop_gradient(means2d[:, 1])
    on_screen = (u + radius > 0) & (u - radius < W) & (v + radius > 0) & (v - radius < H)
    finite = (
        jnp.isfinite(radius)
        & jnp.all(jnp.isfinite(means2d), axis=-1)
        & jnp.all(jnp.isfinite(conics), axis=-1)
    )
    valid = in_front & ok_det & on_screen & finite & (radius > 0)
    return Projected(
        means2d=means2d,
        conics=conics,
        depths=p[:, 2],
        radii=jnp.where(valid, radius, 0.0),
        valid=valid,
        cutoff=cutoff,
    )


# ---------------------------------------------------------------------------
# Binning into tiles.


def _tile_touches_ellipse(proj: Projected, gid, tile_x, tile_y, tile_size: int):
    """Whether some pixel centre of tile (tile_x, tile_y) lies where Q <= cutoff for Gaussian ``gid``.

    Q(d) = d^T conic d is convex, so over the rectangle of the tile's pixel
    centres it is 0 if the centre lies inside, else smallest on an edge; on
    each edge it is a 1-D quadratic minimised in closed form and clamped.
    A relative slack of 1e-4 keeps pixels at the threshold (float rounding).
    """
    ts = float(tile_size)
    mx = lax.stop_gradient(proj.means2d[gid, 0])
    my = lax.stop_gradient(proj.means2d[gid, 1])
    ca, cb, cc = (lax.stop_gradient(proj.conics[gid, i]) for i in range(3))
    x0 = tile_x.astype(mx.dtype) * ts + 0.5 - mx  # the rectangle relative to the centre
    x1 = x0 + (ts - 1.0)
    y0 = tile_y.astype(mx.dtype) * ts + 0.5 - my
    y1 = y0 + (ts - 1.0)
    safe_ca = jnp.where(ca > 0, ca, 1.0)
    safe_cc = jnp.where(cc > 0, cc, 1.0)

    def along_x(y):  # min over dx in [x0, x1] at fixed dy = y
        dx = jnp.clip(-cb * y / safe_ca, x0, x1)
        return ca * dx * dx + 2.0 * cb * dx * y + cc * y * y

    def along_y(x):  # min over dy in [y0, y1] at fixed dx = x
        dy = jnp.clip(-cb * x / safe_cc, y0, y1)
        return ca * x * x + 2.0 * cb * x * dy + cc * dy * dy

    q_min = jnp.minimum(jnp.minimum(along_x(y0), along_x(y1)), jnp.minimum(along_y(x0), along_y(x1)))
    inside = (x0 <= 0) & (x1 >= 0) & (y0 <= 0) & (y1 >= 0)
    cutoff = proj.cutoff[gid]
    return inside | (q_min <= cutoff * (1.0 + 1e-4))


def _bin_gaussians(proj: Projected, config: RasterConfig, tiles_x: int, tiles_y: int):
    """Every tile's Gaussians, front to back, in one flat list.

    Returns:
      ids: [M] int32 Gaussian index of each slot, sorted by tile, then depth
        (``M = N * intersections_per_gaussian + num_tiles``; slots past the
        last hit are arbitrary).
      starts: [num_tiles] int32 first slot of each tile.
      counts: [num_tiles] int32 hits of each tile composited (at most ``max_gaussians_per_tile``).
      overflow: [] int32 hits dropped by either static budget (candidates, for the list's).
    """
    n = proj.depths.shape[0]
    num_tiles = tiles_x * tiles_y
    budget = config.max_gaussians_per_tile
    max_isects = n * config.intersections_per_gaussian + num_tiles
    if (num_tiles + 1) * n >= 2**31:
        raise ValueError(f"{num_tiles} tiles x {n} Gaussians overflow the int32 sort key")
    ts = float(config.tile_size)
    i32 = jnp.int32

    # Tile rectangle [min, max) of each Gaussian's square (gsplat's isect_tiles).
    tile_r = proj.radii / ts
    tile_u = lax.stop_gradient(proj.means2d[:, 0]) / ts
    tile_v = lax.stop_gradient(proj.means2d[:, 1]) / ts
    tile_u = jnp.where(proj.valid, tile_u, 0.0)  # culled centres may be garbage
    tile_v = jnp.where(proj.valid, tile_v, 0.0)
    x0 = jnp.clip(jnp.floor(tile_u - tile_r), 0, tiles_x).astype(i32)
    x1 = jnp.clip(jnp.ceil(tile_u + tile_r), 0, tiles_x).astype(i32)
    y0 = jnp.clip(jnp.floor(tile_v - tile_r), 0, tiles_y).astype(i32)
    y1 = jnp.clip(jnp.ceil(tile_v + tile_r), 0, tiles_y).astype(i32)
    counts = jnp.where(proj.valid, (x1 - x0) * (y1 - y0), 0)

    # Depth ranks: one argsort; culled Gaussians go last (with zero hits).
    depth_key = jnp.where(proj.valid, lax.stop_gradient(proj.depths), jnp.inf)
    order = jnp.argsort(depth_key).astype(i32)  # rank -> Gaussian id
    counts_by_rank = counts[order]
    ends = jnp.cumsum(counts_by_rank, dtype=i32)
    total = ends[-1]

    # Enumerate candidates front to back: slot m belongs to the rank g with ends[g-1] <= m < ends[g],
    # the number of ends at or below m (a scatter and a cumulative sum: O(M), no search).
    m = jnp.arange(max_isects, dtype=i32)
    marks = jnp.zeros(max_isects + 1, i32).at[jnp.minimum(ends, max_isects)].add(1)
    rank = jnp.minimum(jnp.cumsum(marks[:-1], dtype=i32), n - 1)
    local = m - (ends[rank] - counts_by_rank[rank])
    gid = order[rank]
    width = jnp.maximum(x1 - x0, 1)[gid]
    tx, ty = x0[gid] + local % width, y0[gid] + local // width
    hit = m < total
    if config.exact_tiles:
        hit = hit & _tile_touches_ellipse(proj, gid, tx, ty, config.tile_size)
    keys = jnp.where(hit, (ty * tiles_x + tx) * n + rank, num_tiles * n)
    keys = lax.sort(keys)

    bounds = jnp.searchsorted(keys, jnp.arange(num_tiles + 1, dtype=i32) * n, side="left").astype(i32)
    starts, tile_counts = bounds[:-1], bounds[1:] - bounds[:-1]
    overflow = jnp.maximum(total - max_isects, 0) + jnp.sum(jnp.maximum(tile_counts - budget, 0))
    ids = order[keys % n]
    return ids, starts, jnp.minimum(tile_counts, budget), overflow.astype(i32)


# ---------------------------------------------------------------------------
# Compositing.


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
    """exp(x) for float32 x <= 0, about 5x faster than ``jnp.exp`` on XLA's CPU backend.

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
    dx = f[None, :, _MX] - pix[:, 0:1]  # [P, C]
    dy = f[None, :, _MY] - pix[:, 1:2]
    ca, cb, cc = f[:, _CA], f[:, _CB], f[:, _CC]
    sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
    vis = exp_neg(-jnp.maximum(sigma, 0.0))
    raw = f[:, _OPACITY] * vis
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
        rgb=carry.rgb + _matmul(w, f[:, _COLOR]),
        depth=carry.depth + _matmul(w, f[:, _DEPTH]),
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
    q = _matmul(g_rgb, f[:, _COLOR].T) + g_depth[:, None] * f[None, :, _DEPTH]  # [P, C]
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
    mx, my = f[:, _MX] - origin[0], f[:, _MY] - origin[1]
    sdx, sdy = mx * s1 - su, my * s1 - sv
    sdxx = (mx * mx) * s1 - 2.0 * mx * su + suu
    sdyy = (my * my) * s1 - 2.0 * my * sv + svv
    sdxy = (mx * my) * s1 - mx * sv - my * su + suv
    ca, cb, cc = f[:, _CA], f[:, _CB], f[:, _CC]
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
def _composite_custom(config: RasterConfig, feats, starts, counts, pix):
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


_composite_custom.defvjp(_composite_custom_fwd, _composite_custom_bwd)


def _composite_autodiff(config: RasterConfig, feats, starts, counts, pix):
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


# ---------------------------------------------------------------------------
# The rasterizer.


def _tile_pixel_centres(tiles_x: int, tiles_y: int, tile_size: int) -> np.ndarray:
    """[num_tiles, tile_size^2, 2] pixel centres (u, v), tiles and pixels row-major."""
    ty, tx = np.divmod(np.arange(tiles_x * tiles_y), tiles_x)
    py, px = np.divmod(np.arange(tile_size * tile_size), tile_size)
    u = tx[:, None] * tile_size + px[None, :] + 0.5
    v = ty[:, None] * tile_size + py[None, :] + 0.5
    return np.stack([u, v], axis=-1)


def _check_inputs(gaussians: Gaussians, camera: Camera, background) -> None:
    """Shape and dtype checks (static, so free under jit); ``ValueError`` naming the field."""
    for name, v in (("width", camera.width), ("height", camera.height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"camera.{name}: expected an integer >= 1, got {v!r}")
    means = jnp.shape(gaussians.means)
    if len(means) != 2 or means[1] != 3:
        raise ValueError(f"Gaussians.means: expected shape [N, 3], got {list(means)}")
    n = means[0]
    for name, tail in (("quats", (4,)), ("scales", (3,)), ("opacities", ()), ("colors", (3,))):
        x = getattr(gaussians, name)
        if tuple(jnp.shape(x)) != (n, *tail):
            raise ValueError(f"Gaussians.{name}: expected shape {[n, *tail]}, got {list(jnp.shape(x))}")
    for name in ("means", "quats", "scales", "opacities", "colors"):
        dt = jnp.result_type(getattr(gaussians, name))
        if not (jnp.issubdtype(dt, jnp.floating) or jnp.issubdtype(dt, jnp.integer)):
            raise ValueError(f"Gaussians.{name}: expected real numbers, got dtype {dt}")
    bg = tuple(jnp.shape(background))
    try:
        ok = np.broadcast_shapes(bg, (camera.height, camera.width, 3)) == (camera.height, camera.width, 3)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"background: expected [3] or [{camera.height}, {camera.width}, 3], got {list(bg)}")


class TileInputs(NamedTuple):
    """What compositing needs, from ``prepare_tiles`` (the stage before it).

    Attributes:
      feats: [M, 10] Gaussian rows (centre, conic, opacity, colour, depth) of
        every (tile, Gaussian) hit, sorted by tile and front to back within a tile.
      starts: [A] int32 each composited tile's first row in ``feats``.
      counts: [A] int32 its number of rows (at most ``max_gaussians_per_tile``).
      pix: [A, tile_size^2, 2] pixel centres of those tiles.
      active: [A] int32 tile indices into the full row-major tile grid.
      overflow: [] int32 hits dropped by a static budget.
    """

    feats: jax.Array
    starts: jax.Array
    counts: jax.Array
    pix: jax.Array
    active: jax.Array
    overflow: jax.Array


def prepare_tiles(gaussians: Gaussians, camera: Camera, config: RasterConfig = RasterConfig()) -> TileInputs:
    """Project, bin and gather: everything of ``rasterize`` before compositing."""
    W, H = camera.width, camera.height
    dtype = jnp.result_type(gaussians.means.dtype, jnp.float32)
    ts = config.tile_size
    tiles_x, tiles_y = math.ceil(W / ts), math.ceil(H / ts)

    proj = project_gaussians(gaussians, camera, config)
    ids, starts, counts, overflow = _bin_gaussians(proj, config, tiles_x, tiles_y)

    table = jnp.concatenate(
        [
            proj.means2d,
            proj.conics,
            gaussians.opacities.astype(dtype)[:, None],
            gaussians.colors.astype(dtype),
            proj.depths[:, None],
        ],
        axis=-1,
    )
    # Padding slots gather arbitrary rows (masked by ``counts``); zero culled
    # rows so no garbage from them enters the compositing arithmetic.
    table = jnp.where(proj.valid[:, None], table, 0.0)
    feats = table[ids]
    pix = jnp.asarray(_tile_pixel_centres(tiles_x, tiles_y, ts), dtype)
    num_tiles = tiles_x * tiles_y
    if _selects_tiles(config, num_tiles):
        _, active = lax.top_k(counts, _num_active(config, num_tiles))  # the busiest tiles, busiest first
        overflow = overflow + jnp.sum(counts) - jnp.sum(counts[active])
        return TileInputs(feats, starts[active], counts[active], pix[active], active.astype(jnp.int32), overflow)
    return TileInputs(feats, starts, counts, pix, jnp.arange(num_tiles, dtype=jnp.int32), overflow)


def padded_tiles(config: RasterConfig, tiles: TileInputs) -> jax.Array:
    """[A, budget, 10]: each composited tile's rows of the flat list, zero past its count
    (the layout of the per-tile Pallas kernels)."""
    j = jnp.arange(config.max_gaussians_per_tile, dtype=jnp.int32)
    slots = jnp.where(j[None, :] < tiles.counts[:, None], tiles.starts[:, None] + j[None, :], tiles.feats.shape[0])
    return jnp.take(tiles.feats, slots, axis=0, mode="fill", fill_value=0.0)


def _num_active(config: RasterConfig, num_tiles: int) -> int:
    return min(num_tiles, math.ceil(config.active_tile_fraction * num_tiles))


def _selects_tiles(config: RasterConfig, num_tiles: int) -> bool:
    """Whether ``prepare_tiles`` picks and reorders tiles (busiest first), so results need scattering back."""
    return _num_active(config, num_tiles) < num_tiles or config.tile_groups > 1


def tile_group_edges(num_tiles: int, groups: int) -> list[int]:
    """Static edges ``[0, ..., num_tiles]`` of ``RasterConfig.tile_groups`` groups of tiles sorted busiest first:
    the group edges are ``ceil(num_tiles / 2**k)`` for k = groups - 1 ... 1 (empty groups dropped)."""
    edges = [0] + [math.ceil(num_tiles / 2**k) for k in range(groups - 1, 0, -1)] + [num_tiles]
    return sorted(set(edges))


def compositor(config: RasterConfig):
    """The compositing function ``(config, tiles: TileInputs) -> (rgb, depth, T)``, each [A, P, ...]."""
    if config.compositor == "pallas":
        from vrrt_jax.render import pallas_composite  # Pallas imports only when asked for

        return lambda config, tiles: pallas_composite.composite(config, padded_tiles(config, tiles), tiles.counts,
                                                                 tiles.pix)
    flat = _composite_custom if config.custom_vjp else _composite_autodiff
    return lambda config, tiles: flat(config, tiles.feats, tiles.starts, tiles.counts, tiles.pix)


def rasterize(
    gaussians: Gaussians,
    camera: Camera,
    background: jax.Array,
    config: RasterConfig = RasterConfig(),
) -> RenderOutput:
    """Render ``gaussians`` seen by ``camera``, composited over ``background``.

    Args:
      gaussians: N world-frame Gaussians.
      camera: pinhole camera (``width``, ``height`` static).
      background: [3] colour or [H, W, 3] image.
      config: static settings.

    Returns:
      ``RenderOutput`` with ``rgb = sum_i c_i alpha_i T_i + T_final * background``.
    """
    W, H = camera.width, camera.height
    _check_inputs(gaussians, camera, background)
    dtype = jnp.result_type(gaussians.means.dtype, jnp.float32)
    background = jnp.broadcast_to(jnp.asarray(background, dtype), (H, W, 3))
    n = gaussians.means.shape[0]
    if n == 0:
        zeros = jnp.zeros((H, W), dtype)
        return RenderOutput(background, zeros, zeros, jnp.int32(0))

    ts = config.tile_size
    tiles_x, tiles_y = math.ceil(W / ts), math.ceil(H / ts)
    num_tiles = tiles_x * tiles_y
    tiles = prepare_tiles(gaussians, camera, config)
    rgb, depth, T = compositor(config)(config, tiles)
    if _selects_tiles(config, num_tiles):  # scatter the composited tiles into the grid
        P = ts * ts
        rgb = jnp.zeros((num_tiles, P, 3), dtype).at[tiles.active].set(rgb)
        depth = jnp.zeros((num_tiles, P), dtype).at[tiles.active].set(depth)
        T = jnp.ones((num_tiles, P), dtype).at[tiles.active].set(T)

    def to_image(x):  # [num_tiles, ts*ts, ...] -> [H, W, ...]
        x = x.reshape(tiles_y, tiles_x, ts, ts, *x.shape[2:])
        x = jnp.swapaxes(x, 1, 2).reshape(tiles_y * ts, tiles_x * ts, *x.shape[4:])
        return x[:H, :W]

    rgb, depth, T = to_image(rgb), to_image(depth), to_image(T)
    alpha = 1.0 - T
    has = alpha > 0
    depth = jnp.where(has, depth / jnp.where(has, alpha, 1.0), 0.0)
    return RenderOutput(
        rgb=rgb + T[..., None] * background,
        alpha=alpha,
        depth=depth,
        overflow=tiles.overflow,
    )
