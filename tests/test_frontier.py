"""The frontier (planning.frontier): the plain one against sorting, the separated one against a NumPy reference."""

import jax.numpy as jnp
import numpy as np
import pytest

from vrrt_jax.planning.frontier import frontier
from vrrt_jax.planning.tree import Tree


def _tree(rng, capacity=300, count=240, d=3):
    """Nodes clustered in a few basins (so separation matters), with some losses tied and some NaN."""
    centres = rng.uniform(-1, 1, (4, d))
    q = centres[rng.integers(0, 4, capacity)] + 0.05 * rng.normal(size=(capacity, d))
    loss = rng.uniform(0, 1, capacity).round(2)  # ties
    loss[rng.choice(count, 5, replace=False)] = np.nan
    loss[count:] = np.inf
    zeros = jnp.zeros(capacity, jnp.int32)
    tree = Tree(q=jnp.asarray(q, jnp.float32), parent=zeros - 1, origin=zeros - 1, cost=jnp.zeros(capacity),
                loss=jnp.asarray(loss, jnp.float32), grad=jnp.zeros((capacity, d)), opt_state=(), kind=zeros,
                iteration=zeros, count=jnp.asarray(count, jnp.int32))
    return tree, q.astype(np.float32), loss.astype(np.float32), count


def _reference(q, loss, count, size, candidates, separation, exclude):
    """Slow reference: rank the members by (loss, index), take the first ``candidates``, keep those
    with no better candidate closer than ``separation``, return the first ``size`` kept."""
    members = [i for i in range(count) if not np.isnan(loss[i]) and not exclude[i]]
    ranked = sorted(members, key=lambda i: (loss[i], i))[:candidates]
    kept = [i for r, i in enumerate(ranked)
            if not any(np.sum((q[i] - q[j]) ** 2) < separation**2 for j in ranked[:r])]
    return kept[:size]


@pytest.mark.parametrize("separation", [0.0, 0.03, 0.2, 5.0])
def test_separated_frontier_matches_reference(separation):
    rng = np.random.default_rng(0)
    tree, q, loss, count = _tree(rng)
    exclude = np.zeros(tree.capacity, bool)
    exclude[rng.choice(count, 30, replace=False)] = True
    idx, m = frontier(tree, 50, exclude=jnp.asarray(exclude), candidates=120, separation=separation)
    want = _reference(q, loss, count, 50, 120, separation, exclude)
    assert int(m) == len(want)
    assert np.asarray(idx)[: int(m)].tolist() == want
    if separation >= 5.0:  # wider than the whole cloud: only the best member qualifies
        assert int(m) == 1


def test_zero_separation_is_the_plain_frontier():
    rng = np.random.default_rng(1)
    tree, _, _, _ = _tree(rng)
    plain_idx, plain_m = frontier(tree, 40)
    idx, m = frontier(tree, 40, candidates=100, separation=0.0)
    assert int(m) == int(plain_m)
    np.testing.assert_array_equal(np.asarray(idx)[: int(m)], np.asarray(plain_idx)[: int(plain_m)])
