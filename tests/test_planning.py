"""Planner: tree invariants, inherited optimizer state, frontier sampling,
rewiring, stopping, shortcutting, vmap and recompilation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from planning_fixtures import CSpaceBalls, ball_problem

from vrrt_jax.planning import frontier as F
from vrrt_jax.planning import optimizers
from vrrt_jax.planning.rrt_star import long_segment_free, segment_free
from vrrt_jax.planning.shortcut import path_length, shortcut
from vrrt_jax.planning.tree import EXPLOIT, EXPLORE, ROOT, init_tree, insert, recompute_costs
from vrrt_jax.planning.vrrt import (CAPACITY, CONVERGED, MAX_ITERATIONS, PlannerConfig, PlannerParams, Problem,
                                    joint_jump, plan)

CFG = PlannerConfig(capacity=1024, batch_size=16, frontier_size=64, history_length=256, shortcut_attempts=50)
plan_jit = jax.jit(plan, static_argnums=0)


@pytest.fixture(scope="module")
def result():
    problem, q_goal = ball_problem()
    r = plan_jit(CFG, PlannerParams(max_iterations=50), problem, jax.random.key(0))
    return problem, q_goal, jax.tree.map(np.asarray, r)


def ancestors_reach_root(parent, n):
    for i in range(n):
        seen, j = 0, i
        while j != 0:
            j = parent[j]
            seen += 1
            assert j >= 0 and seen <= n, f"node {i} does not reach the root"


def test_tree_invariants(result):
    problem, _, r = result
    t = r.tree
    n = int(t.count)
    assert 1 < n <= CFG.capacity
    assert t.parent[0] == -1 and t.kind[0] == ROOT
    assert np.all(t.parent[1:n] >= 0) and np.all(t.parent[1:n] < n)
    ancestors_reach_root(t.parent, n)
    # Costs are path lengths from the root.
    edge = np.linalg.norm(t.q[1:n] - t.q[t.parent[1:n]], axis=1)
    np.testing.assert_allclose(t.cost[1:n], t.cost[t.parent[1:n]] + edge, atol=1e-4)
    assert np.all(np.isfinite(t.q[:n])) and np.all(np.isfinite(t.loss[:n])) and np.all(np.isfinite(t.grad[:n]))
    # Every node and edge is free (checked densely here).
    free = jax.vmap(problem.validity.node_free)
    assert np.all(free(jnp.asarray(t.q[:n])))
    for i in range(1, n):
        a, b = t.q[t.parent[i]], t.q[i]
        pts = a[None] + np.linspace(0, 1, 50)[:, None] * (b - a)[None]
        assert np.all(free(jnp.asarray(pts)))


def test_parent_precedes_child_without_rewiring():
    problem, _ = ball_problem()
    cfg = dataclasses.replace(CFG, rewire_neighbours=0)
    r = plan_jit(cfg, PlannerParams(max_iterations=30), problem, jax.random.key(3))
    n = int(r.tree.count)
    assert np.all(np.asarray(r.tree.parent[1:n]) < np.arange(1, n))


def test_reaches_goal_around_obstacle(result):
    problem, q_goal, r = result
    assert np.abs(r.final_q - np.asarray(q_goal)).mean() < 0.05
    path = r.path[: int(r.path_points)]
    np.testing.assert_allclose(path[0], 0.0, atol=1e-6)
    np.testing.assert_allclose(path[-1], r.final_q, atol=1e-6)
    # The shortcut path is free, no longer than the tree path.
    free = jax.vmap(problem.validity.node_free)
    for a, b in zip(path[:-1], path[1:]):
        assert np.all(free(jnp.asarray(a[None] + np.linspace(0, 1, 100)[:, None] * (b - a)[None])))
    raw = r.raw_path[: int(r.raw_points)]
    raw_len = np.linalg.norm(np.diff(raw, axis=0), axis=1).sum()
    assert r.path_length <= raw_len + 1e-5
    # The ball sits on the straight line: the path must bend around it.
    assert r.path_length > np.linalg.norm(np.asarray(q_goal)) + 1e-3


def test_inherited_adam_equals_optax_along_branch(result):
    """Follow the longest chain of exploit nodes back to an explored node (or
    the root, whose state is zero): every node is one optax Adam step from
    the node it was expanded from, with the state carried along the chain."""
    _, _, r = result
    t = r.tree
    n = int(t.count)
    opt = optax.adam(learning_rate=0.04, b1=0.9, b2=0.9, eps=1e-8)
    best, best_chain = None, []
    for i in range(n):
        chain, j = [], i
        while t.kind[j] == EXPLOIT:
            chain.append(j)
            j = t.origin[j]
        if len(chain) > len(best_chain):
            best, best_chain = j, chain
    assert len(best_chain) >= 5, "no exploit chain of length 5"
    assert t.kind[best] in (ROOT, EXPLORE)
    q = jnp.asarray(t.q[best])
    state = opt.init(q)
    for node in reversed(best_chain):
        parent = t.origin[node]
        updates, state = opt.update(jnp.asarray(t.grad[parent]), state, q)
        q = optax.apply_updates(q, updates)
        np.testing.assert_allclose(q, t.q[node], rtol=1e-5, atol=1e-6)
        adam_state = jax.tree.map(lambda x: x[node], t.opt_state)
        np.testing.assert_allclose(adam_state.mu, state[0].mu, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(adam_state.nu, state[0].nu, rtol=1e-5, atol=1e-9)
        assert int(adam_state.count) == int(state[0].count)


@pytest.mark.parametrize("name", optimizers.OPTIMIZERS)
def test_every_optimizer_matches_optax_chain(name):
    """One inherit-and-update step equals the same optax transformation then -alpha."""
    params = PlannerParams(beta1=0.8, beta2=0.95, momentum=0.7, alpha=0.05).as_arrays()
    ref = {
        "sgd": optax.sgd(0.05),
        "momentum": optax.sgd(0.05, momentum=0.7),
        "nesterov": optax.sgd(0.05, momentum=0.7, nesterov=True),
        "adagrad": optax.chain(optax.scale_by_rss(0.0, eps=1e-8), optax.scale(-0.05)),
        "rmsprop": optax.rmsprop(0.05, decay=0.95, eps=1e-8),
        "adam": optax.adam(0.05, b1=0.8, b2=0.95, eps=1e-8),
        "lion": optax.lion(0.05, b1=0.8, b2=0.95, weight_decay=0.0),
    }[name]
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.normal(size=4), jnp.float32)
    s_ours, s_ref, q_ref = optimizers.init_state(name, params, q), ref.init(q), q
    for _ in range(4):
        g = jnp.asarray(rng.normal(size=4), jnp.float32)
        q, s_ours = optimizers.step(name, params, s_ours, g, q)
        u, s_ref = ref.update(g, s_ref, q_ref)
        q_ref = optax.apply_updates(q_ref, u)
        np.testing.assert_allclose(q, q_ref, rtol=1e-5, atol=1e-6)


def test_geometric_rank_sampler_matches_formula():
    kappa, m, n = 0.9, 200, 200_000
    ranks = np.asarray(F.sample_geometric_rank(jax.random.key(0), jnp.float32(kappa), jnp.int32(m), (n,)))
    assert ranks.min() >= 0 and ranks.max() < m
    counts = np.bincount(ranks, minlength=m)
    expected = n * np.asarray(F.geometric_pmf(kappa, m))
    # Chi-square over ranks with enough expected mass (pooled tail).
    cut = int(np.argmax(expected < 20))
    obs = np.append(counts[:cut], counts[cut:].sum())
    exp = np.append(expected[:cut], expected[cut:].sum())
    chi2 = np.sum((obs - exp) ** 2 / exp)
    dof = len(obs) - 1
    assert chi2 < dof + 5 * np.sqrt(2 * dof), (chi2, dof)
    # Truncation to a young tree's frontier, and the degenerate kappa = 0.
    small = np.asarray(F.sample_geometric_rank(jax.random.key(1), jnp.float32(0.9), jnp.int32(3), (10_000,)))
    assert set(np.unique(small)) == {0, 1, 2}
    p = np.asarray(F.geometric_pmf(0.9, 3))
    np.testing.assert_allclose(np.bincount(small) / 10_000, p, atol=0.02)
    zero = F.sample_geometric_rank(jax.random.key(2), jnp.float32(0.0), jnp.int32(50), (100,))
    assert np.all(np.asarray(zero) == 0)


def test_rewiring_never_raises_a_cost_and_costs_stay_exact():
    problem, _ = ball_problem(wall=False)
    cfg = dataclasses.replace(CFG, rewire_neighbours=32)
    # Pure random exploration with long steps grows zig-zag branches that
    # rewiring straightens.
    params = dict(explore_ratio=1.0, frontier_ratio=0.0, step_size=0.2, rewire_radius=0.5, edge_resolution=0.05)
    for iters in (10, 20, 30):
        before = jax.tree.map(np.asarray, plan_jit(cfg, PlannerParams(max_iterations=iters, **params), problem, jax.random.key(5)))
        after = jax.tree.map(np.asarray, plan_jit(cfg, PlannerParams(max_iterations=iters + 1, **params), problem, jax.random.key(5)))
        n = int(before.tree.count)
        np.testing.assert_array_equal(after.tree.q[:n], before.tree.q[:n])
        assert np.all(after.tree.cost[:n] <= before.tree.cost[:n] + 1e-6)
        t = after.tree
        m = int(t.count)
        edge = np.linalg.norm(t.q[1:m] - t.q[t.parent[1:m]], axis=1)
        np.testing.assert_allclose(t.cost[1:m], t.cost[t.parent[1:m]] + edge, atol=1e-4)
        ancestors_reach_root(t.parent, m)
    assert after.history.rewired[: iters + 1].sum() > 0, "no rewiring happened: the test proves nothing"


def test_recompute_costs_any_order():
    d = 2
    q = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    tree = init_tree(6, q[0], 0.0, jnp.zeros(d), ())
    tree, _ = insert(tree, jnp.ones(3, bool), q[1:], jnp.array([0, 1, 2]), jnp.array([0, 1, 2]), jnp.zeros(3), jnp.zeros((3, d)), (), jnp.ones(3, jnp.int32), 1)
    # Re-attach node 2 under node 3 (inserted after it) and node 3 under the root.
    tree = tree._replace(parent=tree.parent.at[2].set(3).at[3].set(0))
    tree = recompute_costs(tree)
    np.testing.assert_allclose(tree.cost[:4], [0.0, 1.0, np.sqrt(5) + 1.0, np.sqrt(5)], rtol=1e-6)


def test_insert_drops_rows_past_capacity():
    d = 2
    tree = init_tree(4, jnp.zeros(d), 0.0, jnp.zeros(d), ())
    keep = jnp.array([True, False, True, True, True])
    q = jnp.arange(10.0).reshape(5, 2)
    tree, idx = insert(tree, keep, q, jnp.zeros(5, jnp.int32), jnp.zeros(5, jnp.int32), jnp.zeros(5), jnp.zeros((5, d)), (), jnp.ones(5, jnp.int32), 1)
    assert int(tree.count) == 4
    np.testing.assert_array_equal(idx, [1, -1, 2, 3, -1])
    np.testing.assert_array_equal(tree.q[1:], q[jnp.array([0, 2, 3])])


def test_stop_reasons():
    problem, _ = ball_problem(wall=False)
    small = dataclasses.replace(CFG, capacity=16 * 5 + 1)
    r = plan_jit(small, PlannerParams(max_iterations=100), problem, jax.random.key(0))
    assert int(r.stop_reason) == CAPACITY and np.isfinite(float(r.final_loss))
    r = plan_jit(CFG, PlannerParams(max_iterations=3), problem, jax.random.key(0))
    assert int(r.stop_reason) == MAX_ITERATIONS and int(r.iterations) == 3
    r = plan_jit(CFG, PlannerParams(max_iterations=1000, patience=5, stop_tolerance=1.0), problem, jax.random.key(0))
    assert int(r.stop_reason) == CONVERGED and int(r.iterations) == 5


def test_no_recompile_for_new_problems_and_params():
    traces = []

    def counted(config, params, problem, key):
        traces.append(1)
        return plan(config, params, problem, key)

    f = jax.jit(counted, static_argnums=0)
    p1, _ = ball_problem(goal=1.0)
    p2, _ = ball_problem(goal=1.5, hint=jnp.ones(3))
    f(CFG, PlannerParams(max_iterations=5), p1, jax.random.key(0))
    f(CFG, PlannerParams(max_iterations=7, alpha=0.02, kappa=0.5, explore_ratio=0.5), p2, jax.random.key(1))
    assert len(traces) == 1


def two_problems():
    """Two ball problems stacked along a leading problem axis, their keys, and the second problem alone."""
    p1, _ = ball_problem(goal=1.0)
    p2, _ = ball_problem(goal=1.4)
    return jax.tree.map(lambda a, b: jnp.stack([a, b]), p1, p2), jax.random.split(jax.random.key(0), 2), p2


def test_vmap_over_problems_matches_single():
    batch, keys, p2 = two_problems()
    params = PlannerParams(max_iterations=25)
    many = jax.jit(jax.vmap(lambda p, k: plan(CFG, params, p, k)))(batch, keys)
    one = plan_jit(CFG, params, p2, keys[1])
    np.testing.assert_allclose(many.final_q[1], one.final_q, atol=1e-5)
    assert int(many.tree.count[1]) == int(one.tree.count)


def test_each_node_takes_its_gradient_step_once():
    """A node's exploitation child is deterministic: a second one would be a copy (exploit_once)."""
    problem, q_goal = ball_problem(d=7, goal=1.5)
    cfg = PlannerConfig(capacity=2048, batch_size=32, frontier_size=100, history_length=64, shortcut_attempts=10)
    params = PlannerParams(max_iterations=60, stop_tolerance=-1.0)
    runs = {once: jax.tree.map(np.asarray, plan_jit(dataclasses.replace(cfg, exploit_once=once), params, problem,
                                                    jax.random.key(0))) for once in (True, False)}
    for once, r in runs.items():
        n = int(r.tree.count)
        q, kind, origin = r.tree.q[:n], r.tree.kind[:n], r.tree.origin[:n]
        distinct = len(np.unique(np.round(q, 6), axis=0))
        most_exploit_children = np.bincount(origin[kind == EXPLOIT]).max()
        if once:
            assert most_exploit_children == 1 and distinct == n
        else:  # the plain rule: the best nodes are exploited again and again, their children repeat
            assert most_exploit_children > 1 and distinct < n
    err = {once: np.abs(r.final_q - np.asarray(q_goal)).mean() for once, r in runs.items()}
    assert err[True] < err[False]


def test_render_chunk_plans_the_same_tree_under_vmap():
    """Evaluating the new nodes a few at a time (lax.map) changes memory, not the plan."""
    batch, keys, _ = two_problems()
    params = PlannerParams(max_iterations=20)
    whole_cfg = dataclasses.replace(CFG, render_chunk=0)
    whole = jax.jit(jax.vmap(lambda p, k: plan(whole_cfg, params, p, k)))(batch, keys)
    for chunk in (5, 1, None):  # 16 expansions: chunks of 5, 5, 5 and 1; one at a time; the backend's choice
        chunked_cfg = dataclasses.replace(CFG, render_chunk=chunk)
        chunked = jax.jit(jax.vmap(lambda p, k: plan(chunked_cfg, params, p, k)))(batch, keys)
        np.testing.assert_array_equal(np.asarray(chunked.tree.count), np.asarray(whole.tree.count))
        np.testing.assert_allclose(np.asarray(chunked.tree.q), np.asarray(whole.tree.q), atol=1e-6)
        np.testing.assert_allclose(np.asarray(chunked.tree.loss), np.asarray(whole.tree.loss), rtol=1e-6)
    assert dataclasses.replace(CFG, render_chunk=None).resolved_render_chunk() == (1 if jax.default_backend() == "cpu"
                                                                                   else 0)
    with pytest.raises(ValueError, match="render_chunk"):
        PlannerConfig(batch_size=16, render_chunk=17)


def test_hint_steers_toward_hint():
    problem, q_goal = ball_problem(wall=False, hint=jnp.full(3, 0.69282))
    r = plan_jit(CFG, PlannerParams(max_iterations=60, hint_ratio=1.0, alpha=0.0), problem, jax.random.key(0))
    # With alpha = 0 only hint steps make progress toward the goal.
    assert np.abs(np.asarray(r.final_q) - np.asarray(q_goal)).mean() < 0.1
    assert np.sum(np.asarray(r.tree.kind) == 3) > 0


def test_segment_free_rejects_coarse_checks():
    free = lambda q: jnp.all(jnp.abs(q) < 10)  # noqa: E731
    a, b = jnp.zeros(2), jnp.array([0.5, 0.0])
    assert bool(segment_free(free, a, b, 51, 0.01))
    assert not bool(segment_free(free, a, b, 5, 0.01))


def test_frontier_strategies_run():
    problem, q_goal = ball_problem(wall=False)
    for strategy in F.FRONTIER_STRATEGIES:
        cfg = dataclasses.replace(CFG, frontier_strategy=strategy)
        r = plan_jit(cfg, PlannerParams(max_iterations=10), problem, jax.random.key(0))
        assert np.isfinite(float(r.final_loss))


def test_separated_frontier_plans_and_reduces_to_the_plain_one():
    """frontier_candidates > 0 with separation 0 grows the plain tree, node for node; a separation runs."""
    problem, _ = ball_problem(wall=True)
    params = PlannerParams(max_iterations=12, stop_tolerance=-1.0)
    plain = plan_jit(CFG, params, problem, jax.random.key(2))
    cfg = dataclasses.replace(CFG, frontier_candidates=256)
    same = plan_jit(cfg, params, problem, jax.random.key(2))
    np.testing.assert_array_equal(np.asarray(same.tree.q), np.asarray(plain.tree.q))
    np.testing.assert_array_equal(np.asarray(same.tree.parent), np.asarray(plain.tree.parent))
    apart = plan_jit(cfg, dataclasses.replace(params, frontier_separation=0.2), problem, jax.random.key(2))
    assert np.isfinite(float(apart.final_loss)) and int(apart.tree.count) > 1
    assert not np.array_equal(np.asarray(apart.tree.q), np.asarray(plain.tree.q))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class OneJointTrap:
    """Squared error in every joint but the last, whose term has its best minimum at the goal and a worse one a
    half turn away (a wrist whose tool looks alike after a half turn)."""

    q_goal: jax.Array

    def value(self, q):
        x = q[-1] - self.q_goal[-1]
        return jnp.mean(jnp.square(q[:-1] - self.q_goal[:-1])) + 0.05 * (1 - jnp.cos(2 * x)) + 0.02 * (1 - jnp.cos(x))

    def value_and_grad(self, q):
        return jax.value_and_grad(self.value)(q)


def one_joint_trap(centers=None, radii=None):
    d = 7
    lower, upper = -jnp.pi * jnp.ones(d), jnp.pi * jnp.ones(d)
    q_goal = jnp.array([0.3, -0.2, 0.4, 0.1, -0.3, 0.2, -1.6])
    q_start = jnp.zeros(d).at[-1].set(1.5)  # in the worse basin of the last joint
    centers = jnp.full((1, d), 10.0) if centers is None else centers
    radii = jnp.array([0.3]) if radii is None else radii
    return Problem(q_start, lower, upper, OneJointTrap(q_goal), CSpaceBalls(centers, radii, lower, upper),
                   jnp.zeros(d), jnp.asarray(False)), q_goal


def test_joint_jump_moves_one_joint_within_radius_and_limits():
    q = jnp.array([[0.0, 2.9, -1.0]] * 4000)
    lower, upper = jnp.array([-1.0, -3.0, -3.0]), jnp.array([1.0, 3.0, 3.0])
    out = np.asarray(joint_jump(jax.random.key(0), q, lower, upper, 0.5))
    moved = np.abs(out - np.asarray(q)) > 0
    assert moved.sum(axis=1).max() == 1 and moved.sum() > 3900  # one joint each (a draw may land on the old value)
    assert np.all(np.bincount(moved.argmax(axis=1)[moved.any(axis=1)], minlength=3) > 1100)  # every joint
    assert np.all(np.abs(out - np.asarray(q)) <= 0.5 + 1e-6)
    assert np.all(out >= np.asarray(lower)) and np.all(out <= np.asarray(upper))
    second = out[moved[:, 1], 1]  # uniform in [2.4, 3.0]: the limit cuts the interval, most moves go down
    assert second.max() <= 3.0 and 0.78 < (second < 2.9).mean() < 0.88
    with pytest.raises(ValueError, match="joint_jumps"):
        PlannerConfig(batch_size=16, joint_jumps=17)


def test_joint_jumps_leave_a_one_joint_local_minimum():
    """The last joint starts in the worse of its two basins: steps toward the rho-ball never cross the barrier,
    jumps do (BENCHMARKS.md, section 10: the Panda's wrist a half turn off)."""
    problem, q_goal = one_joint_trap()
    cfg = PlannerConfig(capacity=2048, batch_size=16, frontier_size=64, history_length=128, shortcut_attempts=10)
    params = PlannerParams(max_iterations=100, stop_tolerance=-1.0)
    for seed in range(3):
        err = {J: float(np.abs(np.asarray(plan_jit(dataclasses.replace(cfg, joint_jumps=J), params, problem,
                                                   jax.random.key(seed)).final_q) - np.asarray(q_goal)).mean())
               for J in (0, 2)}
        assert err[0] > 0.4 and err[2] < 0.02, (seed, err)


def test_joint_jump_edges_are_checked():
    """A ball across the last joint's line between the two basins: every edge of the tree, the jumps' long ones
    included, is free when checked densely."""
    centre = jnp.array([[0.3, -0.2, 0.4, 0.1, -0.3, 0.2, 0.0]])
    problem, _ = one_joint_trap(centre, jnp.array([0.25]))
    cfg = PlannerConfig(capacity=1024, batch_size=16, frontier_size=64, history_length=64, shortcut_attempts=10,
                        joint_jumps=4)
    r = jax.tree.map(np.asarray, plan_jit(cfg, PlannerParams(max_iterations=40, stop_tolerance=-1.0), problem,
                                          jax.random.key(0)))
    n = int(r.tree.count)
    a, b = r.tree.q[r.tree.parent[1:n]], r.tree.q[1:n]
    long_edges = np.abs(b - a).max(axis=1) > 0.12
    assert long_edges.sum() > 20  # jumps were taken
    points = a[:, None] + np.linspace(0, 1, 400)[None, :, None] * (b - a)[:, None]
    assert np.all(jax.vmap(jax.vmap(problem.validity.node_free))(jnp.asarray(points)))


def test_long_segment_free_is_segment_free_in_one_chunk_and_checks_long_segments_finely():
    balls = CSpaceBalls(jnp.array([[1.5, 0.0]]), jnp.array([0.004]), -10 * jnp.ones(2), 10 * jnp.ones(2))
    rng = np.random.default_rng(0)
    wide = CSpaceBalls(jnp.array([[1.5, 0.0]]), jnp.array([0.3]), -10 * jnp.ones(2), 10 * jnp.ones(2))
    starts = rng.uniform([1.0, -0.5], [2.0, 0.5], (400, 2))
    ends = jnp.asarray(np.stack([starts, starts + rng.uniform(-0.2, 0.2, (400, 2))]), jnp.float32)
    one_chunk = np.asarray(jax.vmap(lambda a, b: long_segment_free(wide.node_free, a, b, 16, 0.01, 1))(*ends))
    plain = np.asarray(jax.vmap(lambda a, b: segment_free(wide.node_free, a, b, 16, 0.01))(*ends))
    np.testing.assert_array_equal(one_chunk, plain)  # one chunk: exactly segment_free
    assert 50 < plain.sum() < 350  # free, blocked and too long all occur
    a, b = jnp.zeros(2), jnp.array([3.0, 0.0])  # passes through a ball 8 mm wide
    assert not bool(segment_free(balls.node_free, a, b, 16, 0.01))  # too long for 16 points
    assert not bool(long_segment_free(balls.node_free, a, b, 16, 0.01, 20))  # 20 chunks of 15 steps: 0.01 rad apart
    clear = jnp.array([3.0, 0.05])
    assert bool(long_segment_free(balls.node_free, a, clear, 16, 0.01, 20))  # misses it: free
    assert not bool(long_segment_free(balls.node_free, a, clear, 16, 0.01, 19))  # more than 19 chunks: refused
    # The 15-step spacing would step over the ball: the check really is at 0.01 rad.
    coarse = jnp.linspace(0, 1, 16)[:, None] * b[None]
    assert bool(jnp.all(jax.vmap(balls.node_free)(coarse)))


def test_shortcut_replaces_long_detours():
    """A path that turns a joint 2 rad out and back: one chunk of 64 points cannot replace a stretch in which a
    joint moves more than 0.63 rad, so the detour stays; chunks remove it."""
    free = lambda q: jnp.all(jnp.abs(q) < 10)  # noqa: E731
    out = np.linspace(0, 2.0, 51)
    detour = np.concatenate([out, out[::-1][1:]])
    path = np.zeros((128, 2), np.float32)
    path[:101, 0] = np.linspace(0, 1, 101)
    path[:101, 1] = detour
    path[101:] = path[100]
    n = jnp.asarray(101)
    lengths = {}
    for chunks in (1, 16):
        check = lambda a, b, c=chunks: long_segment_free(free, a, b, 64, 0.01, c)  # noqa: E731
        new, m = shortcut(jnp.asarray(path), n, check, 100, jax.random.key(0))
        lengths[chunks] = float(path_length(new, m))
        np.testing.assert_allclose(np.asarray(new[int(m) - 1]), path[100], atol=1e-6)  # the ends stay
    assert lengths[16] < 1.05 and lengths[1] > 1.8, lengths  # one chunk can only trim the detour to 0.74 rad high
