"""Projected Adam on q: the descent the baselines, the goal polish and the gradient benchmark share.

One step is ``q <- clip(q + adam_update(grad), lower, upper)``: Adam's update
of the gradient at q, then the projection onto the joint limits.

* ``adam`` builds the transformation (optax's Adam; hyperparameters may be
  traced, so a sweep over them reuses one compilation);
* ``projected_step`` is one step; ``baselines.gradient_descent`` runs it in a
  ``lax.while_loop`` with the stop rule and records the iterates;
* ``descend`` runs a fixed number of steps in a ``lax.scan`` and keeps the
  lowest-loss iterate (``refine.refine_goal``, ``bench.gradient``).

All pure and jit-able.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax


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
    best_q, best_loss: the lowest-loss iterate of all ``steps + 1`` (the start
    and the last included; the earliest on ties); losses: [steps + 1] the loss
    of every iterate.
    """

    q: jax.Array
    loss: jax.Array
    loss0: jax.Array
    best_q: jax.Array
    best_loss: jax.Array
    losses: jax.Array


def descend(value_and_grad: Callable, opt: optax.GradientTransformation, q0: jax.Array, lower: jax.Array,
            upper: jax.Array, steps: int) -> Descent:
    """``steps`` (static) projected steps from ``q0`` [d] on a loss.

    The loss of every iterate, the start and the last included, comes from the
    one ``value_and_grad`` in the scan's body (the last trip's step is not
    taken), so the loss is traced and compiled once: a render's forward and
    backward are most of the program.

    Args:
      value_and_grad: q -> (loss [], gradient [d]).
      opt: the transformation (``adam``).
      lower, upper: [d] joint limits.
    """
    def step(carry, _):
        q, state, best_q, best_loss, _ = carry
        loss, grad = value_and_grad(q)
        better = loss < best_loss
        best_q = jnp.where(better, q, best_q)
        best_loss = jnp.where(better, loss, best_loss)
        q_next, state = projected_step(opt, grad, state, q, lower, upper)
        return (q_next, state, best_q, best_loss, q), loss

    init = (q0, opt.init(q0), q0, jnp.asarray(jnp.inf, jnp.result_type(float)), q0)
    (_, _, best_q, best_loss, q), losses = jax.lax.scan(step, init, None, length=steps + 1)
    best_loss = jnp.where(best_loss == jnp.inf, losses[0], best_loss)  # no finite loss: the start's, as it was
    return Descent(q=q, loss=losses[-1], loss0=losses[0], best_q=best_q, best_loss=best_loss, losses=losses)
