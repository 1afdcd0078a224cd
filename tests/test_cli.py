"""The ``vrrt`` command: outputs and one-line errors with exit status 2."""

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
