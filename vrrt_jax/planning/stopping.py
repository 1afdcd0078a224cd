"""When a search has stalled: the stop rules shared by vRRT and the descent baselines.

Both rules watch the best loss found so far and count *stalled* iterations;
planning stops once ``patience`` iterations in a row have stalled.

* **Relative** (``relative_stop=True``, the default): the count resets only
  when the best loss falls below ``(1 - tolerance)`` times the *reference*,
  the best loss at the last reset. So the rule fires once the best loss has
  improved by less than the fraction ``tolerance`` over ``patience``
  iterations. It means the same at any image size, loss scale or number of
  views: scaling the loss by any positive factor changes nothing.
* **Absolute** (``relative_stop=False``, the paper's literal rule, after
  Dr.Robot): an iteration stalls when the best loss changed by less than
  ``tolerance`` (loss units) since the previous iteration. On our loss (mean
  squared error of [0, 1] images, about 3e-4 near a goal at 240^2) the paper's
  1e-4 stalls almost every iteration, which makes it a ``patience`` cap.

The choice is traced (a ``jnp.where`` between two scalar updates), so one
compiled planner serves both rules and any tolerance. A negative tolerance
never stalls (the rule is off).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

# The paper's literal rule (Sec. 4: "loss change below 0.0001 for 100 consecutive iterations").
PAPER_STOP = {"relative_stop": False, "stop_tolerance": 1e-4, "patience": 100}


class Stall(NamedTuple):
    """reference: [] the previous best loss (absolute rule) or the best loss at
    the last reset (relative rule); inf before the first loss. count: [] int32
    stalled iterations in a row."""

    reference: jax.Array
    count: jax.Array


def init() -> Stall:
    return Stall(jnp.full((), jnp.inf, jnp.float32), jnp.zeros((), jnp.int32))


def update(stall: Stall, best_loss: jax.Array, tolerance, relative) -> Stall:
    """The stall state after an iteration whose best loss is ``best_loss`` [].

    ``tolerance`` and ``relative`` (bool) may be traced. The first finite loss
    never stalls (the reference starts at inf).
    """
    best_loss = jnp.asarray(best_loss, jnp.float32)
    ref = stall.reference
    first = ~jnp.isfinite(ref)
    safe_ref = jnp.where(first, best_loss, ref)  # no inf - inf below
    # Absolute: |previous - current| < tolerance stalls; the reference follows every iteration.
    abs_stalled = ~first & (jnp.abs(safe_ref - best_loss) < tolerance)
    # Relative: improving on the reference by more than the fraction ``tolerance`` resets it.
    rel_improved = first | (best_loss < safe_ref - tolerance * jnp.abs(safe_ref))
    stalled = jnp.where(relative, ~rel_improved, abs_stalled) & (tolerance >= 0)
    reference = jnp.where(relative, jnp.where(rel_improved, best_loss, ref), best_loss)
    return Stall(reference.astype(jnp.float32), jnp.where(stalled, stall.count + 1, 0).astype(jnp.int32))


def replay(best_loss, tolerance: float, patience: int, relative: bool = True) -> int | None:
    """The iteration (1-based index into ``best_loss``) at which the rule fires, or None.

    ``best_loss`` [T + 1] is the best loss after iterations 0 (the root) ... T
    of a run grown with the rule off; the same arithmetic as ``update`` in
    float64 on the host (``bench.budget`` and ``tests/test_stopping.py``).
    """
    ref, count = math.inf, 0
    for t, loss in enumerate(best_loss):
        loss = float(loss)
        if not math.isfinite(ref):
            ref, count = loss, 0
        elif tolerance < 0:
            ref, count = (min(ref, loss) if relative else loss), 0
        elif relative:
            if loss < ref - tolerance * abs(ref):
                ref, count = loss, 0
            else:
                count += 1
        else:
            count = count + 1 if abs(ref - loss) < tolerance else 0
            ref = loss
        if t > 0 and count >= patience:
            return t
    return None
