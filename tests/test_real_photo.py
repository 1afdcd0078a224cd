"""Planning from a "photo" on the command line, and two views against a mirror ambiguity.

Everything goes through ``vrrt camera``, ``vrrt render`` and ``vrrt plan`` as a user would:

* a photo rendered by MuJoCo from a camera that is not the default one (the other side of the
  robot, closer, a non-square 96x72 image), with the scene's boxes and a textured floor in view,
  and the robot's mask from MuJoCo's segmentation; planning to it succeeds (mean joint error
  < 0.05 rad, a path C MuJoCo finds collision-free on the original meshes);
* Fetch posed with its shoulder pan at +0.3 rad and at -0.3 rad: a camera looking along the normal
  of the mirror plane between the two sees nearly the same silhouette. From a start nearer the
  mirror pose, planning on that view alone ends at the mirror pose; adding a side view ends at the
  goal (`docs/real_photo.md` has the numbers).

The planner runs small (a 1,024-node tree, 16 expansions an iteration, 60 iterations) on images
of at most 96 px. On the 2-core development CPU, shared with other jobs, each plan searched for
30-100 s, and compiling its programs from a cold cache took 3-7 minutes (``docs/real_photo.md``).
The compiled programs are dropped after each plan, so the module peaks at about one plan's memory,
not the sum: 4.6 GB cold, set by the two-view Fetch plan (4.4 GB alone; 1.7 GB from a warm cache).
"""

from __future__ import annotations

import ctypes
import gc
import json

import imageio.v3 as iio
import jax
import mujoco
import numpy as np
import pytest

from vrrt_jax.cli import main
from vrrt_jax.robots import get_robot

pytestmark = pytest.mark.slow

PLANNER = ["--capacity", "1024", "--batch", "16", "--iterations", "60", "--quiet"]
PHOTO_W, PHOTO_H = 96, 72


def drop_compiled_programs():
    """Each plan here compiles its own programs (another robot, another number of views). Kept,
    they add up: this module once peaked at 13 GB (three planners' programs, one polishing at
    192x144), and the two Fetch plans of one test at 6.2 GB. Dropped after each plan, the module
    peaks at about one plan's memory."""
    jax.clear_caches()
    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)


@pytest.fixture(autouse=True)
def _drop_compiled_programs():
    yield
    drop_compiled_programs()


def vec(v) -> str:
    return ",".join(f"{x:.6f}" for x in v)


def to_base(robot, p) -> np.ndarray:
    T = np.linalg.inv(robot.T_world_base)
    return T[:3, :3] @ np.asarray(p, float) + T[:3, 3]


def body_centre(robot, q) -> np.ndarray:
    m = robot.model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.qpos(q)
    mujoco.mj_kinematics(m, d)
    return d.xpos[1:].mean(axis=0)


# ----------------------------------------------------------------------------- a photo


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    """A Panda photo: scene, camera file, photo and mask, all written by the vrrt commands."""
    from vrrt_jax.collision import make_checker
    from vrrt_jax.demo import sample_goal
    from vrrt_jax.planning.validity import start_free_test
    from vrrt_jax.scene import generate_scene

    d = tmp_path_factory.mktemp("photo")
    robot = get_robot("panda")
    scene = generate_scene(robot, 0, accept=start_free_test(make_checker(robot, n_slots=10), robot))
    scene.save(str(d / "scene.json"))
    q_goal = sample_goal(robot, scene, np.random.default_rng(0), (0.2, 0.3))
    # The other side of the robot (the default camera turned by -60 degrees about the vertical),
    # at 0.6 of its distance, aimed at the arm.
    target = body_centre(robot, q_goal)
    a = np.radians(-60.0)
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    eye = target + 0.6 * Rz @ (np.asarray(robot.camera_eye) - np.asarray(robot.camera_target))
    assert main(["camera", "--robot", "panda", "--eye", vec(to_base(robot, eye)), "--target",
                 vec(to_base(robot, target)), "--width", str(PHOTO_W), "--height", str(PHOTO_H), "--out", str(d / "cam.json"),
                 "--quiet"]) == 0
    assert main(["render", "--robot", "panda", "--q", vec(q_goal), "--camera", str(d / "cam.json"), "--scene",
                 str(d / "scene.json"), "--floor", "--out", str(d / "photo.png"), "--mask-out", str(d / "mask.png"),
                 "--quiet"]) == 0
    return dict(dir=d, robot=robot, scene=scene, q_goal=q_goal)


def test_the_photo_is_not_a_render_of_the_robot_alone(photo):
    """Non-square, not the default view, floor and boxes around the robot, the mask covering the
    robot's pixels only."""
    rgb = iio.imread(photo["dir"] / "photo.png").astype(np.float32) / 255
    mask = iio.imread(photo["dir"] / "mask.png") > 127
    assert rgb.shape == (PHOTO_H, PHOTO_W, 3) and mask.shape == (PHOTO_H, PHOTO_W)
    assert 0.03 < mask.mean() < 0.5
    rest = rgb[~mask]
    white = np.all(rest > 0.98, axis=-1)
    orange = (rest[:, 0] > 0.5) & (rest[:, 0] > 1.5 * rest[:, 2])  # the boxes' colour
    assert white.mean() < 0.5 and orange.mean() > 0.01  # floor and boxes fill the background
    assert np.abs(np.diff(rest.mean(axis=-1))).mean() > 0.01  # the floor is textured, not one colour


def test_plan_from_the_photo(photo):
    from vrrt_jax.bench.dataset import mujoco_path_collides

    d, robot, q_goal = photo["dir"], photo["robot"], photo["q_goal"]
    start_error = float(np.abs(q_goal - robot.q_start).mean())
    assert start_error > 0.05  # staying at the start would fail
    assert main(["plan", "--robot", "panda", "--goal-image", str(d / "photo.png"), "--camera", str(d / "cam.json"),
                 "--mask", str(d / "mask.png"), "--scene", str(d / "scene.json"),
                 "--out", str(d / "plan"), *PLANNER]) == 0
    result = json.loads((d / "plan" / "result.json").read_text())
    final = np.asarray(result["final_q"])
    error = float(np.abs(final - q_goal).mean())
    assert error < 0.05, (error, start_error, final, q_goal)
    assert result["path_collision_free"]
    assert not mujoco_path_collides(robot, photo["scene"], np.asarray(result["path"]), resolution=0.01)
    (view,) = result["views"]
    assert view["camera"].endswith("cam.json") and view["ignored_pixels"] > 0  # boxes that may hide the arm
    assert (d / "plan" / "final.png").exists()


# ----------------------------------------------------------------------------- two views


def fetch_views(d):
    """Camera files of a front view (along the normal of the mirror plane y = 0) and a side view."""
    robot = get_robot("fetch")
    centre = body_centre(robot, robot.q_start)
    m = robot.model
    data = mujoco.MjData(m)
    data.qpos[:] = robot.qpos(robot.q_start)
    mujoco.mj_kinematics(m, data)
    extent = float(np.ptp(data.xpos[1:], axis=0).max())
    distance = 6.0  # far, so the view is nearly orthographic
    fovy = float(np.degrees(2 * np.arctan(0.8 * extent / distance)))
    for name, direction in (("front", (0.0, 1.0, 0.0)), ("side", (0.9, 0.3, 0.3))):
        eye = centre + distance * np.asarray(direction)
        assert main(["camera", "--robot", "fetch", "--eye", vec(to_base(robot, eye)), "--target",
                     vec(to_base(robot, centre)), "--width", "64", "--fovy", f"{fovy:.6f}",
                     "--out", str(d / f"{name}.json"), "--quiet"]) == 0
    return robot


def test_one_view_plans_to_the_mirror_pose_two_views_to_the_goal(tmp_path):
    """Goal A and its mirror B (shoulder pan +0.3 and -0.3 rad, 0.086 rad apart on average): the front
    view's images of the two differ in a few silhouette pixels. From a start nearer B, planning on
    the front view alone ends near B; with the side view too it ends at A."""
    robot = fetch_views(tmp_path)
    A = robot.q_start.copy()
    A[0], A[1], A[3] = 0.3, A[1] + 0.25, A[3] + 0.3
    B = A.copy()
    B[0] = -0.3
    start = A.copy()
    start[0], start[1], start[3] = -0.1, A[1] - 0.1, A[3] - 0.1
    assert np.linalg.norm(start - B) < np.linalg.norm(start - A)
    assert np.abs(A - B).mean() > 0.05  # ending at B is a failure
    masks = {}
    for view in ("front", "side"):
        for name, q in (("A", A), ("B", B)):
            assert main(["render", "--robot", "fetch", "--q", vec(q), "--camera", str(tmp_path / f"{view}.json"),
                         "--out", str(tmp_path / f"{view}_{name}.png"), "--mask-out",
                         str(tmp_path / f"{view}_{name}_mask.png"), "--quiet"]) == 0
            masks[view, name] = iio.imread(tmp_path / f"{view}_{name}_mask.png") > 127
    differ = {v: (masks[v, "A"] ^ masks[v, "B"]).sum() / masks[v, "A"].sum() for v in ("front", "side")}
    assert differ["front"] < 0.05 and differ["side"] > 4 * differ["front"], differ  # measured: 0.023, 0.21

    def plan(views, out):
        args = ["plan", "--robot", "fetch", "--start", vec(start), "--out", str(tmp_path / out), *PLANNER]
        for v in views:
            args += ["--goal-image", str(tmp_path / f"{v}_A.png"), "--camera", str(tmp_path / f"{v}.json")]
        assert main(args) == 0
        drop_compiled_programs()
        result = json.loads((tmp_path / out / "result.json").read_text())
        q = np.asarray(result["final_q"])
        return result, float(np.abs(q - A).mean()), float(np.abs(q - B).mean())

    one, one_to_A, one_to_B = plan(["front"], "one")
    assert one_to_A > 0.05 and one_to_B < one_to_A, (one_to_A, one_to_B, one["final_q"])
    assert one["final_q"][0] < 0  # on the mirror side
    two, two_to_A, two_to_B = plan(["front", "side"], "two")
    assert two_to_A < 0.05 and two["path_collision_free"], (two_to_A, two_to_B, two["final_q"])
    assert len(two["views"]) == 2 and (tmp_path / "two" / "final_view1.png").exists()
