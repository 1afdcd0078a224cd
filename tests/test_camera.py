import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vrrt_jax.camera import Camera, from_mujoco, look_at, mujoco_pose, project
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.robots import get_robot


def test_look_at_axes_opencv():
    cam = look_at(eye=(2.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), fovy_deg=60, width=64, height=48)
    # The target is on the optical axis, at the principal point.
    uv, z = project(cam, jnp.zeros(3))
    np.testing.assert_allclose(uv, [32.0, 24.0], atol=1e-4)
    assert z == pytest.approx(2.0)
    # World +z (up) appears upward: smaller v. Right of the view from +x looking at
    # the origin is world +y.
    uv_up, _ = project(cam, jnp.array([0.0, 0.0, 0.5]))
    uv_right, _ = project(cam, jnp.array([0.0, 0.5, 0.0]))
    assert uv_up[1] < 24.0 and uv_right[0] > 32.0
    with pytest.raises(ValueError, match="parallel"):
        look_at((0, 0, 2), (0, 0, 0), up=(0, 0, 1))


def test_camera_is_pytree_and_jit_does_not_retrace_on_pose():
    traces = []

    @jax.jit
    def f(cam, p):
        traces.append(1)
        return project(cam, p)[0]

    c1 = look_at((2, 0, 1), (0, 0, 0), width=32, height=32)
    c2 = look_at((0, 2, 1), (0, 0, 0), width=32, height=32)
    f(c1, jnp.ones(3))
    f(c2, jnp.ones(3))
    assert len(traces) == 1


def test_resized_keeps_relative_position():
    cam = look_at((2, 1, 1), (0, 0, 0.3), width=480, height=480)
    p = jnp.array([0.1, -0.2, 0.5])
    uv, _ = project(cam, p)
    uv_small, _ = project(cam.resized(120), p)
    np.testing.assert_allclose(np.asarray(uv_small) * 4, uv, rtol=1e-5)


def test_json_roundtrip():
    cam = look_at((2, 1, 1), (0, 0, 0.3), width=100, height=80)
    back = Camera.from_json(cam.to_json())
    np.testing.assert_allclose(back.T_cam_world, cam.T_cam_world, atol=1e-6)
    assert (back.width, back.height) == (100, 80)


def _T_world_base(yaw: float, t=(0.3, -0.2, 0.1)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def test_camera_file_forms_agree_and_poses_are_in_the_base_frame(tmp_path):
    """A camera file's pose is in the robot's base frame, in any of its forms (T_base_cam, its inverse
    T_cam_base, eye/target/up), with fx..cy or OpenCV's K: all give the camera that projects points
    of the base frame where look-at in that frame puts them, and save/load round-trips it."""
    T_world_base = _T_world_base(2.0)
    eye, target = np.array([1.1, -0.7, 0.8]), np.array([0.1, 0.05, 0.3])
    base_cam = look_at(eye, target, fovy_deg=50, width=96, height=72)  # posed in base coordinates
    T_base_cam = np.linalg.inv(np.asarray(base_cam.T_cam_world, np.float64))
    intr = dict(fx=80.0, fy=82.0, cx=45.0, cy=37.5)
    K = [[80.0, 0.0, 45.0], [0.0, 82.0, 37.5], [0.0, 0.0, 1.0]]
    forms = [dict(T_base_cam=T_base_cam.tolist(), **intr),
             dict(T_cam_base=np.linalg.inv(T_base_cam).tolist(), K=K, distortion=[0, 0, 0, 0, 0]),
             dict(eye=eye.tolist(), target=target.tolist(), up=[0, 0, 1], **intr),
             dict(eye=eye.tolist(), target=target.tolist(), K=K, format="vrrt-camera", version=1)]
    p_base = np.array([[0.2, 0.1, 0.4], [-0.1, 0.3, 0.6], [0.4, -0.2, 0.2]])
    p_world = p_base @ T_world_base[:3, :3].T + T_world_base[:3, 3]
    expect = np.asarray(project(base_cam, jnp.asarray(p_base, jnp.float32))[0], np.float64)
    expect = (expect - [48.0, 36.0]) / float(base_cam.fx) * np.array([80.0, 82.0]) + [45.0, 37.5]  # intr, not look-at's
    for form in forms:
        cam = Camera.from_json(dict(width=96, height=72, **form), T_world_base)
        assert (cam.width, cam.height) == (96, 72)
        np.testing.assert_allclose(project(cam, jnp.asarray(p_world, jnp.float32))[0], expect, atol=2e-3)
        path = tmp_path / "cam.json"
        cam.save(path, T_world_base)
        again = Camera.load(path, T_world_base)
        np.testing.assert_allclose(again.T_cam_world, cam.T_cam_world, atol=1e-5)
        np.testing.assert_allclose([again.fx, again.fy, again.cx, again.cy], [80.0, 82.0, 45.0, 37.5])
        written = json.loads(path.read_text())
        np.testing.assert_allclose(written["T_base_cam"], T_base_cam, atol=1e-5)
        path.unlink()
    # The same file read in another base frame is another camera.
    other = Camera.from_json(dict(width=96, height=72, **forms[0]), _T_world_base(0.0))
    assert np.abs(np.asarray(other.T_cam_world) - np.asarray(cam.T_cam_world)).max() > 0.1


def test_robot_base_frames():
    """The base frame is the first body's (welded to the world): the Menagerie UR5e's is turned by pi
    about z; Panda's and Fetch's are the world frame."""
    from vrrt_jax.robots import get_robot

    np.testing.assert_allclose(get_robot("ur5e").T_world_base, _T_world_base(np.pi, (0, 0, 0)), atol=1e-12)
    np.testing.assert_allclose(get_robot("ur5e_robotiq").T_world_base, get_robot("ur5e").T_world_base)
    for name in ("panda", "fetch"):
        np.testing.assert_allclose(get_robot(name).T_world_base, np.eye(4), atol=1e-12)


def test_vrrt_camera_default_is_the_default_camera_and_non_square_renders_agree(tmp_path):
    """``vrrt camera`` with no pose flags writes the robot's default camera; ``vrrt render --camera``
    draws through it at its own (here non-square) size, MuJoCo and the Gaussians alike."""
    import imageio.v3 as iio

    from vrrt_jax.cli import main
    from vrrt_jax.robots import get_robot

    robot = get_robot("ur5e")
    path = tmp_path / "default.json"
    assert main(["camera", "--robot", "ur5e", "--width", "64", "--out", str(path), "--quiet"]) == 0
    cam = Camera.load(path, robot.T_world_base)
    ref = robot.camera(64)
    np.testing.assert_allclose(cam.T_cam_world, ref.T_cam_world, atol=1e-5)
    np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [ref.fx, ref.fy, ref.cx, ref.cy], rtol=1e-6)
    wide = tmp_path / "wide.json"
    assert main(["camera", "--robot", "ur5e", "--eye", "1.0,-0.9,0.7", "--target", "0,0,0.3", "--width", "96",
                 "--height", "64", "--fovy", "55", "--out", str(wide), "--quiet"]) == 0
    q = "0.3,-1.2,1.4,-1.7,-1.57,0.4"
    images = {}
    for renderer in ("mujoco", "gaussians"):
        out = tmp_path / f"{renderer}.png"
        assert main(["render", "--robot", "ur5e", "--q", q, "--camera", str(wide), "--renderer", renderer,
                     "--out", str(out), "--quiet"]) == 0
        images[renderer] = iio.imread(out).astype(np.float32) / 255
        assert images[renderer].shape == (64, 96, 3)
    robot_px = images["mujoco"].min(axis=-1) < 0.9
    assert 150 < robot_px.sum() < 0.5 * robot_px.size
    psnr = -10 * np.log10(np.mean((images["mujoco"] - images["gaussians"]) ** 2))
    assert psnr > 25.0, psnr


def test_from_mujoco_matches_mujoco_camera_and_roundtrips():
    xml = """<mujoco><worldbody>
      <camera name="c" pos="1.5 -1 1.2" xyaxes="0.6 0.8 0 -0.3 0.2 0.9" fovy="50"/>
      <geom type="sphere" size="0.1"/></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam = from_mujoco(m, d, "c", 64, 64)
    eye, quat = mujoco_pose(cam)
    np.testing.assert_allclose(eye, d.cam_xpos[0], atol=1e-5)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, quat)
    np.testing.assert_allclose(R.reshape(3, 3), d.cam_xmat[0].reshape(3, 3), atol=1e-5)
    assert cam.fovy == pytest.approx(50.0, abs=1e-4)


def test_projection_matches_where_mujoco_draws(tmp_path):
    """A small sphere's drawn centroid lands where ``project`` puts its centre,
    also for an off-centre principal point and unequal focal lengths (which
    exercises the renderer's frustum mapping); MuJoCo's depth agrees too."""
    from vrrt_jax.robots import from_mjcf

    xml = """<mujoco><compiler angle="radian"/><worldbody>
      <body name="arm"><joint name="j" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom type="sphere" size="0.03" pos="0.25 0.05 0.25" contype="0" conaffinity="0"/>
      </body></worldbody></mujoco>"""
    path = tmp_path / "dot.xml"
    path.write_text(xml)
    robot = from_mjcf(str(path), ["j"])
    size = 160
    base = look_at((1.2, -0.8, 0.9), (0.0, 0.0, 0.2), fovy_deg=40, width=size, height=size)
    cameras = [base, Camera(base.fx * 1.3, base.fy * 1.1, base.cx + 17.0, base.cy - 11.0, base.T_cam_world, size, size)]
    with MujocoRenderer(robot, width=size, height=size) as r:
        for cam in cameras:
            for q in ([0.0], [0.7], [-1.2]):
                frame = r.render(q, cam)
                centre = r.data.geom_xpos[np.flatnonzero(r.model.geom_bodyid > 0)[0]]
                ys, xs = np.nonzero(frame.mask)
                assert len(xs) > 10
                uv, z = project(cam, jnp.asarray(centre, jnp.float32))
                np.testing.assert_allclose([xs.mean() + 0.5, ys.mean() + 0.5], np.asarray(uv), atol=0.25)
                assert frame.depth[ys, xs].min() == pytest.approx(float(z) - 0.03, abs=3e-3)
