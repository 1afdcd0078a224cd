"""The ``vrrt`` command: outputs and one-line errors with exit status 2."""

import dataclasses
import json
import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from vrrt_jax.cli import main


def run_cli(*args):
    """Run ``vrrt`` in a subprocess (as users do): (rc, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "vrrt_jax.cli", *args], capture_output=True, text=True)
    return p.returncode, p.stdout, p.stderr


def test_robots_lists_all(capsys):
    assert main(["robots", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["panda", "ur5e", "fetch", "ur5e_robotiq"]
    assert all(len(r["lower"]) == r["dof"] for r in rows)
    assert "gymnasium-robotics" in rows[0]["source"]


def test_render_and_scene(tmp_path, capsys):
    scene = tmp_path / "s.json"
    assert main(["scene", "--robot", "ur5e", "--seed", "2", "--out", str(scene)]) == 0
    out = tmp_path / "r.png"
    assert main(["render", "--robot", "ur5e", "--random-q", "--seed", "4", "--scene", str(scene), "--size", "64", "--out", str(out)]) == 0
    img = iio.imread(out)
    assert img.shape == (64, 64, 3) and img.std() > 5
    out2 = tmp_path / "q.png"
    assert main(["render", "--robot", "panda", "--q", "0,0,0,-1.5,0,1.5,0", "--size", "32", "--out", str(out2)]) == 0
    assert iio.imread(out2).shape == (32, 32, 3)


@pytest.mark.parametrize(
    "args, message",
    [
        (["render", "--robot", "kuka", "--out", "x.png"], "known robots: panda, ur5e, fetch, ur5e_robotiq"),
        (["render", "--robot", "ur5e", "--q", "1,2", "--out", "x.png"], "6 planning joints"),
        (["render", "--robot", "ur5e", "--q", "1,2,3,4,5,nan", "--out", "x.png"], "NaN"),
        (["render", "--robot", "ur5e", "--q", "1,a,3", "--out", "x.png"], "comma-separated"),
        (["render", "--robot", "panda", "--q", "0,0,0,0,0,0,0", "--out", "x.png"], "outside its limits"),
        (["render", "--robot", "panda", "--out", "/nonexistent/dir/x.png"], "does not exist"),
        (["render", "--robot", "panda", "--out", "x.gif"], ".png"),
        (["render", "--robot", "panda", "--scene", "/nonexistent.json", "--out", "x.png"], "cannot read"),
        (["render", "--robot", "panda", "--size", "0", "--out", "x.png"], "--size"),
    ],
)
def test_user_errors_are_one_line(tmp_path, args, message):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        rc, out, err = run_cli(*args)
    finally:
        os.chdir(cwd)
    assert rc == 2, (out, err)
    assert "Traceback" not in err
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("vrrt: error:") and message in lines[0], err
    assert not list(tmp_path.glob("*.png"))


def test_invalid_scene_file_for_other_robot(tmp_path):
    scene = tmp_path / "s.json"
    assert main(["scene", "--robot", "panda", "--out", str(scene), "--quiet"]) == 0
    rc, _, err = run_cli("render", "--robot", "fetch", "--scene", str(scene), "--out", str(tmp_path / "x.png"))
    assert rc == 2 and "scene for 'panda'" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    rc, _, err = run_cli("render", "--robot", "fetch", "--scene", str(bad), "--out", str(tmp_path / "x.png"))
    assert rc == 2 and "not valid JSON" in err


def test_vectors_that_start_negative(tmp_path, capsys):
    """argparse takes ``-0.3,...`` for an unknown option; vector flags accept it anyway (also ``--q=``)."""
    from vrrt_jax.cli import join_negative_vectors

    assert join_negative_vectors(["--q", "-0.3,1", "--eye", "-1e-3,2,3", "--out", "-x.png", "--start", "0,1"]) == [
        "--q=-0.3,1", "--eye=-1e-3,2,3", "--out", "-x.png", "--start", "0,1"]
    cam = tmp_path / "c.json"
    assert main(["camera", "--robot", "ur5e", "--eye", "-1.2,-0.8,0.9", "--target", "-0.1,0,0.3", "--width", "32",
                 "--out", str(cam), "--quiet"]) == 0
    assert json.loads(cam.read_text())["T_base_cam"][0][3] == pytest.approx(-1.2)
    out = tmp_path / "r.png"
    assert main(["render", "--robot", "ur5e", "--q", "-0.3,-1,1,0,0,0", "--camera", str(cam), "--out", str(out),
                 "--quiet"]) == 0
    assert iio.imread(out).shape == (32, 32, 3)


def test_plan_goal_views_masks_and_backgrounds(tmp_path):
    """What ``vrrt plan`` makes of its per-view flags before planning: each --goal-image with its
    --camera, a --background image per view (composited under the render) or one
    --background-color, and --mask cutting each photo out onto that background."""
    from vrrt_jax.cli import build_parser, goal_views, join_negative_vectors
    from vrrt_jax.render.objective import cut_out
    from vrrt_jax.robots import get_robot

    robot = get_robot("ur5e")
    rng = np.random.default_rng(0)
    paths = {}
    for name in ("a", "b"):
        assert main(["camera", "--robot", "ur5e", "--eye", "1.2,-0.4,0.8" if name == "a" else "-0.3,1.1,0.7",
                     "--target", "0,0,0.3", "--width", "24", "--height", "16", "--out", str(tmp_path / f"{name}.json"),
                     "--quiet"]) == 0
        for kind, shape in (("goal", (16, 24, 3)), ("bg", (16, 24, 3)), ("mask", (16, 24))):
            img = rng.integers(0, 256, shape, dtype=np.uint8)
            if kind == "mask":
                img = np.where(img > 127, 255, 0).astype(np.uint8)
            iio.imwrite(tmp_path / f"{kind}_{name}.png", img)
            paths[kind, name] = str(tmp_path / f"{kind}_{name}.png")

    def views(*extra):
        argv = ["plan", "--robot", "ur5e", "--out", str(tmp_path / "o")]
        for name in ("a", "b"):
            argv += ["--goal-image", paths["goal", name], "--camera", str(tmp_path / f"{name}.json")]
        return goal_views(build_parser().parse_args(join_negative_vectors([*argv, *extra])), robot)

    bg_args = [a for n in ("a", "b") for a in ("--background", paths["bg", n])]
    goals, cameras, background, mask, info = views(*bg_args)
    assert goals.shape == (2, 16, 24, 3) and mask is None and [(c.width, c.height) for c in cameras] == [(24, 16)] * 2
    assert not np.allclose(cameras[0].T_cam_world, cameras[1].T_cam_world)
    np.testing.assert_allclose(background, np.stack([iio.imread(paths["bg", n]) for n in ("a", "b")]) / 255, atol=1e-6)
    assert [v["background"] for v in info] == [paths["bg", "a"], paths["bg", "b"]]

    mask_args = [a for n in ("a", "b") for a in ("--mask", paths["mask", n])]
    goals, _, background, mask, info = views(*mask_args, "--background-color", "0,0.5,1")
    np.testing.assert_array_equal(background, [0.0, 0.5, 1.0])
    m = np.stack([iio.imread(paths["mask", n]) > 127 for n in ("a", "b")])
    np.testing.assert_array_equal(mask > 0.5, m)
    target = cut_out(goals, mask, background)
    np.testing.assert_allclose(target[m], goals[m])
    np.testing.assert_allclose(target[~m], np.broadcast_to([0.0, 0.5, 1.0], target[~m].shape))
    assert [v["mask"] for v in info] == [paths["mask", "a"], paths["mask", "b"]]


def test_demo_plans_with_the_model_and_cameras_it_is_given(tmp_path, monkeypatch):
    """``vrrt demo --model FILE`` hands that checkpoint's Gaussians to the demo's planner, ``--views N``
    gives it N cameras (the demo itself is the benchmark ``demo_rate.py``; here its planner is only built)."""
    from vrrt_jax import demo
    from vrrt_jax.models import load_shipped
    from vrrt_jax.render import checkpoint
    from vrrt_jax.robots import get_robot

    robot = get_robot("panda")
    shipped = load_shipped(robot)
    moved = dataclasses.replace(shipped, means=shipped.means + 0.01)
    path = checkpoint.save(str(tmp_path / "moved.npz"), moved, {}, robot=robot)
    seen = {}

    def planner_only(robot_name, *, gaussians=None, settings=None, size=None, **kw):
        planner = demo.demo_planner(get_robot(robot_name), settings or demo.default_settings(size, robot_name),
                                    gaussians)
        seen["means"] = np.asarray(planner.gaussians.means)
        seen["views"] = len(planner.cameras)
        return {"out": kw["out_dir"]}

    monkeypatch.setattr(demo, "run_demo", planner_only)
    monkeypatch.setattr("vrrt_jax.cli.report", lambda args, summary: None)
    assert main(["demo", "--model", path, "--out", str(tmp_path / "d"), "--quiet"]) == 0
    np.testing.assert_allclose(seen["means"], np.asarray(shipped.means) + 0.01, atol=1e-6)
    assert main(["demo", "--out", str(tmp_path / "e"), "--quiet"]) == 0
    np.testing.assert_array_equal(seen["means"], np.asarray(shipped.means))
    assert seen["views"] == 2  # Panda's demo default
    assert main(["demo", "--views", "3", "--out", str(tmp_path / "f"), "--quiet"]) == 0  # cameras on request
    assert seen["views"] == 3


def test_render_supersampled_is_the_renderers(tmp_path):
    """``vrrt render --supersample 3`` writes MuJoCo's supersampled frame (8-bit)."""
    from vrrt_jax.render.mujoco import MujocoRenderer
    from vrrt_jax.robots import get_robot

    robot = get_robot("panda")
    out = tmp_path / "aa.png"
    assert main(["render", "--robot", "panda", "--size", "40", "--supersample", "3", "--out", str(out), "--quiet"]) == 0
    with MujocoRenderer(robot, width=40, height=40, supersample=3) as r:
        frame = r.render(robot.q_start, robot.camera(40), depth=False)
    np.testing.assert_allclose(iio.imread(out)[..., :3] / 255.0, frame.rgb, atol=0.5 / 255 + 1e-6)


def test_an_interrupt_exits_at_once_with_status_130():
    """Ctrl-C does not wait for threads still compiling (the polish compiles in the background)."""
    import subprocess
    import sys
    import time

    script = (
        "import sys, threading, time\n"
        "from vrrt_jax import cli\n"
        "threading.Thread(target=time.sleep, args=(120,)).start()  # a compile that would hold the exit\n"
        "def interrupted(args):\n"
        "    raise KeyboardInterrupt\n"
        "cli.cmd_demo = interrupted\n"
        "sys.exit(cli.main(['--compile-cache', 'off', 'demo']))\n"
    )
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=100)
    assert done.returncode == 130, done.stderr
    assert "vrrt: interrupted" in done.stderr
    assert time.perf_counter() - t0 < 60  # the sleeping thread would hold it 120 s
