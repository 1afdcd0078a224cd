"""Baselines of the paper's Sec. 4, on the same objective, checker and stop rule.

* **Dr.Robot**: gradient descent (Adam) on the visual loss from the start
  configuration; the iterates are the path.
* **Prof.Robot**: the same plus a differentiable collision penalty (MJX signed
  distances play the role of Prof.Robot's learned joint-space collision
  classifier) and path smoothing (collision-checked shortcutting).
* **Dr.Robot + RRT\\***: Dr.Robot's final configuration as the explicit goal of
  RRT*, built on the vRRT tree machinery (random steering with goal bias and
  rewiring, no visual gradients).

All are pure and jit-able like ``plan`` and stop by the same rule
(``planning.stopping``, on the lowest loss of the iterates so far), or at
``max_iterations``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from vrrt_jax.planning import descent, stopping
from vrrt_jax.planning.objectives import ConfigurationGoal
from vrrt_jax.planning.rrt_star import segment_free
from vrrt_jax.planning.shortcut import path_length, shortcut
from vrrt_jax.planning.vrrt import CONVERGED, MAX_ITERATIONS, PlannerConfig, PlannerParams, PlanResult, Problem, plan


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DescentParams:
    """Traced settings of the gradient-descent baselines.

    learning_rate, beta1, beta2: Adam on q.
    collision_weight: Prof.Robot's penalty weight (0 for Dr.Robot).
    collision_margin: distance (m) below which the penalty acts.
    stop_tolerance, patience, relative_stop, max_iterations: the stop rule
      (``planning.stopping``), as vRRT's ``PlannerParams``.
    edge_resolution: per-joint resolution (rad) of the smoothing checks.
    """

    learning_rate: Any = 0.04
    beta1: Any = 0.9
    beta2: Any = 0.9
    collision_weight: Any = 0.0
    collision_margin: Any = 0.02
    stop_tolerance: Any = 1e-4
    patience: Any = 100
    relative_stop: Any = True
    max_iterations: Any = 1000
    edge_resolution: Any = 0.01


class DescentResult(NamedTuple):
    """path [T, d] with ``path_points`` valid rows (the iterates, or their
    smoothing); final_q [d]; final_loss []; iterations []; stop_reason [];
    iterates [T, d] and losses [T]: iterate t (the start at 0) and its visual
    loss (without penalty); rows past ``iterations`` repeat the last."""

    path: jax.Array
    path_points: jax.Array
    path_length: jax.Array
    final_q: jax.Array
    final_loss: jax.Array
    iterations: jax.Array
    stop_reason: jax.Array
    iterates: jax.Array
    losses: jax.Array


def gradient_descent(problem: Problem, params: DescentParams, max_steps: int, *, smooth_attempts: int = 0,
                     smooth_points: int = 64, key: jax.Array | None = None) -> DescentResult:
    """Projected Adam (``descent.projected_step``) on ``objective (+ penalty)`` from ``q_start``.

    ``max_steps`` (static) is the length of the recorded path; ``max_iterations``
    (traced) may stop it earlier. The penalty needs ``validity.signed_distance``.
    """
    opt = descent.adam(params.learning_rate, params.beta1, params.beta2)

    def total(q):
        """(loss + penalty, its gradient, the visual loss alone)."""
        loss, grad = problem.objective.value_and_grad(q)
        if isinstance(params.collision_weight, (int, float)) and params.collision_weight == 0:
            return loss, grad, loss
        pen, pen_grad = jax.value_and_grad(
            lambda x: jnp.square(jax.nn.relu(params.collision_margin - problem.validity.signed_distance(x)))
        )(q)
        return loss + params.collision_weight * pen, grad + params.collision_weight * pen_grad, loss

    q0 = problem.q_start.astype(jnp.float32)
    loss0, grad0, visual0 = total(q0)
    path = jnp.zeros((max_steps + 1,) + q0.shape, q0.dtype).at[0].set(q0)
    losses = jnp.zeros((max_steps + 1,), jnp.float32).at[0].set(visual0)
    # The rule watches the lowest total loss of the iterates so far (the paper's literal rule
    # compares consecutive values: with relative_stop False that is the same for a descending run).
    stall0 = stopping.update(stopping.init(), loss0, params.stop_tolerance, params.relative_stop)

    def running(c):
        q, s, loss, grad, i, stall, best, path, losses = c
        return (i < jnp.minimum(params.max_iterations, max_steps)) & (stall.count < params.patience)

    def body(c):
        q, s, loss, grad, i, stall, best, path, losses = c
        q, s = descent.projected_step(opt, grad, s, q, problem.lower, problem.upper)
        new_loss, new_grad, visual = total(q)
        watched = jnp.where(params.relative_stop, jnp.minimum(best, new_loss), new_loss)
        stall = stopping.update(stall, watched, params.stop_tolerance, params.relative_stop)
        return (q, s, new_loss, new_grad, i + 1, stall, jnp.minimum(best, new_loss), path.at[i + 1].set(q),
                losses.at[i + 1].set(visual))

    init = (q0, opt.init(q0), loss0, grad0, jnp.zeros((), jnp.int32), stall0, loss0, path, losses)
    q, _, _, _, iters, stall, _, path, losses = jax.lax.while_loop(running, body, init)
    n = iters + 1
    path = jnp.where(jnp.arange(path.shape[0])[:, None] < n, path, q)
    losses = jnp.where(jnp.arange(losses.shape[0]) < n, losses, losses[iters])
    iterates = path
    if smooth_attempts > 0:
        key = jax.random.key(0) if key is None else key
        path, n = shortcut(
            path,
            n,
            lambda a, b: segment_free(problem.validity.node_free, a, b, smooth_points, params.edge_resolution),
            smooth_attempts,
            key,
        )
    final_loss, _ = problem.objective.value_and_grad(q)
    stop = jnp.where(stall.count >= params.patience, CONVERGED, MAX_ITERATIONS).astype(jnp.int32)
    return DescentResult(path, n, path_length(path, n), q, final_loss, iters, stop, iterates, losses)


def dr_robot(problem: Problem, params: DescentParams = DescentParams(), max_steps: int = 1000) -> DescentResult:
    """Dr.Robot: the iterates of Adam on the visual loss."""
    return gradient_descent(problem, dataclasses.replace(params, collision_weight=0.0), max_steps)


def prof_robot(problem: Problem, params: DescentParams = DescentParams(collision_weight=100.0), max_steps: int = 1000,
               key: jax.Array | None = None) -> DescentResult:
    """Prof.Robot: Dr.Robot plus a collision penalty and path smoothing."""
    return gradient_descent(problem, params, max_steps, smooth_attempts=100, key=key)


def rrt_star_params(**overrides) -> PlannerParams:
    """vRRT's machinery as explicit-goal RRT*: random steering, 10 % goal bias
    (steps toward the goal), uniform parents, no gradient steps; stops when the
    goal is reached (loss 0) or the usual stall rule fires."""
    base = dict(explore_ratio=0.9, hint_ratio=1.0, frontier_ratio=0.0, alpha=0.0, stop_tolerance=-1.0,
                goal_loss=1e-10, max_iterations=2000)
    base.update(overrides)
    return PlannerParams(**base)


def explicit_goal_problem(problem: Problem, q_goal: jax.Array) -> Problem:
    """``problem`` with the goal configuration as objective and goal-bias target."""
    return dataclasses.replace(problem, objective=ConfigurationGoal(q_goal), hint=q_goal, has_hint=jnp.asarray(True))


def rrt_star(config: PlannerConfig, problem: Problem, q_goal: jax.Array, key: jax.Array,
             params: PlannerParams | None = None) -> PlanResult:
    """Explicit-goal RRT* from ``problem.q_start`` to ``q_goal`` [d]."""
    return plan(config, rrt_star_params() if params is None else params, explicit_goal_problem(problem, q_goal), key)


def dr_robot_rrt_star(config: PlannerConfig, problem: Problem, key: jax.Array,
                      descent: DescentParams = DescentParams(), max_steps: int = 1000) -> tuple[PlanResult, DescentResult]:
    """Dr.Robot + RRT*: Dr.Robot's final q becomes RRT*'s explicit goal."""
    estimate = dr_robot(problem, descent, max_steps)
    return rrt_star(config, problem, estimate.final_q, key), estimate
