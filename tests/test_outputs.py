"""End to end on the CPU: `vrrt plan --plots` then `vrrt plot`, and every
file they write exists, is a valid, non-blank image or video of the right
size with the right content (goal inset, obstacles, overlay = blend); the
streams: `--json` prints one JSON document on stdout and the live bars on
stderr, `--quiet` prints nothing."""

import contextlib
import io
import json
import os
import types

import imageio.v3 as iio
import numpy as np
import pytest

from vrrt_jax.cli import main
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import Scene

SIZE = 32
GAP = 4  # viz.animation.side_by_side
STRIP_POSES = 6  # viz.animation.write_comparison_images
FACTOR = 15  # the comparison images are drawn at 15 x 32 = 480 px (display=480), then cropped
GOAL_Q = "0.2,-0.2,0.2,0.1,-0.1,0.1"


def plan_args(d, out, *extra):
    return ["plan", "--robot", "ur5e", "--goal-image", str(d / "goal.png"), "--scene", str(d / "scene.json"),
            "--out", str(out), "--batch", "4", "--capacity", "128", "--iterations", "6", "--plots", *extra]


@pytest.fixture(scope="module")
def plan_run(tmp_path_factory):
    """`vrrt plan --plots --json` (progress on), its streams captured."""
    d = tmp_path_factory.mktemp("plan")
    assert main(["scene", "--robot", "ur5e", "--seed", "3", "--out", str(d / "scene.json"), "--quiet"]) == 0
    assert main(["render", "--robot", "ur5e", "--q", GOAL_Q, "--size", str(SIZE), "--out", str(d / "goal.png"), "--quiet"]) == 0
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(plan_args(d, d / "out", "--json"))
    assert rc == 0, err.getvalue()
    return types.SimpleNamespace(root=d, dir=d / "out", stdout=out.getvalue(), stderr=err.getvalue())


@pytest.fixture(scope="module")
def plan_dir(plan_run):
    return plan_run.dir


def not_blank(img):
    img = np.asarray(img, dtype=np.float32)
    return img.std() > 1.0


def result(plan_dir):
    return json.loads((plan_dir / "result.json").read_text())


def test_result_json(plan_dir):
    r = result(plan_dir)
    assert r["robot"] == "ur5e" and r["iterations"] == 6 and r["stop_reason"] == "max_iterations"
    assert r["path_collision_free"] is True
    assert np.all(np.isfinite(r["final_q"])) and np.isfinite(r["final_loss"])
    assert len(r["path"][0]) == 6
    assert set(r["files"]) == {"animation_gif", "animation_mp4", "final", "overlay", "strip", "plan_arrays", "tree",
                               "progress"}
    for name in r["files"].values():
        assert (plan_dir / name).is_file() and (plan_dir / name).stat().st_size > 0, name


def test_json_on_stdout_bars_on_stderr(plan_run):
    lines = [l for l in plan_run.stdout.splitlines() if l.strip()]
    assert len(lines) == 1, plan_run.stdout
    summary = json.loads(lines[0])
    r = result(plan_run.dir)
    assert summary == {k: v for k, v in r.items() if k != "path"}
    err = plan_run.stderr.replace("\r", "\n")
    assert "plan (compiling)" in err and "plan: 100%" in err and "6/6" in err and "best_loss=" in err, err
    assert "outputs: 100%" in err, err


@pytest.mark.slow  # a second planner compilation (the program without the progress callback)
def test_quiet_prints_nothing_and_progress_changes_nothing(plan_run, tmp_path, capsys):
    capsys.readouterr()
    assert main(plan_args(plan_run.root, tmp_path / "q", "--quiet")) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    quiet, loud = result(tmp_path / "q"), result(plan_run.dir)
    # Same seed, same result with and without the progress callback compiled in.
    for k in ("path", "final_q", "final_loss", "n_nodes", "iterations"):
        assert quiet[k] == loud[k], k


def test_images_and_videos_are_valid(plan_dir):
    overlay = iio.imread(plan_dir / "overlay.png")
    side = overlay.shape[0]
    assert overlay.shape == (side, side, 3) and not_blank(overlay)
    assert 64 <= side <= FACTOR * SIZE  # larger than the goal image, at most the whole frame
    final = iio.imread(plan_dir / "final.png")
    assert final.shape == (side, 2 * side + GAP, 3) and not_blank(final)
    strip = iio.imread(plan_dir / "strip.png")
    assert strip.shape == (side, STRIP_POSES * side + (STRIP_POSES - 1) * GAP, 3) and not_blank(strip)
    n_frames = min(60, max(12, 4 * len(result(plan_dir)["path"])))
    gif = iio.imread(plan_dir / "path.gif")
    # Pillow merges identical consecutive GIF frames (summing their durations),
    # e.g. where the path repeats a configuration; the MP4 keeps every frame.
    assert 1 <= gif.shape[0] <= n_frames and gif.shape[1:3] == (SIZE, SIZE) and gif.shape[-1] in (3, 4)
    assert not_blank(gif)
    mp4 = iio.imread(plan_dir / "path.mp4")
    assert mp4.shape == (n_frames, SIZE, SIZE, 3) and not_blank(mp4)
    for plot in ("tree.png", "progress.png"):
        img = iio.imread(plan_dir / plot)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400 and not_blank(img)
        rgb = img[..., :3].astype(int)
        # Coloured markers and lines, not only black, white and grey.
        assert np.mean(np.ptp(rgb, axis=-1) > 60) > 1e-3, plot


def test_image_contents(plan_dir):
    """The comparison images are drawn at 15x the goal's size and cropped to a
    square holding the robot along the path and in the goal: the overlay is the
    blend of the final render and the (pixel-repeated) goal; the left half of
    final.png is the final pose (robot only, as in the goal), the right half the
    goal; the strip starts at the start pose, obstacles drawn; the animation
    shows the goal inset and the obstacles."""
    from vrrt_jax.render.mujoco import MujocoRenderer, RenderOptions
    from vrrt_jax.viz.animation import crop_box, resample_path, upscale

    robot = get_robot("ur5e")
    goal = iio.imread(plan_dir.parent / "goal.png")[..., :3].astype(float)
    r = result(plan_dir)
    scene = Scene.load(str(plan_dir.parent / "scene.json"))
    camera = robot.camera(SIZE)
    big = camera.resized(FACTOR * SIZE)
    path = np.asarray(r["path"])
    with MujocoRenderer(robot, scene, width=big.width, height=big.height) as mj:
        poses = mj.render_batch(resample_path(path, STRIP_POSES), big, RenderOptions(show_obstacles=True), depth=False)
        end = mj.render(path[-1], big, RenderOptions(show_obstacles=False), depth=False)
    goal_big = upscale(goal, FACTOR)
    x0, y0, x1, y1 = crop_box(np.concatenate([poses.mask, end.mask[None], np.any(np.abs(goal_big - 255) > 5, -1)[None]]))
    side = x1 - x0
    assert y1 - y0 == side and poses.mask[:, y0:y1, x0:x1].sum() == poses.mask.sum()  # no part of the robot cut off
    final = iio.imread(plan_dir / "final.png")[..., :3].astype(float)
    np.testing.assert_array_equal(final[:, side + GAP:], goal_big[y0:y1, x0:x1])
    np.testing.assert_allclose(final[:, :side], 255 * end.rgb[y0:y1, x0:x1], atol=1.0)  # robot only, like the goal
    overlay = iio.imread(plan_dir / "overlay.png")[..., :3].astype(float)
    assert np.abs(overlay - 0.5 * (final[:, :side] + final[:, side + GAP:])).max() <= 1.5
    strip = iio.imread(plan_dir / "strip.png")[..., :3].astype(float)
    np.testing.assert_allclose(strip[:, :side], 255 * poses.rgb[0][y0:y1, x0:x1], atol=1.0)

    with MujocoRenderer(robot, scene, width=SIZE, height=SIZE) as mj:
        start_boxes = mj.render(path[0], camera, RenderOptions(show_obstacles=True), depth=False).rgb
        start_plain = mj.render(path[0], camera, RenderOptions(show_obstacles=False), depth=False).rgb
    start_boxes, start_plain = 255 * start_boxes, 255 * start_plain

    # Goal inset in the top-right corner of every frame (framed by a dark line).
    h = max(int(SIZE * 0.3), 8)
    for video in ("path.gif", "path.mp4"):
        frames = iio.imread(plan_dir / video)[..., :3].astype(float)
        first = frames[0]
        border = first[1, SIZE - h - 3: SIZE - 1]
        assert border.mean() < 80, video
        body = np.ones(first.shape[:2], bool)
        body[: h + 4, SIZE - h - 4:] = False  # outside the inset
        tol = 12.0 if video == "path.mp4" else 6.0  # H.264 and the GIF palette are lossy
        d_boxes = np.abs(first - start_boxes)[body].mean()
        d_plain = np.abs(first - start_plain)[body].mean()
        assert d_boxes < tol and d_boxes < d_plain, (video, d_boxes, d_plain)  # obstacles drawn
        inset = first[2: 2 + h, SIZE - h - 2: SIZE - 2]
        rows = (np.arange(h) * SIZE / h).astype(int)
        assert np.abs(inset - goal[rows][:, rows]).mean() < tol, video


def test_plan_arrays_match_result(plan_dir):
    from vrrt_jax.viz.plots import load_plan_arrays

    r = result(plan_dir)
    arrays, frontier_size, goal_q = load_plan_arrays(str(plan_dir / "plan.npz"))
    assert arrays.tree.count == r["n_nodes"] and arrays.iterations == r["iterations"] == len(arrays.history.best_loss)
    np.testing.assert_allclose(arrays.path, np.asarray(r["path"]), atol=1e-6)
    assert frontier_size == 200 and goal_q is None


def test_vrrt_plot_redraws_from_saved_arrays(plan_dir, tmp_path):
    assert main(["plot", "--result", str(plan_dir), "--out", str(tmp_path), "--quiet"]) == 0
    for plot in ("tree.png", "progress.png"):
        img = iio.imread(tmp_path / plot)
        assert img.shape[0] > 200 and img.shape[1] > 400 and not_blank(img)
    assert main(["plot", "--result", str(tmp_path)]) == 2  # no plan.npz there


def test_no_temporary_files_left(plan_dir):
    assert not [p for p in os.listdir(plan_dir) if ".tmp" in p]


@pytest.mark.slow  # a second CLI plan, with the polish
def test_search_size_plans_small_and_polishes_on_the_goal(plan_run, tmp_path):
    """`vrrt plan --search-size 16` on a 32² goal: the tree searches at 16², the best pose is polished at 32²."""
    assert main(plan_args(plan_run.root, tmp_path / "o", "--search-size", "16", "--quiet")) == 0
    r = result(tmp_path / "o")
    ref = r["refinement"]
    assert ref["size"] == SIZE and ref["loss"] <= ref["loss_before"]
    np.testing.assert_allclose(r["path"][-1], r["final_q"])
    assert r["path_collision_free"]
    assert "refinement" in result(plan_run.dir) and result(plan_run.dir)["refinement"] is None


def test_a_missing_mp4_encoder_skips_the_mp4_with_a_warning(tmp_path, monkeypatch, capsys):
    """The plan's other outputs do not depend on an optional video encoder (a GPU machine had none)."""
    from vrrt_jax import outputs
    from vrrt_jax.viz import animation

    frames = np.zeros((3, 8, 8, 3), np.float32)

    def no_encoder(tmp, data, fps):
        raise ImportError("The `FFMPEG` plugin is not installed.")

    monkeypatch.setattr(animation, "_has_pyav", lambda: False)
    monkeypatch.setattr(animation, "_write_mp4_ffmpeg", no_encoder)
    assert outputs.write_optional_mp4(str(tmp_path / "path.mp4"), frames) is None
    assert "path.mp4 not written, no MP4 encoder" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # nothing half-written
    monkeypatch.undo()
    written = outputs.write_optional_mp4(str(tmp_path / "path.mp4"), frames)
    assert written == str(tmp_path / "path.mp4") and (tmp_path / "path.mp4").stat().st_size > 0
