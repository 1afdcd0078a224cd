"""Robot Gaussians: initialisation on the meshes, posing by kinematics, rendering, loss.

Oracles are C MuJoCo: ``mj_ray`` against the visual geoms (points lie on the
surfaces), ``mj_kinematics`` body poses (posing), the offscreen renderer
(silhouettes), and finite differences (gradient w.r.t. q).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vrrt_jax.camera import look_at
from vrrt_jax.kinematics import forward_kinematics, forward_kinematics_numpy, make_kinematics
from vrrt_jax.render import gaussians as G
from vrrt_jax.render import mesh_init as MI
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.rasterize import RasterConfig, project_gaussians, quat_to_rotmat
from vrrt_jax.robots import ROBOT_NAMES, VISUAL_GROUP, get_robot

N = 300
SMALL = RasterConfig(tile_size=16, max_gaussians_per_tile=256)


@pytest.fixture(scope="module")
def kins():
    return {name: make_kinematics(get_robot(name)) for name in ROBOT_NAMES}


def _local_z(quats):
    return np.asarray(quat_to_rotmat(jnp.asarray(quats)))[..., :, 2]


def _zoomed_camera(robot, size, fovy=25.0):
    """The default camera's viewpoint with a narrower field of view (the robot fills more pixels)."""
    return look_at(robot.camera_eye, robot.camera_target, fovy_deg=fovy, width=size, height=size)


# ---------------------------------------------------------------------------
# Initialisation.


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_init_shapes_and_allocation(name):
    robot = get_robot(name)
    rg = MI.init_from_meshes(robot, N, 0, sh_degree=2)
    G.validate(rg)
    assert rg.robot_name == name and rg.num_gaussians == N
    assert rg.sh.shape == (N, 9, 3) and rg.body.dtype == jnp.int32
    model = robot.model
    drawn = [g for g in range(model.ngeom) if model.geom_group[g] == VISUAL_GROUP]
    # Every body with a visible visual geom gets Gaussians.
    assert set(np.unique(np.asarray(rg.body))) == {int(model.geom_bodyid[g]) for g in drawn if MI.geom_rgba(model, g)[3] > 0}
    # Flat along the normal.
    s = np.asarray(rg.scales)
    assert np.all(s[:, 2] < 0.2 * s[:, 0]) and np.allclose(s[:, 0], s[:, 1])
    # Deterministic in the seed.
    again = MI.init_from_meshes(robot, N, 0, sh_degree=2)
    np.testing.assert_array_equal(np.asarray(again.means), np.asarray(rg.means))


def test_allocation_by_area():
    robot = get_robot("ur5e")
    meshes = MI.visual_meshes(robot)
    areas = np.array([m.face_areas.sum() for m in meshes])
    s = MI.sample_surfaces(meshes, 20000, np.random.default_rng(0))
    counts = np.array([np.sum(s.geom == m.geom) for m in meshes])
    assert counts.sum() == 20000 and np.all(counts >= 1)
    # One each, the rest by area (largest remainder).
    np.testing.assert_allclose(counts, 1 + (20000 - len(meshes)) * areas / areas.sum(), atol=1.0)
    # Within a geom, area-weighted: the two halves of a box get half each.
    box = MI.SurfaceMesh(*MI.primitive_mesh(int(mujoco.mjtGeom.mjGEOM_BOX), np.array([0.3, 0.1, 0.1])), np.ones(4), 1, 0)
    pts = MI.sample_surfaces([box], 4000, np.random.default_rng(1)).points
    assert abs(np.mean(pts[:, 0] > 0) - 0.5) < 0.03
    assert abs(np.mean(np.abs(pts[:, 0]) > 0.299) - 2 * 0.04 / (2 * 0.04 + 4 * 0.12)) < 0.02  # end faces


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_init_points_lie_on_the_visual_surfaces(name):
    """Cast a ray from 5 mm off each Gaussian back along its normal with C MuJoCo
    (visual group only): it must hit a geom of the Gaussian's body at 5 mm."""
    robot = get_robot(name)
    model = robot.model
    rg = MI.init_from_meshes(robot, N, 1)
    data = mujoco.MjData(model)
    data.qpos[:] = robot.qpos(robot.q_start, model)
    mujoco.mj_kinematics(model, data)
    body = np.asarray(rg.body)
    R = data.xmat.reshape(-1, 3, 3)[body]
    p = np.einsum("nij,nj->ni", R, np.asarray(rg.means, np.float64)) + data.xpos[body]
    n = np.einsum("nij,nj->ni", R, _local_z(rg.quats))
    groups = np.zeros(6, np.uint8)
    groups[VISUAL_GROUP] = 1
    eps = 1e-3
    errs, same_body = [], []
    for i in range(N):
        best, hit = np.inf, False
        for sign in (1.0, -1.0):  # from either side: thin shells may lie within eps
            gid = np.array([-1], np.int32)
            d = mujoco.mj_ray(model, data, p[i] + sign * eps * n[i], -sign * n[i], groups, 1, -1, gid)
            if d >= 0 and abs(d - eps) < best:
                best, hit = abs(d - eps), gid[0] >= 0 and model.geom_bodyid[gid[0]] == body[i]
        errs.append(best)
        same_body.append(hit)
    errs = np.asarray(errs)
    # Meshes are sampled exactly, primitives on 24-gon approximations (sub-mm);
    # a few rays may meet another part of the robot within 1 mm on both sides.
    has_primitives = any(
        model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in range(model.ngeom) if model.geom_group[g] == VISUAL_GROUP
    )
    tol = 1e-3 if has_primitives else 2e-5
    assert np.mean(errs < tol) > 0.98, np.sort(errs)[-10:]
    assert np.mean(same_body) > 0.98


def test_primitive_meshes_are_exact_where_flat():
    box = MI.primitive_mesh(int(mujoco.mjtGeom.mjGEOM_BOX), np.array([0.1, 0.2, 0.3]))
    v, f, _ = box
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=-1).sum()
    np.testing.assert_allclose(area, 8 * (0.1 * 0.2 + 0.2 * 0.3 + 0.1 * 0.3), rtol=1e-9)
    for t, size, exact in (
        (mujoco.mjtGeom.mjGEOM_SPHERE, [0.1, 0, 0], 4 * np.pi * 0.01),
        (mujoco.mjtGeom.mjGEOM_CAPSULE, [0.05, 0.1, 0], 4 * np.pi * 0.0025 + 2 * np.pi * 0.05 * 0.2),
        (mujoco.mjtGeom.mjGEOM_CYLINDER, [0.05, 0.1, 0], 2 * np.pi * 0.0025 + 2 * np.pi * 0.05 * 0.2),
    ):
        v, f, nrm = MI.primitive_mesh(int(t), np.array(size, float))
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=-1).sum()
        np.testing.assert_allclose(area, exact, rtol=0.03)
        # Faces wind outward (their normal agrees with the vertex normals).
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert np.all(np.sum(fn * nrm[f].mean(axis=1), axis=-1) > 0)
    assert MI.primitive_mesh(int(mujoco.mjtGeom.mjGEOM_PLANE), np.ones(3)) is None


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_init_colours_match_materials(name):
    """Seen along their shading normal, Gaussians have their geom's colour;
    the degree-0 term is the colour under ambient light alone."""
    robot = get_robot(name)
    model = robot.model
    rg = MI.init_from_meshes(robot, N, 2, sh_degree=1)
    amb = np.asarray(model.vis.headlight.ambient)
    dc = G.SH_C0 * np.asarray(rg.sh[:, 0]) + 0.5
    body = np.asarray(rg.body)
    for i in range(N):
        geoms = [g for g in range(model.ngeom) if model.geom_group[g] == VISUAL_GROUP and model.geom_bodyid[g] == body[i]]
        cands = np.stack([MI.geom_rgba(model, g)[:3] * amb for g in geoms])
        assert np.min(np.abs(cands - dc[i]).max(axis=-1)) < 1e-5
    # MuJoCo's rule: a non-default geom rgba beats the material (Fetch's blue links).
    if name == "fetch":
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0:shoulder_lift_link")
        np.testing.assert_allclose(dc[body == g].mean(axis=0) / amb, [0.086, 0.506, 0.767], atol=2e-3)
    if name == "ur5e":  # default geom rgba: the material's colour
        assert len(np.unique(np.round(dc, 4), axis=0)) >= 3


def test_shading_harmonics_reproduce_the_headlight():
    rgba = np.array([[0.2, 0.5, 0.9, 1.0]])
    n = np.array([[0.0, 0.6, 0.8]])
    sh = jnp.asarray(MI.shading_sh(rgba, n, [0.35] * 3, [0.65] * 3, 2), jnp.float32)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d = np.where(np.sum(d * n, -1, keepdims=True) > 0, -d, d)  # lit hemisphere
    got = np.asarray(G.eval_sh(2, jnp.broadcast_to(sh, (64, 9, 3)), jnp.asarray(d, jnp.float32)))
    want = rgba[:, :3] * (0.35 + 0.65 * np.maximum(0, -(d @ n[0])))[:, None]
    np.testing.assert_allclose(got, want, atol=1e-5)


# ---------------------------------------------------------------------------
# Posing.


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_pose_matches_mujoco_body_poses(name, kins):
    robot = get_robot(name)
    rg = MI.init_from_meshes(robot, N, 3)
    cam = robot.camera(32)
    q = robot.random_q(np.random.default_rng(4))
    g = jax.jit(lambda rg, q, cam: G.pose(rg, forward_kinematics(kins[name], q), cam))(rg, jnp.asarray(q, jnp.float32), cam)
    ref = forward_kinematics_numpy(robot, q)
    body = np.asarray(rg.body)
    R = ref.rot[body]
    want_means = np.einsum("nij,nj->ni", R, np.asarray(rg.means, np.float64)) + ref.pos[body]
    np.testing.assert_allclose(np.asarray(g.means), want_means, atol=2e-5)
    want_R = R @ np.asarray(quat_to_rotmat(rg.quats), np.float64)
    np.testing.assert_allclose(np.asarray(quat_to_rotmat(g.quats)), want_R, atol=2e-5)
    np.testing.assert_allclose(np.asarray(g.scales), np.exp(np.asarray(rg.log_scales)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(g.opacities), 1 / (1 + np.exp(-np.asarray(rg.opacity_logits))), rtol=1e-6)


def test_colour_follows_the_body_frame(kins):
    """Colour depends on the view direction in the body frame: turning a body
    and the camera together leaves it unchanged; with ``view_dir="axis"``
    sliding the camera sideways does too, with ``"ray"`` it does not."""
    robot = get_robot("ur5e")
    kin = kins["ur5e"]
    q = jnp.asarray(robot.q_start, jnp.float32)
    j0 = robot.joint_names.index("shoulder_pan_joint")
    for mode in G.VIEW_DIRS:
        rg = MI.init_from_meshes(robot, 200, 5, sh_degree=2, view_dir=mode)
        rg = rg.replace(sh=rg.sh + 0.3 * jax.random.normal(jax.random.PRNGKey(0), rg.sh.shape))
        eye, target = np.array(robot.camera_eye), np.array(robot.camera_target)
        a = 0.7
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        cam = look_at(eye, target, width=32, height=32)
        cam_rot = look_at(Rz @ eye, Rz @ target, width=32, height=32)
        c0 = G.pose(rg, forward_kinematics(kin, q), cam).colors
        c1 = G.pose(rg, forward_kinematics(kin, q.at[j0].add(a)), cam_rot).colors
        arm = np.asarray(rg.body) > 1  # bodies after the (fixed) base turn with the pan joint
        np.testing.assert_allclose(np.asarray(c0)[arm], np.asarray(c1)[arm], atol=1e-5)
        side = np.array([0.0, 0.0, 0.3])
        cam_side = look_at(eye + side, target + side, width=32, height=32)
        c2 = G.pose(rg, forward_kinematics(kin, q), cam_side).colors
        diff = float(jnp.max(jnp.abs(c2 - c0)))
        assert (diff < 1e-6) if mode == "axis" else (diff > 1e-3)


def test_antialias_compensation_matches_the_rasterizer_projection(kins):
    """sqrt(det S / det(S + eps I)) with S the rasterizer's own 2D covariance
    (recovered from its conics), and ``antialiased`` scales only opacities."""
    robot = get_robot("panda")
    rg = MI.init_from_meshes(robot, 200, 0, antialiased=True)
    cfg = RasterConfig()
    cam = robot.camera(64)
    poses = forward_kinematics(kins["panda"], jnp.asarray(robot.q_start, jnp.float32))
    g = G.pose(rg, poses, cam, cfg)
    plain = G.pose(rg.replace(antialiased=False), poses, cam, cfg)
    proj = project_gaussians(plain, cam, cfg)
    a, b, c = (np.asarray(proj.conics[:, i], np.float64) for i in range(3))
    det_conic = a * c - b * b
    blurred = np.stack([c, -b, a], -1) / det_conic[:, None]  # inverse of the conic: S + eps I
    S = blurred - np.array([cfg.eps2d, 0.0, cfg.eps2d])
    want = np.sqrt(np.maximum(S[:, 0] * S[:, 2] - S[:, 1] ** 2, 0) / (blurred[:, 0] * blurred[:, 2] - blurred[:, 1] ** 2))
    ok = np.asarray(proj.valid)
    assert ok.sum() > 100
    got = np.asarray(g.opacities) / np.asarray(plain.opacities)
    np.testing.assert_allclose(got[ok], want[ok], rtol=2e-3, atol=1e-4)
    assert np.all((got > 0) & (got <= 1))
    for k in ("means", "quats", "scales", "colors"):
        np.testing.assert_array_equal(np.asarray(getattr(g, k)), np.asarray(getattr(plain, k)))


def test_pose_is_nan_safe(kins):
    """A Gaussian at the camera centre (``"ray"``) or with a zero quaternion stays finite."""
    robot = get_robot("ur5e")
    kin = kins["ur5e"]
    rg = MI.init_from_meshes(robot, 16, 0, view_dir="ray")
    cam = robot.camera(32)
    poses = forward_kinematics(kin, jnp.asarray(robot.q_start, jnp.float32))
    b = int(rg.body[0])
    at_cam = poses.rot[b].T @ (cam.position_world - poses.pos[b])
    rg = rg.replace(means=rg.means.at[0].set(at_cam), quats=rg.quats.at[1].set(0.0))

    def loss(params):
        g = G.pose(rg.with_params(params), poses, cam)
        return jnp.sum(g.colors) + jnp.sum(g.means)

    val, grads = jax.value_and_grad(loss)(rg.params())
    assert np.isfinite(float(val))
    for k in G.PARAM_NAMES:
        assert np.all(np.isfinite(np.asarray(grads[k])))


# ---------------------------------------------------------------------------
# Rendering and the loss.


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_initial_silhouette_overlaps_mujoco(name, kins):
    robot = get_robot(name)
    size = 64
    rg = MI.init_from_meshes(robot, 500, 0)
    cam = _zoomed_camera(robot, size)
    render = jax.jit(G.render_q, static_argnames="config")
    rng = np.random.default_rng(7)
    with MujocoRenderer(robot, width=size, height=size) as r:
        for q in (robot.q_start, robot.random_q(rng)):
            frame = r.render(q, cam)
            out = render(rg, kins[name], jnp.asarray(q, jnp.float32), cam, jnp.ones(3), config=SMALL)
            a = np.asarray(out.alpha) > 0.5
            iou = (a & frame.mask).sum() / (a | frame.mask).sum()
            assert iou > 0.6, iou
            mse = np.mean((np.asarray(out.rgb) - frame.rgb) ** 2)
            assert -10 * np.log10(mse) > 13.0


@pytest.fixture(scope="module")
def smooth_problem(kins):
    """UR5e, large soft Gaussians, a MuJoCo goal at 64^2, q 0.1 rad off."""
    robot = get_robot("ur5e")
    kin = kins["ur5e"]
    rg = MI.init_from_meshes(robot, 300, 0)
    rg = rg.replace(log_scales=rg.log_scales + jnp.log(2.0), opacity_logits=jnp.zeros_like(rg.opacity_logits))
    cam = _zoomed_camera(robot, 64, fovy=30.0)
    cfg = RasterConfig(max_gaussians_per_tile=512)
    rng = np.random.default_rng(1)
    q_goal = jnp.asarray(robot.q_start + rng.uniform(-0.3, 0.3, robot.dof), jnp.float32)
    with MujocoRenderer(robot, width=64, height=64) as r:
        goal = jnp.asarray(r.render(np.asarray(q_goal, np.float64), cam).rgb)
    q = q_goal + jnp.asarray(rng.choice([-1, 1], robot.dof) * 0.1, jnp.float32)
    return dict(robot=robot, kin=kin, rg=rg, cam=cam, cfg=cfg, goal=goal, q=q)


def test_image_loss_gradient_matches_finite_differences(smooth_problem):
    p = smooth_problem
    rg, kin, cam, goal, cfg, q = p["rg"], p["kin"], p["cam"], p["goal"], p["cfg"], p["q"]

    def loss(q):  # one compiled function for the values and the gradient
        return G.image_loss_and_grad(rg, kin, q, cam, goal, jnp.ones(3), cfg)[0]

    val, grad = G.image_loss_and_grad(rg, kin, q, cam, goal, jnp.ones(3), cfg)
    assert 0 < float(val) < 1
    # Per-Gaussian cut-offs (alpha < 1/255, 3 sigma, tiles) make the loss
    # piecewise smooth: central differences over 10 mrad average the small jumps.
    h = 1e-2
    fd = np.array([(float(loss(q.at[i].add(h))) - float(loss(q.at[i].add(-h)))) / (2 * h) for i in range(q.shape[0])])
    g = np.asarray(grad)
    assert np.dot(g, fd) / (np.linalg.norm(g) * np.linalg.norm(fd)) > 0.97
    assert np.linalg.norm(g - fd) < 0.2 * np.linalg.norm(fd)
    np.testing.assert_allclose(g, fd, atol=0.15 * np.abs(fd).max())


def test_batched_loss_and_grad_matches_single(smooth_problem):
    p = smooth_problem
    rg, kin, cam, goal, cfg = p["rg"], p["kin"], p["cam"], p["goal"], p["cfg"]
    qs = jnp.stack([p["q"], p["q"] + 0.05])
    f = jax.jit(G.batched_loss_and_grad, static_argnames="config")
    ls, gs = f(rg, kin, qs, cam, goal, jnp.ones(3), config=cfg)
    assert ls.shape == (2,) and gs.shape == (2, qs.shape[1])
    for i in range(2):
        l, g = G.image_loss_and_grad(rg, kin, qs[i], cam, goal, jnp.ones(3), cfg)
        np.testing.assert_allclose(float(ls[i]), float(l), rtol=1e-5)
        np.testing.assert_allclose(np.asarray(gs[i]), np.asarray(g), rtol=1e-3, atol=1e-6)
