"""What a longer search buys: replay the stop rule on a tree grown without it.

A tree grown for ``n`` iterations with the stop rule off contains, node for
node, the tree of every shorter run with the same key (each iteration only
adds nodes, and the nodes a node was made from are already there). So one
run answers, for every iteration budget and every stop tolerance at once:
which node would have been the best, and when the rule would have fired.
``benchmarks/search_budget.py`` uses this to compare stop tolerances; ``tests/test_bench_budget.py`` checks the replay against the
planner's own stop decision.
"""

from __future__ import annotations

import numpy as np

from vrrt_jax.planning import stopping


def best_by_iteration(loss: np.ndarray, made_at: np.ndarray, valid: np.ndarray, n_iterations: int):
    """Best node after each iteration of one tree.

    loss, made_at, valid: [C] the tree's node losses, the iteration that made
      each node (0 for the root) and its valid mask.
    Returns (best_loss [n_iterations + 1], best_index [n_iterations + 1]):
      entry t is the lowest loss among nodes made at iterations <= t (entry 0: the root).
    """
    loss = np.where(valid, np.asarray(loss, np.float64), np.inf)
    made_at = np.asarray(made_at)
    # Lowest loss (and its node) made at each iteration, then a running minimum.
    per_it = np.full(n_iterations + 1, np.inf)
    per_idx = np.zeros(n_iterations + 1, np.int64)
    order = np.lexsort((loss, made_at))  # by iteration, then loss: the first of each iteration is its best
    its = made_at[order]
    keep = (loss[order] < np.inf) & (its <= n_iterations)
    order, its = order[keep], its[keep]
    first = np.r_[True, its[1:] != its[:-1]]
    per_it[its[first]] = loss[order[first]]
    per_idx[its[first]] = order[first]
    best_loss = np.minimum.accumulate(per_it)
    # The best node changes only where an iteration's best is strictly lower (argmin keeps the first).
    improved = per_it < np.r_[np.inf, best_loss[:-1]]
    last_improvement = np.maximum.accumulate(np.where(improved, np.arange(n_iterations + 1), 0))
    return best_loss, per_idx[last_improvement]


def stop_iteration(best_loss: np.ndarray, tolerance: float, patience: int, *, relative: bool) -> int | None:
    """The iteration at which the planner's stop rule fires on this best-loss curve, or None.

    The rule of ``planning.stopping`` (relative or the paper's absolute one), replayed by
    ``stopping.replay``.
    """
    return stopping.replay(best_loss, tolerance, patience, relative)
