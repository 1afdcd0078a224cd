"""RRT* parent choice and rewiring for a batch of new nodes, and segment checks.

For each new node the ``K`` nearest existing nodes within ``radius`` are its
neighbours. The node attaches to the neighbour (or its proposed parent)
giving the lowest path cost through a collision-free edge; then every
neighbour that would be reached more cheaply through the new node is
re-attached to it. With exact costs a rewire can never close a cycle (an
ancestor of the new node is never cheaper to reach through it, by the
triangle inequality), and no cost ever rises.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vrrt_jax.planning.tree import Tree, recompute_costs, squared_distances

REWIRE_TOLERANCE = 1e-5  # rad: improvements smaller than this are ignored


def segment_free(node_free, q0: jax.Array, q1: jax.Array, n_points: int, resolution) -> jax.Array:
    """Whether the straight segment q0 -> q1 is free.

    Checks ``n_points`` evenly spaced configurations including both ends;
    a segment whose largest per-joint step between checks would exceed
    ``resolution`` (rad) is reported as not free rather than checked coarsely.
    """
    t = jnp.linspace(0.0, 1.0, n_points)
    points = q0[None, :] + t[:, None] * (q1 - q0)[None, :]
    free = jnp.all(jax.vmap(node_free)(points))
    fine_enough = jnp.max(jnp.abs(q1 - q0)) <= resolution * (n_points - 1)
    return free & fine_enough


def long_segment_free(node_free, q0: jax.Array, q1: jax.Array, chunk_points: int, resolution,
                      max_chunks: int) -> jax.Array:
    """Whether the straight segment q0 -> q1 is free, however long, checked no coarser than
    ``resolution`` (rad, per joint).

    The segment is split into the fewest chunks of ``chunk_points`` evenly spaced configurations
    that meet the resolution, checked one chunk at a time (a while loop that stops at the first
    collision, so a blocked segment costs little); one that would need more than ``max_chunks``
    (static) is reported as not free. With ``max_chunks`` 1 it is ``segment_free``.
    """
    span = jnp.max(jnp.abs(q1 - q0))
    one_chunk = resolution * (chunk_points - 1)  # the longest per-joint move one chunk checks finely enough
    chunks = jnp.where(span <= one_chunk, 1.0, jnp.ceil(span / one_chunk))
    fits = (span <= one_chunk) | (chunks <= max_chunks)
    t = jnp.linspace(0.0, 1.0, chunk_points)

    def chunk_free(c):
        s = (c + t) / chunks
        return jnp.all(jax.vmap(node_free)(q0[None, :] + s[:, None] * (q1 - q0)[None, :]))

    def body(state):
        c, _ = state
        return c + 1.0, chunk_free(c)

    _, free = jax.lax.while_loop(lambda s: s[1] & (s[0] < chunks), body, (jnp.zeros(()), fits))
    return free


def neighbours(tree: Tree, q: jax.Array, k: int, radius) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The ``k`` nearest nodes to each query [B, d]: (index [B, k], distance [B, k], usable [B, k])."""
    d2 = squared_distances(tree, q)
    k = min(k, tree.capacity)
    neg, idx = jax.lax.top_k(-d2, k)
    dist = jnp.sqrt(jnp.maximum(-neg, 0.0))
    usable = jnp.isfinite(neg) & (dist <= radius)
    return idx.astype(jnp.int32), dist, usable


def choose_parents(
    tree: Tree,
    q_new: jax.Array,
    parent: jax.Array,
    nb_idx: jax.Array,
    nb_dist: jax.Array,
    nb_free: jax.Array,
) -> jax.Array:
    """[B] the cheapest collision-free parent among the proposed one and the neighbours.

    ``nb_free`` [B, k] says which neighbour edges are usable (in radius and free).
    """
    proposed_cost = tree.cost[parent] + jnp.linalg.norm(q_new - tree.q[parent], axis=-1)
    nb_cost = jnp.where(nb_free, tree.cost[nb_idx] + nb_dist, jnp.inf)
    best = jnp.argmin(nb_cost, axis=-1)
    best_cost = jnp.take_along_axis(nb_cost, best[:, None], axis=-1)[:, 0]
    better = best_cost < proposed_cost - REWIRE_TOLERANCE
    return jnp.where(better, jnp.take_along_axis(nb_idx, best[:, None], axis=-1)[:, 0], parent)


def rewire(tree: Tree, new_index: jax.Array, nb_idx: jax.Array, nb_dist: jax.Array, nb_free: jax.Array) -> tuple[Tree, jax.Array]:
    """Re-attach neighbours [B, k] that are cheaper to reach through the new nodes [B].

    ``new_index`` is -1 for rows that were not inserted. Returns the tree with
    exact costs and the number of rewired nodes.
    """
    C = tree.capacity
    ok = nb_free & (new_index[:, None] >= 0)
    through = jnp.where(ok, tree.cost[jnp.clip(new_index, 0, C - 1)][:, None] + nb_dist, jnp.inf)
    improves = through < tree.cost[nb_idx] - REWIRE_TOLERANCE
    through = jnp.where(improves, through, jnp.inf)
    target = jnp.where(improves, nb_idx, C)  # C: dropped
    best_cost = jnp.full((C,), jnp.inf, tree.cost.dtype).at[target.ravel()].min(through.ravel(), mode="drop")
    # Ties between new nodes: the smallest index wins, deterministically.
    winner_cost = best_cost[jnp.clip(target, 0, C - 1)]
    candidate = jnp.where(improves & (through <= winner_cost), jnp.broadcast_to(new_index[:, None], target.shape), C)
    new_parent = jnp.full((C,), C, jnp.int32).at[target.ravel()].min(candidate.ravel().astype(jnp.int32), mode="drop")
    changed = new_parent < C
    tree = tree._replace(parent=jnp.where(changed, new_parent, tree.parent))
    return recompute_costs(tree), jnp.sum(changed)
