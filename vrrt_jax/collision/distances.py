"""Distance formulas in JAX, on arrays: segment-segment, point-box, capsule rows, world-welded rows.

Pure, NaN-safe (inputs made safe before the op) and batched over leading
axes. ``queries`` evaluates them on a checker's posed geoms (the "jax"
backend and the world-welded rows), ``checker`` on host-posed ones to find
the structural self pairs: the same formulas either way.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def safe_norm(x: jax.Array, axis=-1) -> jax.Array:
    """Euclidean norm with a zero (not NaN) gradient at 0."""
    sq = jnp.sum(x * x, axis=axis)
    ok = sq > 1e-24
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def normalize_quat(q: jax.Array) -> jax.Array:
    n = safe_norm(q)
    ok = (n > 1e-12)[..., None]
    ident = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(ok, q / jnp.where(ok, n[..., None], 1.0), ident)


def segment_segment(p0, p1, q0, q1):
    """Distance between segments p0-p1 and q0-q1 (batched [..., 3], m); NaN-safe."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = jnp.sum(d1 * d1, -1)
    e = jnp.sum(d2 * d2, -1)
    b = jnp.sum(d1 * d2, -1)
    c = jnp.sum(d1 * r, -1)
    f = jnp.sum(d2 * r, -1)
    eps = 1e-12
    sa = jnp.where(a > eps, a, 1.0)
    se = jnp.where(e > eps, e, 1.0)
    denom = a * e - b * b
    s = jnp.where(denom > eps * jnp.maximum(a * e, eps), (b * f - c * e) / jnp.where(denom > 0, denom, 1.0), 0.0)
    s = jnp.where(a > eps, jnp.clip(s, 0.0, 1.0), 0.0)
    t = jnp.where(e > eps, jnp.clip((b * s + f) / se, 0.0, 1.0), 0.0)
    s = jnp.where(a > eps, jnp.clip((b * t - c) / sa, 0.0, 1.0), 0.0)
    return safe_norm(p0 + s[..., None] * d1 - q0 - t[..., None] * d2)


def box_sdf(p: jax.Array, half: jax.Array) -> jax.Array:
    """Signed distance (m) of points p [..., 3] (box frame) to boxes of half sizes [..., 3]."""
    e = jnp.abs(p) - half
    return safe_norm(jnp.maximum(e, 0.0)) + jnp.minimum(jnp.max(e, axis=-1), 0.0)


def capsule_ends(xpos, xmat, size, g: np.ndarray):
    """End points [..., n, 3] (world, m) and radii [n] of capsule geoms ``g``
    given geom poses xpos [..., ngeom, 3], xmat [..., ngeom, 3, 3]."""
    ax = jnp.take(xmat, g, axis=-3)[..., :, 2] * size[g, 1][:, None]
    c = jnp.take(xpos, g, axis=-2)
    return c - ax, c + ax, size[g, 0]


def capsule_capsule_rows(pairs: Sequence[tuple[int, int]], xpos, xmat, size) -> jax.Array:
    """[..., n] distances (m) of the capsule geom ``pairs`` [n] (planning-model ids) given
    geom poses xpos [..., ngeom, 3], xmat [..., ngeom, 3, 3] and sizes [ngeom, 3]."""
    if not pairs:
        return jnp.zeros(xpos.shape[:-2] + (0,))
    i, j = np.asarray(pairs).T
    a0, a1, ra = capsule_ends(xpos, xmat, size, i)
    b0, b1, rb = capsule_ends(xpos, xmat, size, j)
    return segment_segment(a0, a1, b0, b1) - ra - rb


def static_rows(pairs: Sequence[tuple[int, int]], plane_normals, plane_offsets, xpos, xmat, size) -> jax.Array:
    """[..., n] moving capsules against the padded outer polytopes of
    world-welded geoms: the largest clearance of the capsule from one of the
    polytope's planes. A lower bound on the distance (exact across faces);
    the depth inside when the capsule's axis enters the polytope.

    ``pairs`` [n]: (capsule geom, world-welded index); ``plane_normals``
    [S,K,3], ``plane_offsets`` [S,K]: the polytopes (inside where n.x + b <= 0).
    """
    if not pairs:
        return jnp.zeros(xpos.shape[:-2] + (0,))
    g, s = np.asarray(pairs).T
    a, b, r = capsule_ends(xpos, xmat, size, g)
    n, off = plane_normals[s], plane_offsets[s]  # [n,K,3], [n,K]
    da = jnp.sum(n * a[..., :, None, :], axis=-1) + off
    db = jnp.sum(n * b[..., :, None, :], axis=-1) + off
    return jnp.max(jnp.minimum(da, db), axis=-1) - r
