"""Property tests (hypothesis): rasterizer invariants, planner tree
invariants under random settings, and inherited optimizer state equal to
optax along every branch.

Every jitted function has fixed shapes, so hypothesis draws only values and
each function compiles once. Examples are derandomized (the same every run)
and few: the suite runs on a 2-core CPU.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from planning_fixtures import ball_problem

from vrrt_jax.camera import look_at
from vrrt_jax.planning.tree import EXPLOIT, EXPLORE, HINT, ROOT
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams, plan
from vrrt_jax.render.rasterize import Gaussians, rasterize

W, H = 32, 24  # px: 2 x 2 tiles of 16
K = 8  # Gaussians drawn per example
SETTINGS = settings(max_examples=12, deadline=None, derandomize=True, database=None)

CAM = look_at((2.0, 0.3, 0.8), (0.0, 0.0, 0.3), width=W, height=H)
EYE = np.asarray(CAM.position_world, np.float64)
R = np.asarray(CAM.T_cam_world, np.float64)[:3, :3]  # rows: camera x, y, z axes in world


@jax.jit
def render(g, cam, bg):
    out = rasterize(g, cam, bg)
    return out.rgb, out.alpha, out.depth


def f32(shape, lo, hi):
    lo, hi = float(np.float32(lo)), float(np.float32(hi))
    return hnp.arrays(np.float32, shape, elements=st.floats(lo, hi, width=32, allow_nan=False))


@st.composite
def gaussians_in_view(draw, depth=(0.6, 3.0), n=K):
    """``n`` Gaussians in front of CAM: camera-frame offsets, then world.

    Depths are distinct by at least 1 mm: at exact ties (or ties within a
    float32 ulp) the front-to-back order is decided by rounding, so moving
    camera and scene together could legitimately swap two Gaussians.
    """
    steps = int((depth[1] - depth[0]) / 1e-3)
    k = draw(st.lists(st.integers(0, steps), min_size=n, max_size=n, unique=True))
    d = depth[0] + 1e-3 * np.asarray(k, np.float64)
    xy = draw(f32((n, 2), -0.5, 0.5)).astype(np.float64) * d[:, None]
    p_cam = np.concatenate([xy, d[:, None]], axis=1)
    means = EYE + p_cam @ R  # R^T p_cam
    return Gaussians(
        means=jnp.asarray(means, jnp.float32),
        quats=jnp.asarray(draw(f32((n, 4), -1.0, 1.0))),
        scales=jnp.asarray(draw(f32((n, 3), 0.02, 0.3))),
        opacities=jnp.asarray(draw(f32((n,), 0.05, 0.95))),
        colors=jnp.asarray(draw(f32((n, 3), 0.0, 1.0))),
    )


def concat(a: Gaussians, b: Gaussians) -> Gaussians:
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y]), a, b)


def opaque_wall(depth: float) -> Gaussians:
    """Two full-screen opaque layers at ``depth`` and ``depth + 0.1`` m: the
    second takes every pixel's transmittance to 0.01^2 <= 1e-4 (stop)."""
    means = np.stack([EYE + depth * R[2], EYE + (depth + 0.1) * R[2]])
    return Gaussians(
        means=jnp.asarray(means, jnp.float32),
        quats=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (2, 1)),
        scales=jnp.full((2, 3), 30.0),
        opacities=jnp.ones(2),
        colors=jnp.array([[0.2, 0.3, 0.4], [0.9, 0.1, 0.1]]),
    )


# ---------------------------------------------------------------- rasterizer


@SETTINGS
@given(hidden=gaussians_in_view(depth=(1.3, 4.0)), in_front=gaussians_in_view(depth=(0.3, 0.55), n=2),
       bg=f32((3,), 0.0, 1.0))
def test_gaussians_behind_an_opaque_wall_change_nothing(hidden, in_front, bg):
    """Whatever lies behind an opaque wall does not change a pixel, also with
    Gaussians in front of the wall.

    Recoloured hidden Gaussians keep every tile's list as it is, so the images
    are bit for bit equal. Transparent ones drop out of the lists, which moves
    tiles between the compositor's groups and so changes the order of float32
    sums: equal to rounding then."""
    wall = concat(in_front, opaque_wall(1.0))
    bg = jnp.asarray(bg)
    b = render(concat(wall, hidden), CAM, bg)
    # Same number of Gaussians on every side (one compile).
    recoloured = render(concat(wall, dataclasses.replace(hidden, colors=1.0 - hidden.colors)), CAM, bg)
    transparent = render(concat(wall, dataclasses.replace(hidden, opacities=jnp.zeros(K))), CAM, bg)
    for x, y, z in zip(recoloured, transparent, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(z))
        np.testing.assert_allclose(np.asarray(y), np.asarray(z), rtol=0, atol=1e-6)


def moved_camera(t: np.ndarray):
    """CAM moved by ``t`` (world, m): T' = T [I, -t; 0, 1]."""
    T = np.asarray(CAM.T_cam_world, np.float64).copy()
    T[:3, 3] = T[:3, 3] - T[:3, :3] @ t
    return dataclasses.replace(CAM, T_cam_world=jnp.asarray(T, jnp.float32))


@SETTINGS
@given(g=gaussians_in_view(), t=f32((3,), -1.0, 1.0), bg=f32((3,), 0.0, 1.0))
def test_moving_camera_and_scene_together_changes_nothing(g, t, bg):
    t = np.round(np.asarray(t, np.float64) * 64) / 64  # exact in float32
    moved = dataclasses.replace(g, means=g.means + jnp.asarray(t, jnp.float32))
    a = render(g, CAM, jnp.asarray(bg))
    b = render(moved, moved_camera(t), jnp.asarray(bg))
    np.testing.assert_allclose(a[0], b[0], atol=2e-4)  # rgb
    np.testing.assert_allclose(a[1], b[1], atol=2e-4)  # alpha
    np.testing.assert_allclose(a[2], b[2], rtol=1e-4, atol=1e-4)  # depth


@st.composite
def any_gaussians(draw, n=K):
    """Anything finite: behind the camera, on it, zero scales or quaternions."""
    means = draw(f32((n, 3), -3.0, 3.0))
    scales = draw(f32((n, 3), 0.0, 2.0))
    quats = draw(f32((n, 4), -1.0, 1.0))
    if draw(st.booleans()):
        means[0] = EYE  # at the camera centre
        quats[1] = 0.0
        scales[2] = 0.0
    return Gaussians(jnp.asarray(means), jnp.asarray(quats), jnp.asarray(scales),
                     jnp.asarray(draw(f32((n,), 0.0, 1.0))), jnp.asarray(draw(f32((n, 3), 0.0, 1.0))))


@SETTINGS
@given(g=any_gaussians(), bg=f32((3,), 0.0, 1.0))
def test_alpha_rgb_and_depth_stay_in_range(g, bg):
    rgb, alpha, depth = (np.asarray(x) for x in render(g, CAM, jnp.asarray(bg)))
    assert np.all(np.isfinite(rgb)) and np.all(np.isfinite(alpha)) and np.all(np.isfinite(depth))
    assert alpha.min() >= 0.0 and alpha.max() <= 1.0
    # Colours and background in [0, 1]: so is every composited pixel.
    assert rgb.min() >= -1e-6 and rgb.max() <= 1.0 + 1e-6
    assert depth.min() >= 0.0
    np.testing.assert_allclose(rgb[alpha == 0], np.broadcast_to(bg, rgb.shape)[alpha == 0], atol=0)


# ---------------------------------------------------------------- planner

CFG = PlannerConfig(capacity=256, batch_size=8, frontier_size=32, history_length=16, shortcut_attempts=10,
                    shortcut_points=16)
plan_jit = jax.jit(plan, static_argnums=0)
PROBLEM, Q_GOAL = ball_problem()
BETAS = dict(b1=0.9, b2=0.9)


def params_strategy():
    u = lambda lo, hi: st.floats(lo, hi, allow_nan=False)  # noqa: E731
    return st.builds(
        PlannerParams,
        step_size=u(0.01, 0.2),
        alpha=u(0.005, 0.2),
        explore_ratio=u(0.0, 1.0),
        frontier_ratio=u(0.0, 1.0),
        kappa=u(0.5, 0.99),
        rho=u(0.1, 1.5),
        beta1=u(0.5, 0.99),
        beta2=u(0.5, 0.999),
        rewire_radius=u(0.0, 0.5),
        edge_resolution=u(0.005, 0.05),
        max_iterations=st.integers(1, 15),
    )


def run(params, seed):
    return jax.tree.map(np.asarray, plan_jit(CFG, params, PROBLEM, jax.random.key(seed)))


@SETTINGS
@given(params=params_strategy(), seed=st.integers(0, 2**31 - 1))
def test_tree_invariants_under_random_settings(params, seed):
    r = run(params, seed)
    t = r.tree
    n = int(t.count)
    assert 1 <= n <= CFG.capacity
    assert t.parent[0] == -1 and t.kind[0] == ROOT
    assert np.all(np.isin(t.kind[1:n], [EXPLORE, EXPLOIT, HINT]))
    assert np.all(t.parent[n:] == -1) and np.all(np.isinf(t.loss[n:]))  # padding
    parent = t.parent[1:n]
    assert np.all((parent >= 0) & (parent < n) & (parent != np.arange(1, n)))
    for i in range(n):  # every node reaches the root: no cycles
        j, steps = i, 0
        while j != 0:
            j, steps = t.parent[j], steps + 1
            assert steps <= n
    edge = np.linalg.norm(t.q[1:n] - t.q[parent], axis=1)
    np.testing.assert_allclose(t.cost[1:n], t.cost[parent] + edge, rtol=1e-5, atol=1e-4)
    assert np.all((t.q[:n] >= PROBLEM.lower) & (t.q[:n] <= PROBLEM.upper))
    assert np.all(np.asarray(jax.vmap(PROBLEM.validity.node_free)(t.q[:n])))
    loss, grad = jax.vmap(PROBLEM.objective.value_and_grad)(jnp.asarray(t.q[:n]))
    np.testing.assert_allclose(t.loss[:n], loss, rtol=1e-5, atol=1e-7)  # each node's cached loss
    np.testing.assert_allclose(t.grad[:n], grad, rtol=1e-5, atol=1e-7)
    # The result: the best node, a path from the start to it.
    assert r.final_loss == t.loss[:n].min()
    np.testing.assert_array_equal(r.final_q, t.q[int(r.best_node)])
    path = r.path[: int(r.path_points)]
    np.testing.assert_array_equal(path[0], t.q[0])
    np.testing.assert_allclose(path[-1], r.final_q, atol=1e-6)
    assert int(r.iterations) <= int(params.max_iterations)
    assert np.all(np.diff(r.history.best_loss[: int(r.iterations)]) <= 0)  # the best loss never rises


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), alpha=st.floats(0.01, 0.1), b1=st.floats(0.5, 0.99),
       b2=st.floats(0.5, 0.999), explore=st.floats(0.0, 0.5))
def test_inherited_adam_state_equals_optax_on_every_branch(seed, alpha, b1, b2, explore):
    """Every exploit node is one ``optax.adam`` step from the node it was
    expanded from (its ``origin``), taken with the origin's cached gradient
    and optimizer state; explored nodes start from optax's initial state. By
    induction every branch of the tree is an optax Adam trajectory."""
    params = PlannerParams(alpha=alpha, beta1=b1, beta2=b2, explore_ratio=explore, max_iterations=12)
    r = run(params, seed)
    t = r.tree
    n = int(t.count)
    opt = optax.adam(learning_rate=alpha, b1=b1, b2=b2, eps=1e-8)
    s = t.opt_state
    exploit = np.flatnonzero(t.kind[:n] == EXPLOIT)
    explore_nodes = np.flatnonzero(t.kind[:n] == EXPLORE)
    assert len(exploit) > 0
    init = opt.init(jnp.zeros(t.q.shape[1]))

    def one_step(mu, nu, count, g, q):
        state = (init[0]._replace(count=count, mu=mu, nu=nu), *init[1:])
        updates, new = opt.update(g, state, q)
        return optax.apply_updates(q, updates), new[0]

    o = t.origin[exploit]
    q_ref, st_ref = jax.vmap(one_step)(s.mu[o], s.nu[o], s.count[o], t.grad[o], t.q[o])
    np.testing.assert_allclose(t.q[exploit], q_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(s.mu[exploit], st_ref.mu, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s.nu[exploit], st_ref.nu, rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(s.count[exploit], st_ref.count)
    for leaf in (s.mu, s.nu):
        np.testing.assert_array_equal(leaf[explore_nodes], 0.0)
    np.testing.assert_array_equal(s.count[explore_nodes], 0)
