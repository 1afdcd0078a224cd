"""The stop-rule replay (``bench.budget``) against the planner's own stop decision."""

import jax
import numpy as np
import pytest
from planning_fixtures import ball_problem

from vrrt_jax.bench.budget import best_by_iteration, stop_iteration
from vrrt_jax.planning.vrrt import CONVERGED, PlannerConfig, PlannerParams, plan

CFG = PlannerConfig(capacity=1024, batch_size=16, frontier_size=64, history_length=128, shortcut_attempts=10)
plan_jit = jax.jit(plan, static_argnums=0)


@pytest.fixture(scope="module")
def long_run():
    problem, _ = ball_problem()
    r = plan_jit(CFG, PlannerParams(max_iterations=60, stop_tolerance=-1.0), problem, jax.random.key(3))
    return problem, jax.tree.map(np.asarray, r)


def test_best_curve_ends_at_the_planners_best(long_run):
    _, r = long_run
    n = int(r.iterations)
    best, idx = best_by_iteration(r.tree.loss, r.tree.iteration, np.arange(len(r.tree.loss)) < r.tree.count, n)
    assert best.shape == (n + 1,) and np.all(np.diff(best) <= 0)
    assert best[0] == pytest.approx(float(r.tree.loss[0]))
    assert idx[-1] == int(r.best_node) and best[-1] == pytest.approx(float(r.final_loss))
    # Every entry is the minimum over the nodes made up to then.
    t = n // 2
    made = (r.tree.iteration <= t) & (np.arange(len(r.tree.loss)) < r.tree.count)
    assert best[t] == pytest.approx(float(r.tree.loss[made].min()))


@pytest.mark.parametrize("tolerance,patience,relative", [(2e-3, 4, False), (5e-4, 8, False), (0.05, 4, True),
                                                         (0.01, 4, True)])
def test_replay_predicts_when_and_where_the_planner_stops(long_run, tolerance, patience, relative):
    problem, r = long_run
    n = int(r.iterations)
    best, idx = best_by_iteration(r.tree.loss, r.tree.iteration, np.arange(len(r.tree.loss)) < r.tree.count, n)
    t_stop = stop_iteration(best, tolerance, patience, relative=relative)
    assert t_stop is not None and t_stop < n, "pick settings under which the rule fires within the long run"
    params = PlannerParams(max_iterations=60, stop_tolerance=tolerance, patience=patience, relative_stop=relative)
    s = jax.tree.map(np.asarray, plan_jit(CFG, params, problem, jax.random.key(3)))
    assert int(s.stop_reason) == CONVERGED and int(s.iterations) == t_stop
    assert int(s.best_node) == idx[t_stop] and float(s.final_loss) == pytest.approx(best[t_stop])


def test_stop_iteration_rule():
    curve = np.array([1.0, 0.5, 0.49, 0.489, 0.4889, 0.2, 0.2, 0.2])
    assert stop_iteration(curve, 0.05, 3, relative=False) == 4  # changes 0.01, 0.001, 0.0001 < 0.05
    assert stop_iteration(curve, 0.05, 4, relative=False) is None  # the drop to 0.2 resets the count
    assert stop_iteration(curve, 1e-3, 2, relative=False) == 7
    # Relative: 0.49, 0.489, 0.4889 are all within 5 % of the reference 0.5; the drop to 0.2 resets it.
    assert stop_iteration(curve, 0.05, 3, relative=True) == 4
    assert stop_iteration(curve, 0.05, 4, relative=True) is None
    # 0.49 is 2 % below 0.5 (a reset at t = 2); 0.489 and 0.4889 are under 1 % below 0.49.
    assert stop_iteration(curve, 0.01, 2, relative=True) == 4
    assert stop_iteration(curve, 0.01, 3, relative=True) is None
    # The relative rule does not care about the loss scale; the absolute one does.
    for scale in (1e-4, 1.0, 1e4):
        assert stop_iteration(curve * scale, 0.05, 3, relative=True) == 4
    assert stop_iteration(curve * 1e-4, 0.05, 3, relative=False) == 3
