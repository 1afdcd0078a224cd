import numpy as np
import pytest

from vrrt_jax.render.mujoco import MujocoRenderer, RenderError, RenderOptions, render
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import generate_scene


def test_white_background_mask_depth_consistent(robot):
    frame = render(robot, robot.q_start, size=64)
    assert frame.rgb.shape == (64, 64, 3) and frame.rgb.dtype == np.float32
    assert frame.mask.any() and not frame.mask.all()
    np.testing.assert_array_equal(frame.rgb[~frame.mask], 1.0)
    assert np.all(frame.depth[frame.mask] > 0) and np.all(frame.depth[~frame.mask] == 0)
    # The robot is not drawn white: most masked pixels differ from the background.
    assert np.mean(np.abs(frame.rgb[frame.mask] - 1.0).max(axis=-1) > 0.02) > 0.8


def test_obstacles_hidden_by_default_and_never_in_mask():
    robot = get_robot("ur5e")
    scene = generate_scene(robot, seed=0)
    with MujocoRenderer(robot, scene, width=64, height=64) as r:
        cam = robot.camera(64)
        plain = r.render(robot.q_start, cam)
        shown = r.render(robot.q_start, cam, RenderOptions(show_obstacles=True))
    alone = render(robot, robot.q_start, size=64)
    np.testing.assert_array_equal(plain.rgb, alone.rgb)
    assert np.abs(shown.rgb - plain.rgb).max() > 0.1
    # Boxes may occlude the robot but are never counted as robot.
    assert shown.mask.sum() <= plain.mask.sum()


def test_batch_and_background(rng):
    robot = get_robot("panda")
    qs = robot.random_q(rng, 3)
    with MujocoRenderer(robot, width=48, height=40) as r:
        cam = robot.camera(48, 40)
        batch = r.render_batch(qs, cam, RenderOptions(background=(0.0, 0.0, 1.0)))
        single = r.render(qs[1], cam, RenderOptions(background=(0.0, 0.0, 1.0)))
        with pytest.raises(RenderError, match="camera is"):
            r.render(qs[0], robot.camera(32))
    assert batch.rgb.shape == (3, 40, 48, 3)
    np.testing.assert_array_equal(batch.rgb[1], single.rgb)
    assert np.all(single.rgb[~single.mask] == np.array([0.0, 0.0, 1.0], np.float32))
    assert not np.array_equal(batch.mask[0], batch.mask[2])


def test_bad_sizes():
    with pytest.raises(RenderError, match="width"):
        MujocoRenderer(get_robot("panda"), width=0, height=10)


def test_headlight_follows_the_camera(tmp_path):
    """A lone sphere looks the same from opposite sides: shading depends on
    the view only (which body-frame view-dependent colour can reproduce)."""
    from vrrt_jax.camera import look_at
    from vrrt_jax.robots import from_mjcf

    path = tmp_path / "ball.xml"
    path.write_text("""<mujoco><compiler angle="radian"/><worldbody><body name="b">
      <joint name="j" type="hinge" axis="0 0 1"/>
      <geom type="sphere" size="0.2" rgba="0.8 0.3 0.3 1" contype="0" conaffinity="0"/></body></worldbody></mujoco>""")
    robot = from_mjcf(str(path), ["j"])
    views = [look_at((1.5, 0.0, 0.3), (0, 0, 0), width=48, height=48), look_at((-1.5, 0.0, -0.3), (0, 0, 0), width=48, height=48)]
    with MujocoRenderer(robot, width=48, height=48) as r:
        a, b = (r.render([0.0], v, depth=False).rgb for v in views)
    assert np.abs(a - b).max() < 0.02
    # The lit centre of the disc is brighter than its rim.
    assert a[24, 24].sum() > a[24, 6:18].sum(axis=-1).min() + 0.1


def test_ten_thousand_boxes_still_draw_the_robot():
    """MuJoCo's default visual buffer holds 10,000 geoms and silently drops the rest: a scene of
    10,000 boxes (world geoms, added first) used to leave the robot out of the image. The renderer
    sizes the buffer to the model."""
    from vrrt_jax.scene import Box, Scene
    from vrrt_jax.render.mujoco import MujocoRenderer, RenderOptions

    robot = get_robot("ur5e")
    rng = np.random.default_rng(0)
    far = tuple(Box(tuple(rng.uniform(-1, 1, 3) + [0.0, 0.0, -5.0]), (0.01, 0.01, 0.01)) for _ in range(10_000))
    cam = robot.camera(48)
    with MujocoRenderer(robot, width=48, height=48) as r:
        alone = r.render(robot.q_start, cam, depth=False)
    with MujocoRenderer(robot, Scene("ur5e", far), width=48, height=48) as r:
        crowded = r.render(robot.q_start, cam, RenderOptions(show_obstacles=True), depth=False)
    assert alone.mask.sum() > 20
    np.testing.assert_array_equal(crowded.mask, alone.mask)


def test_a_close_camera_sees_the_whole_robot():
    """The clip planes are fixed distances: with the scene's parked box slots the model's extent is
    about 100 m, and MuJoCo's relative near plane (1 % of it) cut a robot 1 m from the camera."""
    from vrrt_jax.camera import look_at
    from vrrt_jax.scene import Scene, Box

    robot = get_robot("ur5e")
    cam = look_at((0.4, -0.7, 0.5), (0.0, 0.0, 0.1), fovy_deg=80, width=64, height=64)
    alone = render(robot, robot.q_start, cam)  # one parked slot: extent ~100 m
    near_box = Scene("ur5e", (Box((1.0, 1.0, 0.1), (0.05, 0.05, 0.05)),))  # a small scene: extent ~1.5 m
    with MujocoRenderer(robot, near_box, width=64, height=64) as r:
        compact = r.render(robot.q_start, cam)
    assert compact.mask.sum() > 150
    np.testing.assert_array_equal(alone.mask, compact.mask)
    assert 0.5 < alone.depth[alone.mask].min() < 0.9  # parts of the robot nearer than the old 1 m near plane


def test_obstacle_pixels_and_the_weights_that_leave_occluded_robot_pixels_out():
    """A box in front of the arm: ``obstacle_pixels`` is where the boxes are drawn with the robot
    hidden (``show_robot=False``), so also behind the arm; the plan's weights drop only the box
    pixels that the goal's mask does not claim for the robot."""
    from vrrt_jax.cli import occlusion_weights
    from vrrt_jax.render.mujoco import obstacle_pixels
    from vrrt_jax.scene import Box, Scene

    robot = get_robot("ur5e")
    cam = robot.camera(48)
    alone = render(robot, robot.q_start, cam)
    # A box between the camera and the robot's middle, covering part of the arm.
    T = np.asarray(cam.T_cam_world, np.float64)
    eye = -T[:3, :3].T @ T[:3, 3]
    with MujocoRenderer(robot, width=48, height=48) as r:
        d = r.render(robot.q_start, cam).depth
    v, u = np.argwhere(alone.mask)[len(np.argwhere(alone.mask)) // 2]
    ray = T[:3, :3].T @ np.array([(u + 0.5 - float(cam.cx)) / float(cam.fx), (v + 0.5 - float(cam.cy)) / float(cam.fy), 1.0])
    centre = eye + 0.6 * float(d[v, u]) * ray
    scene = Scene("ur5e", (Box(tuple(centre), (0.05, 0.05, 0.05)),))
    with MujocoRenderer(robot, scene, width=48, height=48) as r:
        boxes_only = r.render(robot.q_start, cam, RenderOptions(show_obstacles=True, show_robot=False))
        photo = r.render(robot.q_start, cam, RenderOptions(show_obstacles=True))
    hidden = obstacle_pixels(robot, scene, cam)
    assert not boxes_only.mask.any() and np.all(boxes_only.rgb[~hidden] == 1.0)  # no robot drawn
    occluded = alone.mask & ~photo.mask  # robot pixels the box covers in the photo
    assert occluded.sum() > 5 and hidden[occluded].all()
    views = [{}]
    w = occlusion_weights(robot, scene, [cam], photo.mask[None].astype(np.float32), views)
    assert w.shape == (1, 48, 48) and set(np.unique(w)) == {0.0, 1.0}
    np.testing.assert_array_equal(w[0] == 0, hidden & ~photo.mask)
    assert views[0]["ignored_pixels"] == int((w[0] == 0).sum())
    assert occlusion_weights(robot, None, [cam], None, [{}]) is None


def test_supersampling_is_the_mean_of_a_finer_render(rng):
    """``supersample=k``: each pixel is the mean of the k x k pixels of the same view rendered k times
    larger (the camera scaled, ``scale_camera``); coverage is the robot's fraction of them, the mask
    where it is at least half, the depth the sample nearest the centre. k = 1 is the plain render."""
    from vrrt_jax.camera import scale_camera

    robot = get_robot("fetch")
    q = robot.random_q(rng, 1)[0]
    cam = robot.camera(40, 32)
    options = RenderOptions(background=(0.2, 0.4, 0.9))
    with MujocoRenderer(robot, width=40, height=32, supersample=3) as r:
        frame = r.render(q, cam, options)
    with MujocoRenderer(robot, width=120, height=96) as r:
        fine = r.render(q, scale_camera(cam, 3), options)
    np.testing.assert_allclose(frame.rgb, fine.rgb.reshape(32, 3, 40, 3, 3).mean(axis=(1, 3)), atol=1e-6)
    coverage = fine.mask.reshape(32, 3, 40, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(frame.coverage, coverage, atol=1e-6)
    np.testing.assert_array_equal(frame.mask, coverage >= 0.5)
    np.testing.assert_array_equal(frame.depth, fine.depth[1::3, 1::3])
    assert np.any((frame.coverage > 0) & (frame.coverage < 1))  # soft edges
    plain = render(robot, q, cam, options=options)
    np.testing.assert_array_equal(plain.coverage, plain.mask.astype(np.float32))
    for bad in (0, 2.5, True, 200):
        with pytest.raises(RenderError, match="supersample"):
            MujocoRenderer(robot, width=40, height=32, supersample=bad)
