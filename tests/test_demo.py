"""The demo's problems: its cameras, its settings and its multi-view goals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vrrt_jax import demo
from vrrt_jax.camera import project
from vrrt_jax.robots import get_robot


def test_the_first_demo_camera_is_the_robots_default():
    robot = get_robot("ur5e_robotiq")
    first = demo.demo_cameras(robot, 48, 3)[0]
    default = robot.camera(48)
    for field in ("fx", "fy", "cx", "cy", "T_cam_world"):
        np.testing.assert_array_equal(np.asarray(getattr(first, field)), np.asarray(getattr(default, field)))


def test_further_demo_cameras_turn_about_the_vertical_through_the_target():
    robot = get_robot("panda")
    cams = demo.demo_cameras(robot, 64, 4)
    target = np.asarray(robot.camera_target)
    eyes = np.stack([np.asarray(c.position_world) for c in cams])
    rel = eyes - target
    # Same distance from the target and the same height: only the azimuth changes, 90 degrees a view.
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), np.linalg.norm(rel[0]), rtol=1e-6)
    np.testing.assert_allclose(eyes[:, 2], eyes[0, 2], atol=1e-6)
    azimuth = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
    np.testing.assert_allclose(np.mod(np.diff(azimuth), 360.0), 90.0, atol=1e-4)
    for cam in cams:  # each looks at the target: it projects to the image centre
        uv, depth = project(cam, np.asarray(target, np.float32)[None])
        np.testing.assert_allclose(np.asarray(uv)[0], [32.0, 32.0], atol=1e-3)
        assert float(np.asarray(depth)[0]) > 0


@pytest.mark.parametrize("views", [0, 5, True, 1.0])
def test_demo_settings_refuse_a_bad_number_of_views(views):
    base = demo.default_settings()
    with pytest.raises(ValueError, match="views"):
        dataclasses.replace(base, views=views)


def test_the_demo_sees_panda_fetch_and_ur5e_robotiq_from_two_cameras():
    assert all(demo.default_settings(robot=name).views == 2 for name in ("panda", "fetch", "ur5e_robotiq"))
    assert all(demo.default_settings(robot=name).views == 1 for name in ("ur5e", None))


def test_a_two_view_demo_problem_renders_one_goal_image_per_camera():
    robot = get_robot("ur5e_robotiq")
    settings = dataclasses.replace(demo.default_settings(16, "ur5e_robotiq"), refine_size=None, goal_supersample=1)
    scene, q_goal, cameras, goal_rgb = demo.demo_problem(robot, 3, settings, demo.demo_checker(robot))
    assert len(cameras) == 2 and goal_rgb.shape == (2, 16, 16, 3)
    assert np.all(np.isfinite(goal_rgb)) and goal_rgb.min() >= 0.0 and goal_rgb.max() <= 1.0
    # Two cameras, two different pictures of the same pose, each showing the robot (not the white backdrop).
    assert np.mean(np.abs(goal_rgb[0] - goal_rgb[1])) > 1e-3
    assert all(np.mean(g < 0.9) > 0.01 for g in goal_rgb)
    planner = demo.demo_planner(robot, settings)
    assert len(planner.cameras) == 2
    problem = planner.problem(goal_rgb, scene=scene)
    loss, grad = problem.objective.value_and_grad(np.asarray(q_goal, np.float32))
    assert np.isfinite(float(loss)) and np.all(np.isfinite(np.asarray(grad)))


def test_look_alike_joint_errors_fold_whole_turns_only_on_their_joints():
    from vrrt_jax.metrics import look_alike_joint_errors

    periods = np.array([0.0, np.pi, 2 * np.pi])
    goal = np.zeros(3)
    np.testing.assert_allclose(look_alike_joint_errors([0.3, np.pi + 0.1, 2 * np.pi - 0.2], goal, periods),
                               [0.3, 0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(look_alike_joint_errors([-3.0, -2 * np.pi + 0.05, 0.4], goal, periods),
                               [3.0, 0.05, 0.4], atol=1e-12)
    # A batch [n, d] with one period row, and a half-way turn is as far off as folding allows.
    batch = look_alike_joint_errors(np.array([[0.0, np.pi / 2, 0.0], [1.0, 0.0, np.pi]]), goal, periods)
    np.testing.assert_allclose(batch, [[0.0, np.pi / 2, 0.0], [1.0, 0.0, np.pi]], atol=1e-12)


def test_ur5e_robotiq_looks_the_same_after_its_look_alike_turn():
    """The declared half turn of wrist 3 is the gripper's symmetry: MuJoCo's images of a pose and of it
    turned by pi are far closer than of it turned by a quarter turn (oracle: C MuJoCo, both demo cameras)."""
    from vrrt_jax.render.mujoco import MujocoRenderer

    robot = get_robot("ur5e_robotiq")
    (joint, angle), = robot.look_alike_turns
    j = robot.joint_names.index(joint)
    np.testing.assert_array_equal(robot.look_alike_periods, np.eye(robot.dof)[j] * angle)
    q = robot.q_start + np.array([0.3, -0.5, 0.6, -0.4, 0.7, 0.35])
    cams = demo.demo_cameras(robot, 96, 2)
    with MujocoRenderer(robot, width=96, height=96, supersample=2) as r:
        def images(turn):
            moved = q.copy()
            moved[j] += turn
            return np.stack([np.asarray(r.render(moved, c, depth=False).rgb, np.float64) for c in cams])

        base = images(0.0)
        half, quarter = (np.mean((images(t) - base) ** 2) for t in (angle, angle / 2))
    assert quarter > 1e-5
    assert half < quarter / 20
