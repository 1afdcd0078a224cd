"""`vrrt bench run` end to end on a tiny dataset (2 tasks, 48² goal images, small trees),
resume, and `vrrt bench make-dataset` on a tiny configuration (CPU, real pipeline)."""

import json
import os

import numpy as np
import pytest

from bench_fixtures import SIZE, make_tiny_dataset
from vrrt_jax.cli import main

SMALL = ["capacity=128", "batch_size=8", "frontier_size=16", "rewire_neighbours=2", "history_length=16",
         "shortcut_attempts=4", "max_iterations=8", "patience=5"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("dataset")
    return root, make_tiny_dataset(root)


def bench_run(dataset_dir, out, *extra):
    args = ["bench", "run", "--dataset", str(dataset_dir), "--out", str(out), "--methods", "vrrt",
            "--problems-per-batch", "2", "--json", *sum((["--set", s] for s in SMALL), []), *extra]
    return main(args)


@pytest.mark.slow
def test_run_resume_and_records(dataset, tmp_path, capsys):
    from vrrt_jax.render.mujoco import MujocoRenderer
    from vrrt_jax.io import read_image
    from vrrt_jax.bench.metrics import psnr
    from vrrt_jax.robots import get_robot

    root, tasks = dataset
    out = tmp_path / "runs.jsonl"
    # 1. one task (padded to a batch of 2: the compilation is reused below)
    assert bench_run(root, out, "--tasks", tasks[0].task_id) == 0
    s1 = json.loads(capsys.readouterr().out)
    assert s1["ran"] == 1 and s1["skipped_done"] == 0 and s1["remaining"] == 0
    first = out.read_text()
    assert len(first.splitlines()) == 1
    # 2. all tasks: the finished one is skipped, the file only grows
    assert bench_run(root, out) == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["ran"] == 1 and s2["skipped_done"] == 1
    text = out.read_text()
    assert text.startswith(first) and len(text.splitlines()) == 2
    # 3. nothing left: the file is untouched
    assert bench_run(root, out) == 0
    assert json.loads(capsys.readouterr().out)["ran"] == 0 and out.read_text() == text
    # 4. other settings into the same file: refused, naming --out
    assert bench_run(root, out, "--set", "alpha=0.02") == 2
    assert "--out" in capsys.readouterr().err and out.read_text() == text

    robot = get_robot("ur5e")
    records = [json.loads(line) for line in text.splitlines()]
    assert [r["task_id"] for r in records] == [t.task_id for t in tasks]
    for r, t in zip(records, tasks):
        assert r["schema"] == "vrrt-bench-run/1" and r["method"] == "vrrt" and r["robot"] == "ur5e"
        assert r["stop_reason"] in ("converged", "max_iterations", "capacity") and 1 <= r["iterations"] <= 8
        assert 1 <= r["n_nodes"] <= 128 and r["seconds"] > 0 and r["compile_seconds"] >= 0
        q = np.asarray(r["final_q"])
        assert q.shape == (6,) and np.all(q >= robot.lower) and np.all(q <= robot.upper)
        err = float(np.mean(np.abs(q - np.asarray(t.q_goal))))
        assert r["mean_joint_error"] == pytest.approx(err)
        assert r["success"] == (r["path_free"] and err < 0.05)
        assert not r["path_free"] or r["path_free_mujoco"]  # the checker is conservative
        assert r["path_length"] >= float(np.linalg.norm(q - robot.q_start)) - 1e-4
        # the final q's MuJoCo render against the goal image gives the recorded PSNR
        goal = read_image(str(root / "ur5e" / t.image))
        with MujocoRenderer(robot, None, width=SIZE, height=SIZE) as mj:
            rgb = mj.render(q, robot.camera(SIZE), depth=False).rgb
        assert r["psnr_mujoco"] == pytest.approx(psnr(rgb, goal), abs=1e-3)
        assert 10 < r["psnr"] < 60 and 10 < r["psnr_mujoco"] < 60
        assert r["settings"]["config"]["capacity"] == 128 and r["settings_hash"] == records[0]["settings_hash"]
        # Anytime record: checkpoints the run reached, then its stop, whose answer is the final one.
        a = r["anytime"]
        assert a["iteration"][-1] == r["iterations"] and a["error"][-1] == pytest.approx(err, rel=1e-5)
        assert a["loss"][-1] == pytest.approx(r["final_loss"], rel=1e-5)
        assert all(t in (25, 50, 100, 200, 400, 800, 1600) for t in a["iteration"][:-1])
        assert np.all(np.diff(a["seconds"]) >= 0) and a["seconds"][-1] <= r["seconds"] + 1e-9
        # Every change of the best node, from the root on: losses fall, the last is the final node.
        ch = r["changes"]
        assert ch[0][0] == 0 and np.all(np.diff([c[1] for c in ch]) < 0) and ch[-1][2] == pytest.approx(err, rel=1e-5)
        # Failure class from the loss at the true goal (rendered by the same objective).
        assert r["psnr"] == pytest.approx(-10 * np.log10(r["final_mse"]), abs=1e-6)
        assert r["final_mse"] == pytest.approx(r["final_loss"], rel=1e-4)
        if r["success"]:
            assert r["failure"] is None
        else:
            assert r["failure"] == ("collision" if not r["path_free"] else
                                    "model" if r["goal_mse"] > r["final_mse"] else "search")
    assert records[0]["batch_problems"] == 1 and records[1]["batch_problems"] == 1
    meta = json.loads((tmp_path / "runs.meta.json").read_text())
    assert meta["methods"][records[0]["settings_hash"]]["settings"]["params"]["alpha"] == 0.04
    assert len(meta["runs"]) == 4 - 1 and meta["runs"][0]["device"]["platform"] == "cpu"  # refused run not stamped

    # 5. seeded: a fresh file plans both tasks in one batch, with the same results
    out2 = tmp_path / "again.jsonl"
    assert bench_run(root, out2, "--no-mujoco-check") == 0
    capsys.readouterr()
    again = [json.loads(line) for line in out2.read_text().splitlines()]
    for a, b in zip(records, again):
        np.testing.assert_allclose(a["final_q"], b["final_q"], atol=1e-6)
        assert a["iterations"] == b["iterations"] and a["n_nodes"] == b["n_nodes"]
        assert "path_free_mujoco" not in b and b["batch_problems"] == 2
    # and the report reads it
    assert main(["bench", "report", "--results", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ur5e"]["vrrt"]["0.5"]["n"] == 2


@pytest.mark.slow
def test_polish_row_shares_the_search_and_records_the_refinement(dataset, tmp_path, capsys):
    """Our extension (vRRT + polish at 2x) is its own method: the same tree as vRRT, then the polish."""
    root, tasks = dataset
    out = tmp_path / "polish.jsonl"
    assert bench_run(root, out, "--methods", "vrrt,vrrt_polish2x", "--no-mujoco-check", "--set",
                     "stop_tolerance=-1") == 0
    capsys.readouterr()
    records = [json.loads(line) for line in out.read_text().splitlines()]
    by = {(r["task_id"], r["method"]): r for r in records}
    for t in tasks:
        plain, polished = by[(t.task_id, "vrrt")], by[(t.task_id, "vrrt_polish2x")]
        assert "refinement" not in plain and polished["refinement"]["factor"] == 2
        assert polished["n_nodes"] == plain["n_nodes"] and polished["iterations"] == plain["iterations"]
        assert polished["changes"] == plain["changes"]  # the same search
        assert polished["search_mean_joint_error"] == pytest.approx(plain["mean_joint_error"], rel=1e-6, abs=1e-9)
        ref = polished["refinement"]
        assert ref["loss"] <= ref["loss_before"] and (ref["accepted"] or ref["moved"] == 0.0)
        if not ref["accepted"] and ref["node"] == ref["search_best_node"]:
            assert polished["final_q"] == pytest.approx(plain["final_q"], abs=1e-6)
        assert polished["settings_hash"] != plain["settings_hash"]
    assert main(["bench", "report", "--results", str(out)]) == 0
    report = capsys.readouterr().out
    assert "vRRT + polish at 2x size (ours, not the paper's)" in report


@pytest.mark.slow
def test_make_dataset_tiny(tmp_path, capsys):
    from vrrt_jax.bench.dataset import load_tasks
    from vrrt_jax.robots import get_robot

    out = tmp_path / "ds"
    args = ["bench", "make-dataset", "--out", str(out), "--robots", "ur5e", "--kinds", "motion", "--bins", "0.5",
            "--tasks-per-bin", "2", "--scenes", "2", "--size", str(SIZE), "--rrt-iterations", "40",
            "--rrt-capacity", "512", "--candidates", "2", "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"] == {"ur5e/motion": 2}
    tasks = load_tasks(str(out))
    robot = get_robot("ur5e")
    assert sorted(t.scene for t in tasks) == ["scenes/scene_0.json", "scenes/scene_1.json"]  # one per scene
    import imageio.v3 as iio

    for t in tasks:
        q = np.asarray(t.q_goal)
        assert 0.25 <= np.linalg.norm(q - robot.q_start) <= 0.75 and t.distance == pytest.approx(np.linalg.norm(q))
        assert np.all(q >= robot.lower) and np.all(q <= robot.upper) and np.all(q != robot.q_start)
        img = iio.imread(out / "ur5e" / t.image)
        assert img.shape == (SIZE, SIZE, 3) and img.std() > 5
        assert t.rrt_path_length >= t.distance - 1e-4
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["settings"]["seed"] == 0 and manifest["counts"] == {"ur5e/motion": 2}
    assert not [p for p in os.listdir(out / "ur5e") if ".tmp" in p]
