"""Projected Adam on q: the descent the baselines, the goal polish and the gradient benchmark share.

One step is ``q <- clip(q + adam_update(grad), lower, upper)``: Adam's update
of the gradient at q, then the projection onto the joint limits.

* ``adam`` builds the transformation (optax's Adam; hyperparameters may be
  traced, so a sweep over them reuses one compilation);
* ``projected_step`` is one step; ``baselines.gradient_descent`` runs it in a
  ``lax.while_loop`` with the stop rule and records the iterates;
* ``descend`` runs up to a number of steps in a ``lax.while_loop``, ends
  early once the loss has stalled if asked to, and keeps the lowest-loss
  iterate (``refine.refine_goal``, ``bench.gradient``).

All pure and jit-able.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from vrrt_jax.planning import stopping


def adam(learning_rate, beta1=0.9, beta2=0.999, eps=1e-8) -> optax.GradientTransformation:
    """optax's Adam (its defaults); every argument may be a traced scalar."""
    return optax.adam(learning_rate, b1=beta1, b2=beta2, eps=eps)


def projected_step(opt: optax.GradientTransformation, grad: jax.Array, state, q: jax.Array, lower: jax.Array,
                   upper: jax.Array) -> tuple[jax.Array, optax.OptState]:
    """One step from ``q`` [d] with gradient ``grad`` [d]: (the new q clipped to [lower, upper], new state)."""
    updates, state = opt.update(grad, state, q)
    return jnp.clip(optax.apply_updates(q, updates), lower, upper), state


class Descent(NamedTuple):
    """What ``descend`` returns (q's [d], losses []).

    q, loss: the last iterate and its loss; loss0: the loss at the start;
    best_q, best_loss: the lowest-loss iterate of those evaluated (the start
    and the last included; the earliest on ties); losses: [steps + 1] the loss
    of every iterate evaluated, NaN after the last (an early stop); evaluations:
    [] int32, the iterates evaluated (``steps + 1`` without an early stop).
    """

    q: jax.Array
    loss: jax.Array
    loss0: jax.Array
    best_q: jax.Array
    best_loss: jax.Array
    losses: jax.Array
    evaluations: jax.Array


def descend(value_and_grad: Callable, opt: optax.GradientTransformation, q0: jax.Array, lower: jax.Array,
            upper: jax.Array, steps: int, stop_tolerance=-1.0, patience=1) -> Descent:
    """Up to ``steps`` (static) projected steps from ``q0`` [d] on a loss.

    The loss of every iterate, the start and the last included, comes from the
    one ``value_and_grad`` in the loop's body (the last trip's step is not
    taken), so the loss is traced and compiled once: a render's forward and
    backward are most of the program.

    With ``stop_tolerance`` >= 0 the descent ends early, after the iterate at
    which the best loss has improved by less than the fraction
    ``stop_tolerance`` over ``patience`` iterates (``stopping``'s relative
    rule, which ``stopping.replay`` replays on a recorded curve); negative: all
    ``steps`` steps. Both may be traced.

    Args:
      value_and_grad: q -> (loss [], gradient [d]).
      opt: the transformation (``adam``).
      lower, upper: [d] joint limits.
    """
    def running(carry):
        i, stall = carry[0], carry[5]
        return (i <= steps) & (stall.count < patience)

    def body(carry):
        i, q, state, best_q, best_loss, stall, losses, _, _ = carry
        loss, grad = value_and_grad(q)
        better = loss < best_loss
        best_q = jnp.where(better, q, best_q)
        best_loss = jnp.where(better, loss, best_loss)
        stall = stopping.update(stall, best_loss, stop_tolerance, True)  # inf until a finite loss (NaN never wins)
        q_next, state = projected_step(opt, grad, state, q, lower, upper)
        return i + 1, q_next, state, best_q, best_loss, stall, losses.at[i].set(loss), q, loss

    inf = jnp.asarray(jnp.inf, jnp.result_type(float))
    init = (jnp.zeros((), jnp.int32), q0, opt.init(q0), q0, inf, stopping.init(),
            jnp.full((steps + 1,), jnp.nan, inf.dtype), q0, inf)
    i, _, _, best_q, best_loss, _, losses, q, loss = jax.lax.while_loop(running, body, init)
    best_loss = jnp.where(best_loss == jnp.inf, losses[0], best_loss)  # no finite loss: the start's, as it was
    return Descent(q=q, loss=loss, loss0=losses[0], best_q=best_q, best_loss=best_loss, losses=losses,
                   evaluations=i)
