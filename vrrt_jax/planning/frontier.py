"""Frontier set and parent selection (paper Sec. 3.2, supplement Tab. S1).

The frontier holds the ``M`` nodes of lowest visual loss, ranked ascending.
A rank is drawn from the truncated geometric distribution

    p(k) = (1 - kappa) kappa^k / (1 - kappa^m),   k = 0 .. m - 1,

with ``m = min(M, count)`` (the frontier of a young tree is smaller), or
uniformly over the ranks, or uniformly among the ``top_k`` best ranks.

A *separated* frontier (``frontier(..., candidates, separation)``, our
extension) admits only nodes with no better node within ``separation``: once
the lowest-loss nodes all lie in one basin (a pose that looks like the goal
but is not it), the plain frontier holds nothing else, and gradient chains
started elsewhere never rank high enough to be continued.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vrrt_jax.planning.tree import Tree

FRONTIER_STRATEGIES = ("geometric", "uniform", "topk")


def frontier(tree: Tree, size: int, exclude: jax.Array | None = None, candidates: int = 0,
             separation=0.0) -> tuple[jax.Array, jax.Array]:
    """The ``size`` best nodes by loss: (indices [M] ascending by loss, m [] valid count).

    exclude: optional [C] bool, nodes left out (``m`` counts only the others).
    candidates, separation: with ``candidates`` > 0 (static), a *separated*
      frontier (our extension, not the paper's): of the ``candidates`` best
      nodes, only those with no better candidate within ``separation`` (rad,
      Euclidean in C-space; traced) qualify, so one basin of the loss holds
      one frontier slot per ``separation`` and other basins get the rest.
      ``separation`` 0 gives the plain frontier.
    """
    size = min(size, tree.capacity)
    member = tree.valid & ~jnp.isnan(tree.loss)
    if exclude is not None:
        member = member & ~exclude
    loss = jnp.where(member, tree.loss, jnp.inf)
    if candidates <= 0:
        _, idx = jax.lax.top_k(-loss, size)
        return idx.astype(jnp.int32), jnp.minimum(jnp.sum(member), size).astype(jnp.int32)
    k = min(max(candidates, size), tree.capacity)
    _, cand = jax.lax.top_k(-loss, k)  # ascending loss; ties by index
    q = tree.q[cand]
    d2 = jnp.sum(jnp.square(q[:, None, :] - q[None, :, :]), axis=-1)
    rank = jnp.arange(k)
    finite = jnp.isfinite(loss[cand])
    better_near = (rank[None, :] < rank[:, None]) & finite[None, :] & (d2 < jnp.square(separation))
    keep = finite & ~jnp.any(better_near, axis=1)
    order = jnp.argsort(jnp.where(keep, rank, k + rank))[:size]
    return cand[order].astype(jnp.int32), jnp.minimum(jnp.sum(keep), size).astype(jnp.int32)


def sample_geometric_rank(key: jax.Array, kappa: jax.Array, m: jax.Array, shape=()) -> jax.Array:
    """Ranks in [0, m) with p(k) ∝ kappa^k (inverse CDF, exact for the truncation).

    ``kappa`` in [0, 1); kappa = 0 always gives rank 0.
    """
    u = jax.random.uniform(key, shape)
    kappa = jnp.clip(kappa, 0.0, 1.0 - 1e-6)
    safe_kappa = jnp.maximum(kappa, 1e-12)
    # CDF(k) = (1 - kappa^(k+1)) / (1 - kappa^m); solve CDF(k - 1) <= u < CDF(k).
    tail = 1.0 - u * (1.0 - safe_kappa ** m.astype(u.dtype))
    k = jnp.floor(jnp.log(jnp.maximum(tail, 1e-30)) / jnp.log(safe_kappa))
    k = jnp.where(kappa > 0, k, 0.0)
    return jnp.clip(k, 0, m - 1).astype(jnp.int32)


def geometric_pmf(kappa: float, m: int) -> jax.Array:
    """[m] the distribution ``sample_geometric_rank`` draws from (for tests and plots)."""
    k = jnp.arange(m)
    return (1 - kappa) * kappa**k / (1 - kappa**m)


def sample_ranks(key: jax.Array, strategy: str, kappa, m, top_k, shape) -> jax.Array:
    """Ranks [shape] within the frontier of valid size ``m`` by ``strategy`` (static)."""
    if strategy == "geometric":
        return sample_geometric_rank(key, kappa, m, shape)
    if strategy == "uniform":
        return jax.random.randint(key, shape, 0, jnp.maximum(m, 1)).astype(jnp.int32)
    if strategy == "topk":
        return jax.random.randint(key, shape, 0, jnp.clip(top_k, 1, m)).astype(jnp.int32)
    raise ValueError(f"unknown frontier strategy {strategy!r}; choose one of {', '.join(FRONTIER_STRATEGIES)}")
