"""The fitter, held-out evaluation, checkpoints and the planning property.

One short fit (UR5e, 400 Gaussians, 48^2, 150 steps) is shared by the tests
of this module; everything runs on the CPU.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.render import checkpoint as ckpt
from vrrt_jax.render import fit as F
from vrrt_jax.render import fit_setup
from vrrt_jax.render import gaussians as G
from vrrt_jax.render import mesh_init as MI
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.rasterize import RasterConfig, rasterize
from vrrt_jax.robots import get_robot

SIZE = 48
RASTER = RasterConfig(tile_size=16, max_gaussians_per_tile=256)
CONFIG = F.FitConfig(
    n_gaussians=400,
    n_poses=16,
    views_per_pose=6,
    image_size=SIZE,
    steps=150,
    batch_size=4,
    lrs=F.LearningRates(),
    prune_every=50,
    zoom=None,  # one pixel scale: the model is used at 48-64 px here
    antialiased=False,  # (the antialiased init is already close to what 150 steps reach at 48^2)
    raster=RASTER,
    seed=0,
)


@pytest.fixture(scope="module")
def fitted():
    robot = get_robot("ur5e")
    kin = make_kinematics(robot)
    data = F.make_dataset(robot, CONFIG)
    init = MI.init_from_meshes(
        robot,
        CONFIG.n_gaussians,
        np.random.default_rng((CONFIG.seed, 0)),
        sh_degree=CONFIG.sh_degree,
        antialiased=CONFIG.antialiased,
    )
    rg, history = F.fit(robot, CONFIG, progress=False, data=data, init=init, kin=kin, log_every=25)
    cams = F.heldout_cameras(robot, 2, SIZE)
    qs = F.heldout_poses(robot, 3)
    ev0 = F.evaluate(init, robot, qs=qs, cameras=cams, size=SIZE, kin=kin, raster=RASTER)
    ev1 = F.evaluate(rg, robot, qs=qs, cameras=cams, size=SIZE, kin=kin, raster=RASTER)
    return dict(robot=robot, kin=kin, data=data, init=init, rg=rg, history=history, ev0=ev0, ev1=ev1, qs=qs)


# ---------------------------------------------------------------------------
# Pieces.


def test_ssim_basics():
    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.random((32, 32, 3)), jnp.float32)
    np.testing.assert_allclose(float(F.ssim(a, a)), 1.0, atol=1e-5)
    b = jnp.clip(a + 0.1 * jnp.asarray(rng.normal(size=a.shape), jnp.float32), 0, 1)
    c = jnp.clip(a + 0.3 * jnp.asarray(rng.normal(size=a.shape), jnp.float32), 0, 1)
    assert 1.0 > float(F.ssim(a, b)) > float(F.ssim(a, c)) > 0.0
    np.testing.assert_allclose(float(F.ssim(a, b)), float(F.ssim(b, a)), rtol=1e-5)
    # Constant images: SSIM is the luminance term alone.
    x, y = 0.3, 0.6
    c1 = 0.01**2
    got = F.ssim(jnp.full((16, 16, 3), x), jnp.full((16, 16, 3), y))
    np.testing.assert_allclose(float(got), (2 * x * y + c1) / (x * x + y * y + c1), rtol=1e-4)
    g = jax.grad(lambda u: F.ssim(u, b))(a)
    assert np.all(np.isfinite(np.asarray(g)))


def test_sphere_cameras_look_at_the_target():
    robot = get_robot("panda")
    cams = F.sphere_cameras(robot, 20, np.random.default_rng(0), 32, elevation_deg=(-10.0, 50.0))
    target = np.asarray(robot.camera_target)
    dist = np.linalg.norm(np.asarray(robot.camera_eye) - target)
    for c in cams:
        eye = np.asarray(c.position_world)
        np.testing.assert_allclose(np.linalg.norm(eye - target), dist, rtol=1e-5)
        el = np.degrees(np.arcsin((eye - target)[2] / dist))
        assert -10.0 - 1e-3 <= el <= 50.0 + 1e-3
        # The target projects to the image centre.
        p = np.asarray(c.T_cam_world)[:3, :3] @ target + np.asarray(c.T_cam_world)[:3, 3]
        np.testing.assert_allclose(p[:2] / p[2], 0.0, atol=1e-5)
    with pytest.raises(ValueError):
        F.sphere_cameras(robot, 2, np.random.default_rng(0), 32, elevation_deg=(-90.0, 10.0))
    # Zoom augmentation: focal lengths x1..x4; zoomed views aim toward the given points.
    aim = np.array([[0.5, 0.5, 0.5]])
    zoom = F.sphere_cameras(robot, 50, np.random.default_rng(1), 32, zoom=(1.0, 4.0), aim_points=aim)
    z = np.array([float(c.fy) for c in zoom]) / float(robot.camera(32).fy)
    assert z.min() >= 1.0 - 1e-5 and z.max() <= 4.0 + 1e-5 and z.std() > 0.5
    for c, zi in zip(zoom, z):
        look = target + (1 - 1 / zi) * (aim[0] - target)
        p = np.asarray(c.T_cam_world)[:3, :3] @ look + np.asarray(c.T_cam_world)[:3, 3]
        np.testing.assert_allclose(p[:2] / p[2], 0.0, atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(np.asarray(c.position_world) - look), dist, rtol=1e-4)


def test_mujoco_headlight_follows_the_camera():
    """Body-frame view-dependent colour is exact only for a light that moves
    with the camera (DESIGN: headlight only)."""
    robot = get_robot("ur5e")
    cams = F.sphere_cameras(robot, 2, np.random.default_rng(0), 16)
    with MujocoRenderer(robot, width=16, height=16) as r:
        for cam in cams:
            r.render(robot.q_start, cam)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                assert fit_setup.check_headlight(r, cam)


def test_reseed_keeps_n_and_moves_faint_gaussians_to_the_surface():
    robot = get_robot("fetch")
    rg = MI.init_from_meshes(robot, 64, 0)
    pool = MI.init_from_meshes(robot, 128, 1)
    faint = np.zeros(64, bool)
    faint[::4] = True
    logits = jnp.where(jnp.asarray(faint), -10.0, rg.opacity_logits)
    cfg = dataclasses.replace(CONFIG, prune_opacity=0.01)
    opt = F.make_optimizer(cfg.lrs, 10, rg.sh_degree)
    # Copies: ``reseed`` donates its state.
    params = jax.tree.map(jnp.array, {**rg.params(), "opacity_logits": logits})
    grads = jax.tree.map(jnp.ones_like, params)
    _, opt_state = opt.update(grads, opt.init(params), params)  # non-zero moments
    state = F.TrainState(params, jnp.array(rg.body), opt_state)
    state, n = F.reseed(state, jax.random.PRNGKey(0), pool, config=cfg)
    assert int(n) == faint.sum()
    new = np.asarray(state.params["means"])
    assert new.shape == (64, 3)
    pool_means = np.asarray(pool.means)
    for i in np.nonzero(faint)[0]:  # re-seeded rows are pool samples with their body
        j = np.argmin(np.linalg.norm(pool_means - new[i], axis=-1))
        np.testing.assert_allclose(new[i], pool_means[j], atol=1e-7)
        assert int(state.body[i]) == int(pool.body[j])
    np.testing.assert_array_equal(new[~faint], np.asarray(rg.means)[~faint])
    for moments in (state.opt_state[0].mu, state.opt_state[0].nu):
        for k in G.PARAM_NAMES:
            m = np.asarray(moments[k])
            assert np.all(m[faint] == 0) and np.all(m[~faint] != 0)


# ---------------------------------------------------------------------------
# The fit.


def test_fit_raises_heldout_psnr(fitted):
    ev0, ev1, h = fitted["ev0"], fitted["ev1"], fitted["history"]
    print(f"held-out PSNR at {SIZE}^2: init {ev0['psnr']:.2f} dB -> fitted {ev1['psnr']:.2f} dB")
    assert ev1["per_view"].shape == (3, 2)
    assert ev1["psnr"] > ev0["psnr"] + 3.0
    assert np.all(ev1["per_view"] > ev0["per_view"])
    assert h["loss"][-1] < 0.8 * h["loss"][0]
    assert np.all(np.isfinite(h["loss"]))
    G.validate(fitted["rg"])
    assert fitted["rg"].num_gaussians == CONFIG.n_gaussians


def test_heldout_data_are_disjoint_from_training(fitted):
    train_q = np.asarray(fitted["data"].qs)
    assert np.min(np.linalg.norm(train_q[:, None] - fitted["qs"][None], axis=-1)) > 1e-3
    train_eyes = np.asarray(jax.vmap(lambda c: c.position_world)(fitted["data"].cameras))
    for c in F.heldout_cameras(fitted["robot"], 2, SIZE):
        assert np.min(np.linalg.norm(train_eyes - np.asarray(c.position_world), axis=-1)) > 1e-3


def test_dataset_matches_mujoco(fitted):
    robot, data = fitted["robot"], fitted["data"]
    assert data.rgb.dtype == jnp.uint8 and data.rgb.shape == (CONFIG.n_poses * CONFIG.views_per_pose, SIZE, SIZE, 3)
    m = 7
    cam = jax.tree.map(lambda x: x[m], data.cameras)
    assert CONFIG.supersample == 4  # the default: edges as a camera sees them
    with MujocoRenderer(robot, width=SIZE, height=SIZE, supersample=CONFIG.supersample) as r:
        f = r.render(np.asarray(data.qs[int(data.pose_index[m])], np.float64), cam)
    np.testing.assert_allclose(np.asarray(data.rgb[m]) / 255.0, f.rgb, atol=1 / 255 + 1e-6)
    np.testing.assert_allclose(np.asarray(data.mask[m]) / 255.0, f.coverage, atol=0.5 / 255 + 1e-6)
    assert np.any((np.asarray(data.mask[m]) > 0) & (np.asarray(data.mask[m]) < 255))  # soft edges


# ---------------------------------------------------------------------------
# Checkpoints.


def test_checkpoint_round_trip_is_exact(fitted, tmp_path):
    rg, robot = fitted["rg"], fitted["robot"]
    path = tmp_path / "ur5e.npz"
    meta = F.fit_meta(CONFIG, fitted["ev1"], fitted["history"])
    ckpt.save(path, rg, meta, robot=robot)
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp")]
    back, info = ckpt.load(path, robot)
    for k in ckpt.ARRAY_KEYS:
        a, b = np.asarray(getattr(rg, k)), np.asarray(getattr(back, k))
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    static = lambda g: (g.robot_name, g.sh_degree, g.view_dir, g.antialiased)  # noqa: E731
    assert static(back) == static(rg)
    flipped = rg.replace(antialiased=not rg.antialiased, sh_degree=rg.sh_degree)
    ckpt.save(tmp_path / "aa.npz", flipped, robot=robot)
    assert ckpt.load(tmp_path / "aa.npz", robot)[0].antialiased == flipped.antialiased
    assert info["format"] == ckpt.FORMAT and info["version"] == ckpt.VERSION
    assert info["robot"] == "ur5e" and info["robot_source"] == robot.source
    assert info["n_gaussians"] == CONFIG.n_gaussians and info["heldout_psnr"] == fitted["ev1"]["psnr"]
    assert info["fit"]["image_size"] == SIZE and "vrrt_jax_version" in info
    assert info["heldout"]["size"] == SIZE and info["train_s"] > 0
    assert ckpt.load(path, "ur5e")[0].num_gaussians == CONFIG.n_gaussians


def _rewrite(path, out, *, meta_update=None, drop=None, arrays_update=None):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"][()]))
    meta.update(meta_update or {})
    arrays["meta"] = np.asarray(json.dumps(meta))
    arrays.update(arrays_update or {})
    for k in drop or ():
        arrays.pop(k)
    with open(out, "wb") as f:
        np.savez(f, **arrays)
    return out


def test_checkpoint_errors(tmp_path):
    robot = get_robot("ur5e")
    rg = MI.init_from_meshes(robot, 50, 0)
    good = ckpt.save(tmp_path / "good.npz", rg, {"note": "x"}, robot=robot)

    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip file")
    with pytest.raises(ckpt.CheckpointError, match="not a .* checkpoint or corrupt"):
        ckpt.load(junk)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(open(good, "rb").read()[:300])
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load(truncated)
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.zeros(3))
    with pytest.raises(ckpt.CheckpointError, match="no metadata"):
        ckpt.load(plain)
    with pytest.raises(ckpt.CheckpointError, match="no such"):
        ckpt.load(tmp_path / "missing.npz")
    with pytest.raises(ckpt.CheckpointError, match="format"):
        ckpt.load(_rewrite(good, tmp_path / "fmt.npz", meta_update={"format": "something.else"}))
    with pytest.raises(ckpt.CheckpointError, match="version 99"):
        ckpt.load(_rewrite(good, tmp_path / "ver.npz", meta_update={"version": 99}))
    with pytest.raises(ckpt.CheckpointError, match="for robot 'ur5e', not 'panda'"):
        ckpt.load(good, get_robot("panda"))
    with pytest.raises(ckpt.CheckpointError, match="not 'fetch'"):
        ckpt.load(good, "fetch")
    with pytest.raises(ckpt.CheckpointError, match="missing sh"):
        ckpt.load(_rewrite(good, tmp_path / "nosh.npz", drop=["sh"]))
    bad = np.asarray(rg.means).copy()
    bad[3, 1] = np.nan
    with pytest.raises(ckpt.CheckpointError, match="means contains NaN"):
        ckpt.load(_rewrite(good, tmp_path / "nan.npz", arrays_update={"means": bad}))
    with pytest.raises(ckpt.CheckpointError, match="shape"):
        ckpt.load(_rewrite(good, tmp_path / "shape.npz", arrays_update={"sh": np.zeros((50, 2, 3), np.float32)}))
    with pytest.raises(ckpt.CheckpointError, match="body ids"):
        ckpt.load(_rewrite(good, tmp_path / "body.npz", arrays_update={"body": np.full(50, 99, np.int32)}), robot)
    with pytest.raises(ckpt.CheckpointError, match="NaN"):
        ckpt.save(tmp_path / "x.npz", rg.replace(sh=rg.sh.at[0, 0, 0].set(jnp.inf)))
    assert issubclass(ckpt.CheckpointError, ValueError)
    # A failed save leaves the previous file intact.
    before = open(good, "rb").read()
    with pytest.raises(ckpt.CheckpointError):
        ckpt.save(good, rg.replace(means=rg.means.at[0, 0].set(jnp.nan)))
    assert open(good, "rb").read() == before


# ---------------------------------------------------------------------------
# The planning property: gradient descent on the image loss moves toward a
# goal rendered by MuJoCo.


def test_adam_on_image_loss_approaches_a_mujoco_goal(fitted):
    """From 0.1 rad per joint (random signs) off a goal that MuJoCo rendered
    with the default camera at 64^2, 40 Adam steps (step 0.005, the paper's
    betas of 0.9) on the image loss of the quickly fitted model reduce the
    mean joint error. (Measured over 8 trials per robot with this module's
    fit settings: UR5e, Panda and Fetch 8/8, mean error 0.1 -> 0.068, 0.064,
    0.074 rad; the wrist roll joints are nearly invisible at this size, and
    Adam's normalised steps let them drift.)"""
    robot, kin, rg = fitted["robot"], fitted["kin"], fitted["rg"]
    size = 64
    cam = robot.camera(size)
    steps, lr = 40, 0.005
    opt = optax.adam(lr, b1=0.9, b2=0.9)

    @jax.jit
    def descend(q0, goal):
        def body(carry, _):
            q, s = carry
            _, g = G.image_loss_and_grad(rg, kin, q, cam, goal, jnp.ones(3), RASTER)
            u, s = opt.update(g, s, q)
            return (jnp.clip(q + u, robot.lower, robot.upper), s), None

        (q, _), _ = jax.lax.scan(body, (q0, opt.init(q0)), None, length=steps)
        return q

    rng = np.random.default_rng(2024)
    errors = []
    with MujocoRenderer(robot, width=size, height=size) as r:
        for _ in range(3):
            q_goal = F.heldout_poses(robot, 1, seed=int(rng.integers(1 << 30)))[0]
            goal = jnp.asarray(r.render(q_goal, cam).rgb)
            q0 = np.clip(q_goal + 0.1 * rng.choice([-1.0, 1.0], robot.dof), robot.lower, robot.upper)
            q = np.asarray(descend(jnp.asarray(q0, jnp.float32), goal))
            errors.append((np.abs(q0 - q_goal).mean(), np.abs(q - q_goal).mean()))
    print("mean |q - q_goal| before -> after:", [f"{a:.3f} -> {b:.3f}" for a, b in errors])
    improved = sum(b < a for a, b in errors)
    assert improved >= 2
    assert np.mean([b for _, b in errors]) < np.mean([a for a, _ in errors])


def test_training_raster_keeps_every_hit_of_zoomed_views():
    """The Fetch's zoomed training views (focal x1-5, 96^2) lose hits under the old fixed settings
    (16-px tiles, 512 per tile, 8 per Gaussian) and none under ``fit_raster``; a config keeps the
    rasterizer unresolved, so a replaced image size sizes it again."""
    from vrrt_jax.kinematics import forward_kinematics, forward_kinematics_numpy
    from vrrt_jax.models import load_shipped

    robot = get_robot("fetch")
    rg, kin = load_shipped(robot), make_kinematics(robot)
    rng = np.random.default_rng(3)
    drawn = np.unique([m.body for m in MI.visual_meshes(robot)])
    old = RasterConfig(max_gaussians_per_tile=512, active_tile_fraction=1.0)
    new = fit_setup.fit_raster(96)
    overflow = {name: jax.jit(lambda q, cam, raster=raster: rasterize(
        G.pose(rg, forward_kinematics(kin, q), cam, raster), cam, jnp.ones(3), raster).overflow)
        for name, raster in (("old", old), ("new", new))}
    dropped = {"old": 0, "new": 0}
    for q in robot.random_q(rng, 4):
        aim = forward_kinematics_numpy(robot, q).pos[drawn]
        for cam in fit_setup.sphere_cameras(robot, 4, rng, 96, zoom=(1.0, 5.0), aim_points=aim):
            for name in dropped:
                dropped[name] += int(overflow[name](jnp.asarray(q, jnp.float32), cam))
    assert dropped["old"] > 0 and dropped["new"] == 0, dropped
    config = dataclasses.replace(F.FitConfig(), image_size=192)
    assert config.raster is None and config.train_raster == fit_setup.fit_raster(192)
    assert config.to_json()["raster"]["tile_size"] == 8 and F.FitConfig(image_size=96).train_raster.tile_size == 4
