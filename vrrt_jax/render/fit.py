"""Fit robot Gaussians to MuJoCo renders (3DGS-style, with optax).

Training data are rendered once, up front, on the host
(``render.fit_setup.make_dataset``): ``n_poses`` random configurations, each
seen by ``views_per_pose`` cameras on a sphere around the robot's default
camera target (Dr.Robot uses 12 views per pose). Images are kept as uint8
(memory), with MuJoCo's robot mask, so every training sample can be
composited over a random background colour (which makes opacity observable
even for a white robot on white). A jitted step renders ``batch_size`` views
(vmap over views: FK, posing, rasterization), takes the loss
``(1 - lambda) L1 + lambda (1 - SSIM)`` (lambda = 0.2, plus an optional
``mask_weight * L1(alpha, mask)``), and applies Adam with per-parameter
learning rates (3DGS's: small for means, with an exponential decay, larger for
scales, opacity and colour). Low-opacity (and oversized) Gaussians are
periodically re-seeded at fresh points on the meshes, keeping N static.

``evaluate`` measures PSNR against MuJoCo on poses and cameras drawn from
random streams disjoint from the fit's (white background, any size; the
shipping criterion is 480^2).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from vrrt_jax.camera import Camera
from vrrt_jax.kinematics import Kinematics, forward_kinematics, make_kinematics
from vrrt_jax.metrics import psnr_from_mse, traced_psnr_from_mse
from vrrt_jax.render import gaussians as G
from vrrt_jax.render import mesh_init
from vrrt_jax.render.gaussians import RobotGaussians
from vrrt_jax.render.fit_setup import (
    STREAM_EVAL_CAMERAS,
    STREAM_EVAL_POSES,
    STREAM_INIT,
    STREAM_POOL,
    FitConfig,
    FitData,
    LearningRates,
    fit_raster,
    make_dataset,
    sphere_cameras,
    stack_cameras,
)
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.rasterize import RasterConfig, rasterize
from vrrt_jax.robots import Robot


# ---------------------------------------------------------------------------
# Image metrics.


def _gaussian_window_matrix(n: int, size: int = 11, sigma: float = 1.5) -> np.ndarray:
    """[n - size + 1, n] matrix applying a normalised 1D Gaussian ('valid')."""
    size = min(size, n)
    x = np.arange(size) - (size - 1) / 2.0
    w = np.exp(-0.5 * (x / sigma) ** 2)
    w /= w.sum()
    out = np.zeros((n - size + 1, n), dtype=np.float32)
    for i in range(n - size + 1):
        out[i, i : i + size] = w
    return out


def ssim(a: jax.Array, b: jax.Array, *, window: int = 11, sigma: float = 1.5) -> jax.Array:
    """Mean SSIM of images ``a``, ``b`` [H, W, C] in [0, 1] (Gaussian window,
    'valid' filtering, C1 = 0.01^2, C2 = 0.03^2, as in 3DGS / Wang et al.).

    The filters are matrix products at full float32 precision: the variances
    are differences of nearly equal filtered moments, and the TF32 products
    that GPUs use by default made them noise of the size of C2 (a GPU fit
    diverged: ``benchmarks/BENCHMARKS.md``, section 12)."""
    H, W = a.shape[0], a.shape[1]
    Kh = jnp.asarray(_gaussian_window_matrix(H, window, sigma))
    Kw = jnp.asarray(_gaussian_window_matrix(W, window, sigma))

    def filt(x):
        return jnp.einsum("ih,hwc,jw->ijc", Kh, x, Kw, precision=jax.lax.Precision.HIGHEST)

    mu_a, mu_b = filt(a), filt(b)
    s_aa = filt(a * a) - mu_a * mu_a
    s_bb = filt(b * b) - mu_b * mu_b
    s_ab = filt(a * b) - mu_a * mu_b
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mu_a * mu_b + c1) * (2 * s_ab + c2)
    den = (mu_a * mu_a + mu_b * mu_b + c1) * (s_aa + s_bb + c2)
    return jnp.mean(num / den)


def psnr(a, b) -> jax.Array:
    """PSNR in dB of images in [0, 1] (traced; capped at ``metrics.PSNR_CAP``)."""
    mse = jnp.mean(jnp.square(jnp.asarray(a, jnp.float32) - jnp.asarray(b, jnp.float32)))
    return traced_psnr_from_mse(mse)


# ---------------------------------------------------------------------------
# Optimiser and training step.


class ScaleByLearningRatesState(NamedTuple):
    count: jax.Array  # [] int32 steps taken


def scale_by_learning_rates(lrs: dict[str, Any]) -> optax.GradientTransformation:
    """Multiply each leaf of a dict of updates by ``-lr``: ``lrs[key]`` is a
    float, an array broadcasting against the leaf, or a schedule ``step -> lr``."""

    def init(params):
        del params
        return ScaleByLearningRatesState(count=jnp.zeros([], jnp.int32))

    def update(updates, state, params=None):
        del params
        out = {}
        for k, u in updates.items():
            lr = lrs[k](state.count) if callable(lrs[k]) else jnp.asarray(lrs[k], u.dtype)
            out[k] = -lr * u
        return out, ScaleByLearningRatesState(count=optax.safe_increment(state.count))

    return optax.GradientTransformation(init, update)


def make_optimizer(lrs: LearningRates, steps: int, sh_degree: int) -> optax.GradientTransformation:
    """Adam (3DGS's eps = 1e-15) with a learning rate per parameter group.

    Adam is per element, so one ``scale_by_adam`` followed by per-leaf step
    sizes is Adam with per-parameter learning rates; the means decay
    exponentially from ``lrs.means`` to ``lrs.means_final`` over ``steps``;
    SH degree 0 uses ``sh_dc``, higher degrees ``sh_rest``.
    """
    means_lr = optax.exponential_decay(
        lrs.means, transition_steps=max(int(steps), 1), decay_rate=lrs.means_final / lrs.means
    )
    k = G.num_sh_bases(sh_degree)
    sh_lr = np.asarray([lrs.sh_dc] + [lrs.sh_rest] * (k - 1), np.float32)[:, None]  # [K, 1]
    return optax.chain(
        optax.scale_by_adam(eps=1e-15),
        scale_by_learning_rates(
            dict(
                means=means_lr,
                quats=lrs.quats,
                log_scales=lrs.log_scales,
                opacity_logits=lrs.opacity_logits,
                sh=sh_lr,
            )
        ),
    )


class TrainState(NamedTuple):
    """params: dict of trainable arrays. body: [N] int32. opt_state: optax state."""

    params: dict
    body: jax.Array
    opt_state: Any


def _view_loss(rg, kin, q, cam, rgb_u8, mask, bg, config: FitConfig):
    raster = config.train_raster
    out = rasterize(G.pose(rg, forward_kinematics(kin, q), cam, raster), cam, bg, raster)
    # The render on white (MuJoCo's) moved onto ``bg``: a pixel the robot covers by a fraction ``a`` is
    # ``a * robot + (1 - a) * white``, so ``(1 - a) * (bg - white)`` makes it ``a * robot + (1 - a) * bg``.
    coverage = mask.astype(jnp.float32) / 255.0
    target = rgb_u8.astype(jnp.float32) / 255.0 + (1.0 - coverage[..., None]) * (bg - 1.0)
    l1 = jnp.mean(jnp.abs(out.rgb - target))
    loss = (1.0 - config.ssim_weight) * l1
    if config.ssim_weight > 0:
        loss = loss + config.ssim_weight * (1.0 - ssim(out.rgb, target))
    if config.mask_weight > 0:
        loss = loss + config.mask_weight * jnp.mean(jnp.abs(out.alpha - coverage))
    mse = jnp.mean(jnp.square(out.rgb - target))
    return loss, (mse, out.overflow)


def _assemble(params: dict, body: jax.Array, meta: tuple) -> RobotGaussians:
    robot_name, sh_degree, view_dir, antialiased = meta
    return RobotGaussians(
        body=body, **params, robot_name=robot_name, sh_degree=sh_degree, view_dir=view_dir, antialiased=antialiased
    )


def _meta(rg: RobotGaussians) -> tuple:
    return (rg.robot_name, rg.sh_degree, rg.view_dir, rg.antialiased)


def _batch_loss(params, meta: tuple, body, kin, data: FitData, idx, bgs, config: FitConfig):
    rg = _assemble(params, body, meta)
    cams = jax.tree.map(lambda x: x[idx], data.cameras)
    qs = data.qs[data.pose_index[idx]]
    losses, (mses, overflow) = jax.vmap(
        lambda q, c, im, m, bg: _view_loss(rg, kin, q, c, im, m, bg, config)
    )(qs, cams, data.rgb[idx], data.mask[idx], bgs)
    return jnp.mean(losses), (jnp.mean(mses), jnp.max(overflow))


@functools.partial(jax.jit, static_argnames=("meta", "config", "optimizer"), donate_argnames=("state",))
def train_step(state: TrainState, key, kin: Kinematics, data: FitData, *, meta: tuple, config: FitConfig, optimizer):
    """One Adam step on a random batch of views. Returns (state, metrics).

    ``state`` is donated (its buffers are reused): do not use it afterwards.
    """
    k_idx, k_bg = jax.random.split(key)
    m = data.rgb.shape[0]
    idx = jax.random.randint(k_idx, (config.batch_size,), 0, m)  # with replacement: O(B)
    if config.random_background:
        bgs = jax.random.uniform(k_bg, (config.batch_size, 3))
    else:
        bgs = jnp.ones((config.batch_size, 3))
    (loss, (mse, overflow)), grads = jax.value_and_grad(_batch_loss, has_aux=True)(
        state.params, meta, state.body, kin, data, idx, bgs, config
    )
    # NaN-safe: a non-finite gradient row is zeroed rather than poisoning Adam.
    grads = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grads)
    updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = dict(loss=loss, psnr=traced_psnr_from_mse(mse), overflow=overflow)
    return TrainState(params, state.body, opt_state), metrics


def _reset_rows(tree, mask):
    """Zero rows ``mask`` [N] of every array leaf with leading dimension N."""
    n = mask.shape[0]

    def f(x):
        if hasattr(x, "ndim") and x.ndim >= 1 and x.shape[0] == n:
            return jnp.where(mask.reshape((n,) + (1,) * (x.ndim - 1)), jnp.zeros_like(x), x)
        return x

    return jax.tree.map(f, tree)


@functools.partial(jax.jit, static_argnames=("config",), donate_argnames=("state",))
def reseed(state: TrainState, key, pool: RobotGaussians, *, config: FitConfig):
    """Re-seed low-opacity or oversized Gaussians at random pool samples.

    Keeps N; the re-seeded rows get the pool's initial parameters, body and
    zeroed Adam moments. Returns (state, number re-seeded). ``state`` is
    donated (its buffers are reused): do not use it afterwards.
    """
    p = state.params
    opacity = jax.nn.sigmoid(p["opacity_logits"])
    too_big = jnp.max(p["log_scales"], axis=-1) > math.log(config.prune_max_scale)
    bad = (opacity < config.prune_opacity) | too_big | ~jnp.all(jnp.isfinite(p["means"]), axis=-1)
    n = bad.shape[0]
    pick = jax.random.randint(key, (n,), 0, pool.means.shape[0])
    fresh = jax.tree.map(lambda x: x[pick], pool.params())

    def mix(old, new):
        return jnp.where(bad.reshape((n,) + (1,) * (old.ndim - 1)), new, old)

    params = jax.tree.map(mix, p, fresh)
    body = jnp.where(bad, pool.body[pick], state.body)
    opt_state = _reset_rows(state.opt_state, bad)
    return TrainState(params, body, opt_state), jnp.sum(bad)


# ---------------------------------------------------------------------------
# The fit.


def fit(
    robot: Robot,
    config: FitConfig = FitConfig(),
    progress: bool = True,
    *,
    data: FitData | None = None,
    init: RobotGaussians | None = None,
    kin: Kinematics | None = None,
    log_every: int = 10,
    time_budget_s: float | None = None,
) -> tuple[RobotGaussians, dict]:
    """Fit Gaussians for ``robot`` to MuJoCo renders.

    Args:
      robot: the robot.
      config: settings (see ``FitConfig``).
      progress: show tqdm bars (rendering and steps, with the loss).
      data: training data (default: ``make_dataset(robot, config)``).
      init: initial Gaussians (default: ``init_from_meshes`` with the config).
      kin: kinematics (default: ``make_kinematics(robot)``).
      log_every: history and progress-bar interval, in steps.
      time_budget_s: stop early once the optimisation loop has run this long
        (seconds, measured from the first step); ``history["steps_done"]``
        says how many steps ran.

    Returns:
      (fitted ``RobotGaussians``, history dict of lists: ``step``, ``loss``,
      ``psnr`` (training batch, random backgrounds), ``overflow``,
      ``reseeded``, and floats ``render_s``, ``train_s``).
    """
    t0 = time.perf_counter()
    kin = make_kinematics(robot) if kin is None else kin
    data = make_dataset(robot, config, progress=progress) if data is None else data
    render_s = time.perf_counter() - t0
    init_kw = dict(sh_degree=config.sh_degree, view_dir=config.view_dir, antialiased=config.antialiased, config=config.init)
    if init is None:
        init = mesh_init.init_from_meshes(robot, config.n_gaussians, np.random.default_rng((config.seed, STREAM_INIT)), **init_kw)
    G.validate(init)
    pool = None
    if config.prune_every > 0:
        rng_pool = np.random.default_rng((config.seed, STREAM_POOL))
        draws = [
            mesh_init.init_from_meshes(robot, init.num_gaussians, rng_pool, **init_kw) for _ in range(max(config.pool_factor, 1))
        ]
        pool = jax.tree.map(lambda *x: jnp.concatenate(x), *draws)

    optimizer = make_optimizer(config.lrs, config.steps, init.sh_degree)
    # Fresh buffers: the step donates its state, and ``init`` must stay usable.
    params = jax.tree.map(jnp.array, init.params())
    state = TrainState(params, jnp.array(init.body), optimizer.init(params))
    key = jax.random.PRNGKey(config.seed)
    history = dict(step=[], loss=[], psnr=[], overflow=[], reseeded=[], render_s=render_s)
    bar = tqdm(total=config.steps, desc=f"fit {robot.name}", dynamic_ncols=True, disable=not progress)
    t1 = time.perf_counter()
    step_kw = dict(meta=_meta(init), config=config, optimizer=optimizer)
    steps_done = 0
    for step in range(1, config.steps + 1):
        if time_budget_s is not None and step > 1 and time.perf_counter() - t1 > time_budget_s:
            break
        steps_done = step
        key, k_step, k_seed = jax.random.split(key, 3)
        state, metrics = train_step(state, k_step, kin, data, **step_kw)
        n_reseeded = 0
        if pool is not None and step % config.prune_every == 0 and step <= config.prune_until * config.steps:
            state, n = reseed(state, k_seed, pool, config=config)
            n_reseeded = int(n)
        if step % log_every == 0 or step == config.steps or step == 1:
            m = jax.device_get(metrics)
            history["step"].append(step)
            history["loss"].append(float(m["loss"]))
            history["psnr"].append(float(m["psnr"]))
            history["overflow"].append(int(m["overflow"]))
            history["reseeded"].append(n_reseeded)
            bar.set_postfix(loss=f"{float(m['loss']):.4f}", psnr=f"{float(m['psnr']):.1f}")
        bar.update(1)
    jax.block_until_ready(state.params)
    bar.close()
    history["train_s"] = time.perf_counter() - t1
    history["steps_done"] = steps_done
    rg = _assemble(state.params, state.body, _meta(init))
    return rg, history


def fit_meta(config: FitConfig, evaluation: dict | None = None, history: dict | None = None) -> dict:
    """JSON-able checkpoint metadata for a fit: its settings, the held-out
    evaluation (PSNR, size, worst view, overflow) and timings."""
    meta: dict[str, Any] = dict(fit=config.to_json())
    if evaluation is not None:
        meta["heldout"] = {k: evaluation[k] for k in ("psnr", "psnr_min", "size", "overflow", "supersample")
                           if k in evaluation}
        meta["heldout_psnr"] = float(evaluation["psnr"])
    if history is not None:
        meta["train_s"] = float(history.get("train_s", float("nan")))
        meta["render_s"] = float(history.get("render_s", float("nan")))
        if history.get("loss"):
            meta["final_loss"] = float(history["loss"][-1])
    return meta


# ---------------------------------------------------------------------------
# Held-out evaluation.


@functools.partial(jax.jit, static_argnames=("raster",))
def _render_batch(rg, kin, qs, cams, background, *, raster):
    def one(q, cam):
        out = rasterize(G.pose(rg, forward_kinematics(kin, q), cam, raster), cam, background, raster)
        return out.rgb, out.overflow

    return jax.vmap(one)(qs, cams)


def heldout_poses(robot: Robot, n: int, seed: int = 0) -> np.ndarray:
    """[n, d] configurations from a stream no fit draws from."""
    return robot.random_q(np.random.default_rng((seed, STREAM_EVAL_POSES)), n)


def heldout_cameras(robot: Robot, n: int, size: int, seed: int = 0, **kw) -> list[Camera]:
    """``n`` sphere cameras from a stream no fit draws from."""
    return sphere_cameras(robot, n, np.random.default_rng((seed, STREAM_EVAL_CAMERAS)), size, **kw)


def evaluate(
    rg: RobotGaussians,
    robot: Robot,
    n_poses: int = 8,
    cameras: Sequence[Camera] | int | None = None,
    size: int = 480,
    *,
    seed: int = 0,
    qs: np.ndarray | None = None,
    kin: Kinematics | None = None,
    raster: RasterConfig | None = None,
    batch_size: int = 4,
    progress: bool = False,
    supersample: int = 4,
) -> dict:
    """PSNR against MuJoCo on held-out poses and cameras (white background).

    Args:
      rg: fitted Gaussians.
      robot: their robot.
      n_poses: held-out random configurations (ignored if ``qs`` is given).
      cameras: cameras (resized to ``size``), a number of random held-out
        sphere cameras, or None: the default camera plus 3 random ones.
      size: images are ``size`` squared.
      seed: seed of the held-out streams (disjoint from any fit's streams).
      qs: explicit [n, d] configurations instead of random ones.
      raster: rasterizer settings; None: ``fit_raster(size)`` with twice its per-tile budget, so no
        hit is dropped (``overflow`` says if one was).
      supersample: MuJoCo's samples per pixel side (``MujocoRenderer``): 4, edges as a camera sees
        them; 1, the staircase edges of a plain render (the measure before 2026-12-24).

    Returns:
      dict(psnr=mean PSNR over all images (dB), per_view=[n_poses, n_cameras]
      PSNR, psnr_min=worst image, overflow=max dropped hits of any image,
      size=size, supersample=supersample).
    """
    kin = make_kinematics(robot) if kin is None else kin
    if raster is None:
        raster = dataclasses.replace(fit_raster(size), max_gaussians_per_tile=2048)
    qs = heldout_poses(robot, n_poses, seed) if qs is None else np.asarray(qs, dtype=float)
    if cameras is None:
        cams = [robot.camera(size)] + heldout_cameras(robot, 3, size, seed)
    elif isinstance(cameras, (int, np.integer)):
        cams = heldout_cameras(robot, int(cameras), size, seed)
    else:
        cams = [c if (c.width, c.height) == (size, size) else c.resized(size) for c in cameras]
    pairs = [(i, j) for i in range(len(qs)) for j in range(len(cams))]
    per_view = np.zeros((len(qs), len(cams)))
    overflow = 0
    white = jnp.ones(3, jnp.float32)
    bar = tqdm(total=len(pairs), desc="evaluate", dynamic_ncols=True, disable=not progress)
    with MujocoRenderer(robot, width=size, height=size, supersample=supersample) as r:
        for s in range(0, len(pairs), batch_size):
            chunk = pairs[s : s + batch_size]
            pad = chunk + [chunk[-1]] * (batch_size - len(chunk))  # one compiled shape
            q_b = jnp.asarray(np.stack([qs[i] for i, _ in pad]), jnp.float32)
            c_b = stack_cameras([cams[j] for _, j in pad])
            rgb, ov = jax.device_get(_render_batch(rg, kin, q_b, c_b, white, raster=raster))
            overflow = max(overflow, int(np.max(ov)))
            for k, (i, j) in enumerate(chunk):
                gt = r.render(qs[i], cams[j], depth=False).rgb
                mse = float(np.mean((np.clip(rgb[k], 0.0, 1.0) - gt) ** 2))
                per_view[i, j] = psnr_from_mse(mse)
                bar.update(1)
    bar.close()
    return dict(
        psnr=float(per_view.mean()),
        per_view=per_view,
        psnr_min=float(per_view.min()),
        overflow=overflow,
        size=int(size),
        supersample=int(supersample),
    )
