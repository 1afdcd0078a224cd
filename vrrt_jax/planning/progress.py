"""Live progress of a running plan: between chunks of the search, or a callback out of the jitted loop.

``Planner`` (one problem) runs the search in chunks of ``progress_every``
iterations (``vrrt.advance_search`` with a traced iteration bound) and
updates its ``PlanBar`` between them: the program is the same with and
without progress, it has no host callback, and Ctrl-C lands between two
chunks. Batched plans (``jax.vmap(plan)``,
the benchmark) run as one program instead: there the static
``PlannerConfig.progress_every`` (0, the default, compiles exactly the
program without any callback) puts a ``jax.debug.callback`` in the loop
body, taken every ``progress_every`` iterations, that hands (iteration, best
loss, tree size) to whatever sinks are registered on the host. The callback
target is this module's ``report``, one fixed function, so the compiled
program does not depend on which bar listens and a new bar does not
recompile.

Under ``jax.vmap`` over problems ``jax.debug.callback`` is unrolled: each
problem reports on its own, and the ``lax.cond`` gate becomes a select, so
every iteration reports (a cost paid only with progress on). A finished
problem keeps reporting its frozen iteration count while others run; sinks
therefore track the largest iteration seen, which is the batch's progress.

Sinks are process-wide: two plans with progress running at the same time in
two threads would both feed every registered sink.
"""

from __future__ import annotations

import sys
import threading
from typing import Callable

import jax
import numpy as np
from tqdm import tqdm  # the text bar (not tqdm.auto): updates in place in Jupyter too, no widget packages needed

_LOCK = threading.Lock()
_SINKS: list[Callable[[int, float, int], None]] = []


def report(iteration, best_loss, tree_size) -> None:
    """Host side of the callback: forward one report to every registered sink."""
    it, loss, size = int(np.asarray(iteration)), float(np.asarray(best_loss)), int(np.asarray(tree_size))
    with _LOCK:
        sinks = list(_SINKS)
    for sink in sinks:
        sink(it, loss, size)


def emit(every: int, iteration: jax.Array, best_loss: jax.Array, tree_size: jax.Array) -> None:
    """Traced side: report every ``every`` iterations (``every`` static; 0 emits nothing; iteration 0 never)."""
    if every <= 0:
        return
    jax.lax.cond(
        (iteration > 0) & (iteration % every == 0),
        lambda: jax.debug.callback(report, iteration, best_loss, tree_size),
        lambda: None,
    )


class register:
    """Context manager: ``sink(iteration, best_loss, tree_size)`` receives reports while inside."""

    def __init__(self, sink: Callable[[int, float, int], None]):
        self.sink = sink

    def __enter__(self):
        with _LOCK:
            _SINKS.append(self.sink)
        return self.sink

    def __exit__(self, *exc):
        jax.effects_barrier()  # deliver every pending report before leaving
        with _LOCK:
            _SINKS.remove(self.sink)
        return False


class PlanBar:
    """A tqdm bar over planning iterations (total: the iteration limit).

    The ETA is tqdm's: remaining iterations at the recent rate, an upper
    bound since planning may stop early (convergence, goal loss, full tree).
    Writes to ``file`` (default stderr), so stdout stays free for ``--json``.
    ``disable=True`` writes nothing. Use as a context manager around the
    planning call; ``compiling()`` shows that the first call is compiling and
    ``started()`` restarts the clock so compilation does not skew the ETA.
    """

    def __init__(self, total: int, *, desc: str = "plan", file=None, disable: bool = False):
        self.bar = tqdm(total=max(int(total), 1), desc=desc, unit="it", file=file or sys.stderr, disable=disable,
                        dynamic_ncols=True, leave=True)
        self.desc = desc
        self.iteration = 0
        self.best_loss = float("nan")
        self.tree_size = 0
        self._registration = register(self.update)

    def compiling(self) -> None:
        self.bar.set_description(f"{self.desc} (compiling)")

    def started(self) -> None:
        with _LOCK:
            self.iteration = 0
        self.bar.reset(total=self.bar.total)
        self.bar.set_description(self.desc)

    def update(self, iteration: int, best_loss: float, tree_size: int) -> None:
        with _LOCK:
            if iteration <= self.iteration:
                return
            delta = iteration - self.iteration
            self.iteration, self.best_loss, self.tree_size = iteration, best_loss, tree_size
        self.bar.set_postfix(best_loss=f"{best_loss:.4g}", nodes=tree_size, refresh=False)
        self.bar.update(delta)

    def finish(self, iterations: int, best_loss: float | None = None, tree_size: int | None = None) -> None:
        """Set the final count (planning may stop before the limit)."""
        if best_loss is not None:
            self.update(int(iterations), float(best_loss), int(tree_size if tree_size is not None else self.tree_size))
        self.bar.total = max(int(iterations), self.iteration, 1)
        self.bar.refresh()

    def __enter__(self) -> "PlanBar":
        self._registration.__enter__()
        return self

    def __exit__(self, *exc):
        try:
            self._registration.__exit__(*exc)
        finally:
            self.bar.close()
        return False
