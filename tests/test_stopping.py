"""The stop rules (``planning.stopping``): jitted update vs host replay, scale invariance, both planners."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planning_fixtures import ball_problem

from vrrt_jax.planning import stopping
from vrrt_jax.planning.baselines import DescentParams, dr_robot
from vrrt_jax.planning.objectives import ConfigurationGoal
from vrrt_jax.planning.vrrt import CONVERGED, MAX_ITERATIONS, PlannerConfig, PlannerParams, plan


@jax.jit
def _device_stop(curve, tolerance, patience, relative):
    """The iteration at which ``stopping.update`` reaches ``patience`` on ``curve`` (-1: never)."""

    def body(carry, loss):
        stall, t, fired = carry
        stall = stopping.update(stall, loss, tolerance, relative)
        fired = jnp.where((fired < 0) & (t > 0) & (stall.count >= patience), t, fired)
        return (stall, t + 1, fired), None

    (_, _, fired), _ = jax.lax.scan(body, (stopping.init(), jnp.int32(0), jnp.int32(-1)), curve)
    return fired


@pytest.mark.parametrize("relative", [True, False])
def test_jitted_rule_matches_the_host_replay(relative):
    rng = np.random.default_rng(0)
    for trial in range(40):
        # Descending curves with plateaus, as a best loss is.
        steps = rng.exponential(1.0, 80) * (rng.uniform(size=80) < 0.3)
        curve = (1.0 + steps[::-1].cumsum()[::-1]) * 10.0 ** rng.uniform(-4, 1)
        curve = curve.astype(np.float32)
        tol = float(10 ** rng.uniform(-3, -1)) * (1.0 if relative else float(curve[-1]))
        patience = int(rng.integers(2, 12))
        host = stopping.replay(curve.astype(np.float64), tol, patience, relative)
        dev = int(_device_stop(jnp.asarray(curve), tol, patience, relative))
        assert (host if host is not None else -1) == dev, (trial, tol, patience)


def test_negative_tolerance_never_stops():
    flat = jnp.ones(50, jnp.float32)
    for relative in (True, False):
        assert int(_device_stop(flat, -1.0, 3, relative)) == -1
        assert stopping.replay(np.ones(50), -1.0, 3, relative) is None
    # A flat curve stalls at once with any tolerance >= 0.
    assert int(_device_stop(flat, 0.0, 3, True)) == 3


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ScaledGoal:
    """``scale`` times the mean squared joint error: the same problem on another loss scale."""

    q_goal: jax.Array
    scale: jax.Array

    def value_and_grad(self, q):
        loss, grad = ConfigurationGoal(self.q_goal).value_and_grad(q)
        return self.scale * loss, self.scale * grad


CFG = PlannerConfig(capacity=2048, batch_size=16, frontier_size=64, history_length=128, shortcut_attempts=4)
plan_jit = jax.jit(plan, static_argnums=0)


def _plan_scaled(scale, params):
    problem, q_goal = ball_problem(d=3, goal=2.0)
    problem = dataclasses.replace(problem, objective=ScaledGoal(q_goal, jnp.float32(scale)))
    return jax.tree.map(np.asarray, plan_jit(CFG, params, problem, jax.random.key(1)))


def test_relative_rule_stops_vrrt_at_the_same_iteration_on_any_loss_scale():
    # Powers of two scale losses and gradients exactly; with opt_eps = 0 Adam's step is then the same.
    params = PlannerParams(max_iterations=120, stop_tolerance=0.02, patience=6, opt_eps=0.0)
    runs = [_plan_scaled(s, params) for s in (2.0**-12, 1.0, 2.0**12)]
    assert all(int(r.stop_reason) == CONVERGED for r in runs)
    assert len({int(r.iterations) for r in runs}) == 1
    np.testing.assert_array_equal(runs[0].final_q, runs[2].final_q)
    # The literal rule with one absolute tolerance stops at once on the small scale, not on the large one.
    lit = dataclasses.replace(params, relative_stop=False, stop_tolerance=1e-4)
    small, large = _plan_scaled(2.0**-12, lit), _plan_scaled(2.0**12, lit)
    assert int(small.iterations) == 6 and int(large.iterations) > int(small.iterations)


def test_descent_baseline_uses_the_same_rule():
    problem, q_goal = ball_problem(d=3, goal=1.0, wall=False)
    run = jax.jit(dr_robot, static_argnums=2)
    for scale in (2.0**-12, 2.0**12):
        p = dataclasses.replace(problem, objective=ScaledGoal(q_goal, jnp.float32(scale)))
        r = run(p, DescentParams(stop_tolerance=0.01, patience=5), 400)
        if scale == 2.0**-12:
            first = r
        assert int(r.stop_reason) == CONVERGED
    assert int(first.iterations) == int(r.iterations)
    # The losses it records are the objective's at its iterates.
    n = int(r.iterations) + 1
    expect = jax.vmap(lambda q: ScaledGoal(q_goal, jnp.float32(2.0**12)).value_and_grad(q)[0])(r.iterates[:n])
    np.testing.assert_allclose(np.asarray(r.losses[:n]), np.asarray(expect), rtol=1e-6)
    # Off: the iteration limit.
    off = run(dataclasses.replace(problem, objective=ScaledGoal(q_goal, jnp.float32(1.0))),
              DescentParams(stop_tolerance=-1.0, max_iterations=50), 400)
    assert int(off.stop_reason) == MAX_ITERATIONS and int(off.iterations) == 50
