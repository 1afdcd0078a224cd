"""Benchmark methods, metrics, report tables and JSON, CLI errors (cheap: no planning)."""

import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from vrrt_jax.bench import methods as M
from vrrt_jax import metrics as vm
from vrrt_jax.bench import metrics, paper, report
from vrrt_jax.bench.results import SCHEMA, ResultsFile, read_results
from vrrt_jax.bench.runner import hint_for, task_key
from vrrt_jax.cli import main


# ------------------------------------------------------------------ methods


def test_registry_has_paper_methods_and_groups():
    for name in ("vrrt", "dr_robot", "prof_robot", "dr_robot_rrt_star", "rrt_star_to_vrrt"):
        assert name in M.METHODS
    assert [m.name for m in M.resolve_methods("table1")] == list(M.TABLE1_METHODS)
    # every method a table row names exists, and every paper row has a method
    for rows in (M.R_ROWS, M.ETA_ROWS, M.S1_ROWS, M.S2_ROWS, M.BETA_ROWS, M.HINT_ROWS, M.S3_ROWS):
        for name, _ in rows:
            assert name in M.METHODS, name
    for table in (paper.TABLE5, paper.TABLE_S1, paper.TABLE_S2, paper.TABLE_BETA):
        for name, row in table.items():
            assert name in M.METHODS and len(row) == 6
    # resolved settings differ exactly where the ablation says
    assert M.METHODS["vrrt_r0.1"].planner_params().explore_ratio == 0.1
    assert M.METHODS["vrrt_eta0.0"].planner_params().frontier_ratio == 0.0
    assert M.METHODS["vrrt_topk"].planner_config().frontier_strategy == "topk"
    assert M.METHODS["vrrt_lion"].planner_config().optimizer == "lion"
    b = M.METHODS["vrrt_b1_0.99_b2_0.9"].planner_params()
    assert (b.beta1, b.beta2) == (0.99, 0.9)
    assert M.METHODS["prof_robot"].descent_params().collision_weight > 0
    assert M.METHODS["dr_robot"].descent_params().collision_weight == 0
    assert M.METHODS["vrrt_hint0.15"].hint_noise == 0.15 and M.METHODS["vrrt_hint0.15"].planner_params().hint_ratio > 0
    # traced-only ablations share vRRT's static config (one compilation)
    from vrrt_jax.bench.kinds import compile_key

    assert compile_key(M.METHODS["vrrt_r0.9"]) == compile_key(M.METHODS["vrrt"]) == compile_key(M.METHODS["vrrt_hint0.05"])
    assert compile_key(M.METHODS["vrrt_uniform"]) != compile_key(M.METHODS["vrrt"])


def test_overrides_route_to_groups_and_errors_name_the_setting():
    m = M.METHODS["dr_robot_rrt_star"].with_overrides({"max_iterations": 7, "capacity": 256, "rrt.goal_loss": 0.01})
    assert m.descent_params().max_iterations == 7 and m.rrt_params().max_iterations == 7
    assert m.planner_config().capacity == 256 and m.rrt_params().goal_loss == 0.01
    d = M.METHODS["dr_robot"].with_overrides({"capacity": 256, "learning_rate": 0.1})
    assert "config" not in d.settings() and d.descent_params().learning_rate == 0.1
    v = M.METHODS["vrrt"].with_overrides({"learning_rate": 0.1, "alpha": 0.02})  # descent field: ignored by vrrt
    assert v.planner_params().alpha == 0.02 and not v.descent
    assert v.settings_hash() != M.METHODS["vrrt"].settings_hash()
    # Rendering fewer nodes at once changes memory, not results: the same settings, a run can resume.
    chunked = M.METHODS["vrrt"].with_overrides({"render_chunk": 8})
    assert chunked.planner_config().render_chunk == 8 and "render_chunk" not in chunked.settings()["config"]
    assert chunked.settings_hash() == M.METHODS["vrrt"].settings_hash()
    # An extension at its off value is the plain planner: not recorded, the same hash; on, recorded.
    off = M.METHODS["vrrt"].with_overrides({"frontier_candidates": 0, "frontier_separation": 0.0})
    assert off.settings_hash() == M.METHODS["vrrt"].settings_hash()
    on = M.METHODS["vrrt"].with_overrides({"frontier_candidates": 512, "frontier_separation": 0.2})
    assert on.settings()["config"]["frontier_candidates"] == 512 and on.settings()["params"]["frontier_separation"] == 0.2
    # The long shortcut is recorded; one chunk (the shortcut before it) is not, so earlier runs resume with it.
    assert M.METHODS["vrrt"].settings()["config"]["shortcut_chunks"] == 16
    old = M.METHODS["vrrt"].with_overrides({"shortcut_chunks": 1})
    assert "shortcut_chunks" not in old.settings()["config"] and old.settings_hash() != M.METHODS["vrrt"].settings_hash()
    # The jumps' fields are recorded only while jumps are on (their radius and edge points mean nothing off).
    assert "jump_radius" not in M.METHODS["vrrt"].settings()["params"]
    assert "jump_points" not in M.METHODS["vrrt"].settings()["config"]
    assert M.METHODS["vrrt"].with_overrides({"jump_radius": 1.0}).settings_hash() == M.METHODS["vrrt"].settings_hash()
    jumps = M.METHODS["vrrt"].with_overrides({"joint_jumps": 2}).settings()
    assert jumps["config"]["joint_jumps"] == 2 and jumps["config"]["jump_points"] == 316
    assert jumps["params"]["jump_radius"] > 3.14
    with pytest.raises(ValueError, match="--set: unknown setting 'capacty'"):
        M.METHODS["vrrt"].with_overrides({"capacty": 3})
    with pytest.raises(ValueError, match="--set: unknown setting 'params.capacity'"):
        M.METHODS["vrrt"].with_overrides({"params.capacity": 3})
    with pytest.raises(ValueError, match="unknown method 'vrt'"):
        M.resolve_methods("vrrt,vrt")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        M.parse_overrides(["capacity"])
    assert M.parse_overrides(["capacity=64", "frontier_strategy=topk", "alpha=0.5"]) == {
        "capacity": 64, "frontier_strategy": "topk", "alpha": 0.5}


@pytest.mark.parametrize("mu", [0.5, 0.9])
def test_momentum_ablation_steps_as_the_papers_moving_average(mu):
    """Tab. S2's momentum is u <- mu u + (1 - mu) g, q <- q - alpha u (Eq. S1); the
    registered method (optax.trace with alpha (1 - mu)) must take the same steps."""
    from vrrt_jax.planning import optimizers

    m = M.METHODS[f"vrrt_momentum{mu:g}"]
    params = m.planner_params().as_arrays()
    name = m.planner_config().optimizer
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.normal(size=4), jnp.float32)
    state = optimizers.init_state(name, params, q)
    q_ref, u = np.asarray(q, np.float64), np.zeros(4)
    for _ in range(6):
        g = rng.normal(size=4)
        q, state = optimizers.step(name, params, state, jnp.asarray(g, jnp.float32), q)
        u = mu * u + (1 - mu) * g
        q_ref = q_ref - 0.04 * u
        np.testing.assert_allclose(np.asarray(q), q_ref, rtol=1e-5, atol=1e-6)


def test_task_keys_and_hints_are_deterministic():
    from vrrt_jax.bench.dataset import Task

    assert np.array_equal(task_key("a", 0), task_key("a", 0))
    assert not np.array_equal(task_key("a", 0), task_key("b", 0))
    assert not np.array_equal(task_key("a", 0), task_key("a", 1))
    t = Task("ur5e-motion-b0.5-0000", "ur5e", "motion", None, 0.5, 0.5, (0.0,) * 6, (0.1,) * 6, "x.png", 48, 0.5)
    h1, h2 = hint_for(t, 0, 0.05), hint_for(t, 0, 0.10)
    np.testing.assert_allclose(h2 - 0.1, 2 * (h1 - 0.1))  # same noise direction, scaled
    assert np.std(hint_for(t, 0, 0.2) - 0.1) > 0.01 and not np.allclose(hint_for(t, 1, 0.05), h1)


# ------------------------------------------------------------------ metrics


def test_psnr_and_success():
    a = np.zeros((4, 4, 3))
    b = np.full((4, 4, 3), 0.1)
    assert vm.psnr(a, b) == pytest.approx(20.0)
    assert vm.psnr(a, a) == vm.PSNR_CAP
    with pytest.raises(ValueError, match="shapes"):
        vm.psnr(a, b[:2])
    assert vm.mean_joint_error([0, 0.1], [0.1, 0.0]) == pytest.approx(0.1)
    assert vm.is_success(True, 0.049) and not vm.is_success(True, 0.05) and not vm.is_success(False, 0.0)
    # The traced PSNR (the Gaussian fit's training metric) is the host one, capped the same way.
    for mse in (1e-2, 3.7e-4, 1e-12):
        assert float(vm.traced_psnr_from_mse(jnp.float32(mse))) == pytest.approx(vm.psnr_from_mse(mse), abs=1e-4)


def rec(task, method, bin_, success, seconds=1.0, pl=1.0, robot="ur5e", kind="motion", seed=0, **kw):
    return {"schema": SCHEMA, "task_id": task, "robot": robot, "kind": kind, "bin": bin_, "method": method,
            "seed": seed, "success": success, "seconds": seconds, "path_length": pl, "mean_joint_error": 0.0,
            "psnr": 30.0, "device": "cpu", **kw}


def synthetic_records():
    r = [
        # vRRT, bin 0.5: 2 of 4 succeed (times 2, 4; PL 0.5, 0.7); failures' time/PL must not count
        rec("t0", "vrrt", 0.5, True, 2.0, 0.5), rec("t1", "vrrt", 0.5, True, 4.0, 0.7),
        rec("t2", "vrrt", 0.5, False, 10.0, 3.0), rec("t3", "vrrt", 0.5, False, 10.0, 3.0),
        # bin 1.0: 1 of 2 (time 6, PL 1.2)
        rec("t4", "vrrt", 1.0, True, 6.0, 1.2), rec("t5", "vrrt", 1.0, False, 1.0, 1.0),
        # Dr.Robot: no success
        rec("t0", "dr_robot", 0.5, False), rec("t1", "dr_robot", 0.5, False),
        # pose reconstruction (Tab. 2)
        rec("p0", "vrrt", 0.5, True, kind="pose", mean_joint_error=0.01, psnr=31.0, psnr_mujoco=29.0),
        rec("p1", "vrrt", 0.5, False, kind="pose", mean_joint_error=0.09, psnr=27.0, psnr_mujoco=25.0),
        # Tab. S3: RRT* to vRRT's goals: t0 (vRRT success, reached), t2 (vRRT failed), t1 (not reached)
        rec("t0", "rrt_star_to_vrrt", 0.5, True, pl=0.55, goal_reached=True, source="vrrt"),
        rec("t2", "rrt_star_to_vrrt", 0.5, False, pl=9.0, goal_reached=True, source="vrrt"),
        rec("t1", "rrt_star_to_vrrt", 0.5, False, pl=8.0, goal_reached=False, source="vrrt"),
        # an ablation row
        rec("t0", "vrrt_r0.9", 0.5, False), rec("t1", "vrrt_r0.9", 0.5, True),
    ]
    return r


def write_jsonl(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return str(path)


def test_summary_json_by_hand():
    s = report.tab1_json(synthetic_records())
    assert s == {"ur5e": {
        "dr_robot": {"0.5": {"sr": 0.0, "time_s": None, "pl": None, "n": 2}},
        "rrt_star_to_vrrt": {"0.5": {"sr": pytest.approx(100 / 3), "time_s": 1.0, "pl": 0.55, "n": 3}},
        "vrrt": {"0.5": {"sr": 50.0, "time_s": 3.0, "pl": pytest.approx(0.6), "n": 4},
                 "1.0": {"sr": 50.0, "time_s": 6.0, "pl": 1.2, "n": 2}},
        "vrrt_r0.9": {"0.5": {"sr": 50.0, "time_s": 1.0, "pl": 1.0, "n": 2}},
    }}
    full = metrics.summarize(synthetic_records(), full=True)
    avg = full["ur5e"]["vrrt"]["avg"]  # the paper's Avg.: mean over bins
    assert avg["sr"] == 50.0 and avg["time_s"] == 4.5 and avg["pl"] == pytest.approx(0.9) and avg["n"] == 6


def test_report_tables_by_hand(tmp_path):
    records = synthetic_records()
    text = report.build_report(records)
    assert "| UR5e | Ours (vRRT) | SR | 50.0 | 50.0 | – | – | – | 50.0 | 4/2/0/0/0 |" in text
    assert "| UR5e | Ours (vRRT) | Time | 3.00 | 6.00 | – | – | – | 4.50 | 4/2/0/0/0 |" in text
    assert "| UR5e | Ours (vRRT) | PL | 0.60 | 1.20 | – | – | – | 0.90 | 4/2/0/0/0 |" in text
    assert "| UR5e | Dr.Robot | Time | – | – | – | – | – | – | 2/0/0/0/0 |" in text
    # the paper's numbers sit in their own rows, labelled
    assert "|  |  | SR *paper* | 87.3 | 87.5 | 85.2 | 76.2 | 62.7 | 79.8 |  |" in text
    # Tab. 2: SR, error and PSNR over all pose tasks
    assert "| UR5e | Ours (vRRT) | SR | 50.0 | – | – | – | – | 50.0 | 2/0/0/0/0 |" in text
    assert "| UR5e | Ours (vRRT) | Error | 0.050 | – | – | – | – | 0.050 | 2/0/0/0/0 |" in text
    assert "| UR5e | Ours (vRRT) | PSNR | 29.00 | – | – | – | – | 29.00 | 2/0/0/0/0 |" in text
    assert "| UR5e | Ours (vRRT) | PSNR (MuJoCo) | 27.00 |" in text
    # Tab. S3: only t0 counts (vRRT succeeded and RRT* reached the goal)
    assert "| UR5e | w/ vRRT goal | 0.55 | – | – | – | – | 0.55 | 1/0/0/0/0 |" in text
    # the r ablation appears (a non-default row exists), Tab. S2 does not
    assert "| r = 0.9 | SR | 50.0 |" in text and "Tab. S2" not in text
    files = report.write_plots(records, str(tmp_path))
    names = sorted(os.path.basename(f) for f in files)
    assert names == ["sr_by_bin_motion_ur5e.png", "sr_by_bin_pose_ur5e.png", "sr_by_bin_r_ur5e.png"]
    assert all(os.path.getsize(f) > 1000 for f in files)


def test_report_names_and_orders_the_gripper_ur5e_after_the_bare_one():
    """ur5e_robotiq (no paper numbers) is labelled and listed between the bare UR5e and Fetch, not
    sorted after Fetch under its raw name."""
    records = [rec("t0", "vrrt", 0.5, True, robot=r) for r in ("fetch", "ur5e_robotiq", "ur5e")]
    text = report.build_report(records)
    rows = [l for l in text.splitlines() if l.startswith("| ") and "| Ours (vRRT) | SR |" in l]
    assert [l.split(" | ")[0] for l in rows[:3]] == ["| UR5e", "| UR5e + 2F-85", "| Fetch"], rows


def test_report_reads_folders_and_drops_duplicates(tmp_path):
    a = synthetic_records()
    write_jsonl(tmp_path / "a.jsonl", a)
    newer = dict(a[2], success=True, seconds=8.0, pl=0.2)  # t2 vrrt rerun elsewhere: replaces the older one
    write_jsonl(tmp_path / "sub_b.jsonl", [newer])
    (tmp_path / "other.jsonl").write_text('{"not": "ours"}\n')  # other JSONL files are ignored
    records, notes = report.load_records([str(tmp_path)])
    assert notes["duplicates_dropped"] == 1 and len(records) == len(a)
    assert metrics.summarize(records)["ur5e"]["vrrt"]["0.5"]["sr"] == 75.0
    with pytest.raises(ValueError, match="--results: .* does not exist"):
        report.load_records([str(tmp_path / "nope")])
    with pytest.raises(ValueError, match="not a vrrt-bench-run/1 results file"):
        report.load_records([str(tmp_path / "other.jsonl")])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no vrrt-bench-run/1 results files"):
        report.load_records([str(empty)])


def test_report_cli(tmp_path, capsys):
    path = write_jsonl(tmp_path / "r.jsonl", synthetic_records())
    assert main(["bench", "report", "--results", path, "--json", "--compact"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ur5e"]["vrrt"]["1.0"] == {"sr": 50.0, "time_s": 6.0, "pl": 1.2, "n": 2}
    assert main(["bench", "report", "--results", path, "--json", "--kind", "pose"]) == 0
    assert json.loads(capsys.readouterr().out)["ur5e"]["vrrt"]["0.5"]["n"] == 2
    assert main(["bench", "report", "--results", path, "--out", str(tmp_path / "rep"), "--quiet"]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.startswith("# vrrt_jax benchmark report") and "Tab. 1" in md
    assert (tmp_path / "rep" / "sr_by_bin_motion_ur5e.png").is_file()


def test_results_file_resume_keys_and_corruption(tmp_path):
    path = tmp_path / "r.jsonl"
    rf = ResultsFile(str(path))
    r = rec("t0", "vrrt", 0.5, True, settings_hash="abc")
    rf.append([r])
    assert read_results(str(path)) == [r]
    rf2 = ResultsFile(str(path))
    assert ("t0", "vrrt", 0) in rf2.done
    rf2.check_settings("vrrt", "ur5e", "abc")
    rf2.check_settings("vrrt", "panda", "xyz")  # hashes are per (method, robot): each robot has its own model
    with pytest.raises(ValueError, match="--out: .* method 'vrrt' on ur5e with other settings"):
        rf2.check_settings("vrrt", "ur5e", "xyz")
    path.write_text(path.read_text() + "{broken\n")
    with pytest.raises(ValueError, match="line 2 is not valid JSON"):
        ResultsFile(str(path))
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]


def test_settings_hash_covers_the_model_content_and_the_mujoco_check(tmp_path):
    """Every input that changes a result changes the hash; the model enters by content, not path."""
    import shutil

    from vrrt_jax.bench.results import model_identity, settings_diff, settings_entry, settings_hash
    from vrrt_jax.bench.runner import RunSpec
    from vrrt_jax.models import shipped_path

    m = M.METHODS["vrrt"]
    spec = RunSpec(dataset=".", out="r.jsonl", methods=(m,))
    shipped = model_identity("ur5e", None)
    assert shipped["shipped"] and shipped["path"] == shipped_path("ur5e") and len(shipped["sha256"]) == 64
    copy = tmp_path / "elsewhere" / "copy.npz"
    copy.parent.mkdir()
    shutil.copyfile(shipped_path("ur5e"), copy)
    given = model_identity("ur5e", str(copy))
    assert given["sha256"] == shipped["sha256"] and not given["shipped"]
    h = settings_hash(m, spec, 48, shipped["sha256"])
    assert settings_hash(m, dataclasses.replace(spec, models={"ur5e": str(copy)}), 48, given["sha256"]) == h
    assert settings_hash(m, spec, 48, model_identity("panda", None)["sha256"]) != h
    assert settings_hash(m, dataclasses.replace(spec, mujoco_check=False), 48, shipped["sha256"]) != h
    assert settings_hash(m, spec, 32, shipped["sha256"]) != h
    # what a refusal names
    a = settings_entry(m, spec, "ur5e", 48, shipped)
    assert settings_diff(a, a) == []
    b = settings_entry(m, dataclasses.replace(spec, mujoco_check=False), "ur5e", 48, {**given, "sha256": "f" * 64})
    assert settings_diff(a, b) == [f"ur5e Gaussian model (--model) sha256 {shipped['sha256'][:12]} (shipped), "
                                   f"now ffffffffffff (copy.npz)", "MuJoCo check (--no-mujoco-check) on, now off"]
    with pytest.raises(ValueError, match=r"--model: cannot read checkpoint '/nonexistent.npz'"):
        model_identity("ur5e", "/nonexistent.npz")


# ------------------------------------------------------------------ CLI errors


@pytest.mark.parametrize("args, message", [
    (["bench", "run", "--dataset", "/nonexistent", "--out", "r.jsonl", "--methods", "vrrt"], "--dataset: folder"),
    (["bench", "run", "--dataset", ".", "--out", "r.json"], "--out: results files are .jsonl"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--methods", "nope"], "--methods: unknown method 'nope'"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--set", "capacty=3"], "--set: unknown setting"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--set", "capacity=-1"], "capacity must be positive"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--problems-per-batch", "0"], "--problems-per-batch"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--kind", "both"], "--kind"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--bins", "x"], "--bins: expected comma-separated"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--robots", "kuka"], "--robots: unknown kuka"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--devices", "99"], "--devices: asked for 99"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--raster", "tile=3"], "--raster"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--methods", "rrt_star_to_vrrt,vrrt"], "list vrrt first"),
    (["bench", "run", "--dataset", ".", "--out", "r.jsonl", "--model", "ur5e=/nonexistent.npz"], "--model: checkpoint"),
    (["bench", "run", "--dataset", ".", "--out", "/nonexistent/r.jsonl", "--methods", "vrrt"], "--out: cannot write"),
    (["bench", "make-dataset", "--out", "/nonexistent/d"], "--out: cannot write"),
    (["bench", "make-dataset", "--out", "d", "--tasks-per-bin", "0"], "--tasks-per-bin"),
    (["bench", "make-dataset", "--out", "d", "--robots", "ur5e,kuka"], "--robots: unknown kuka"),
    (["bench", "make-dataset", "--out", "d", "--kinds", "motion,video"], "--kinds: unknown video"),
    (["bench", "make-dataset", "--out", "d", "--bins", "0.2", "--bin-halfwidth", "0.25"], "--bin-halfwidth"),
    (["bench", "make-dataset", "--out", "d", "--size", "4"], "--size"),
])
def test_bench_cli_errors_are_one_line(tmp_path, capsys, args, message):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        (tmp_path / "ur5e").mkdir()
        (tmp_path / "ur5e" / "tasks.jsonl").write_text(json.dumps({
            "task_id": "ur5e-motion-b0.5-0000", "robot": "ur5e", "kind": "motion", "scene": None, "bin": 0.5,
            "distance": 0.5, "q_start": [0.0] * 6, "q_goal": [0.1] * 6, "image": "images/x.png", "image_size": 48,
            "rrt_path_length": 0.5}) + "\n")
        rc = main(args)
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "r.jsonl").exists()


def test_dataset_scene_quotas():
    from vrrt_jax.bench.dataset import scene_quotas

    assert scene_quotas(100, 6) == [17, 17, 17, 17, 16, 16]
    assert scene_quotas(2, 6) == [1, 1, 0, 0, 0, 0]
    assert sum(scene_quotas(7, 3)) == 7


# ------------------------------------------------------------------ runner pieces (no planning)


def _task(i, bin_=0.5):
    from vrrt_jax.bench.dataset import Task

    return Task(f"ur5e-motion-b{bin_:.1f}-{i:04d}", "ur5e", "motion", "scenes/scene_0.json", bin_, 0.5, (0.0,) * 6,
                (0.1 * (i + 1),) * 6, f"images/{i}.png", 48, 0.5)


def test_plan_jobs_resume_and_recovered_goals(tmp_path):
    """rrt_star_to plans to the source method's recovered final q, only where it exists;
    finished (task, method, seed) are skipped; rrt_star aims at the true goal."""
    from vrrt_jax.bench.runner import RunSpec, plan_jobs

    tasks = [_task(0), _task(1), _task(2)]
    rf = ResultsFile(str(tmp_path / "r.jsonl"))
    rf.append([rec(tasks[0].task_id, "vrrt", 0.5, True, final_q=[0.3] * 6),
               rec(tasks[1].task_id, "vrrt", 0.5, False, final_q=[0.7] * 6),
               rec(tasks[1].task_id, "rrt_star_to_vrrt", 0.5, False, final_q=[0.0] * 6)])
    methods = tuple(M.resolve_methods("vrrt,rrt_star_to_vrrt,rrt_star"))
    spec = RunSpec(dataset=".", out=str(tmp_path / "r.jsonl"), methods=methods, seeds=(0,))
    groups, skipped = plan_jobs(spec, tasks, rf)
    by_method = {g[0].method.name: g for g in groups}
    assert [j.task.task_id for j in by_method["vrrt"]] == [tasks[2].task_id]  # t0, t1 done
    to = by_method["rrt_star_to_vrrt"]
    assert [j.task.task_id for j in to] == [tasks[0].task_id]  # t1 done, t2 has no vRRT result yet
    np.testing.assert_allclose(to[0].target, 0.3)
    assert [j.task.task_id for j in by_method["rrt_star"]] == [t.task_id for t in tasks]
    np.testing.assert_allclose(by_method["rrt_star"][2].target, tasks[2].q_goal)
    assert skipped == {"done": 3, "no_source": 1}


def test_records_of_two_stage_and_recovered_goal_methods():
    import types

    from vrrt_jax.bench.kinds import Out
    from vrrt_jax.bench.runner import Job, RunSpec, _record

    t = _task(0)
    ctx = types.SimpleNamespace(size=48, model={"sha256": "0" * 64, "path": "/m/ur5e.npz", "shipped": False})
    q_goal = np.asarray(t.q_goal)
    path = np.stack([np.zeros(6), q_goal + 0.01, q_goal + 0.01])  # 2 valid points + padding
    out = Out(final_q=q_goal + 0.01, path=path, path_points=np.asarray(2), path_length=np.asarray(0.8),
              final_loss=np.asarray(1e-4), iterations=np.asarray(30), stop_reason=np.asarray(3), n_nodes=np.asarray(50),
              goal_reached=np.asarray(True), stage_q=q_goal + 0.2, trace_q=np.zeros((1, 6)), trace_loss=np.zeros(1),
              trace_points=np.asarray(0), refinement=None)
    m = M.METHODS["dr_robot_rrt_star"]
    spec = RunSpec(dataset=".", out="r.jsonl", methods=(m,), mujoco_check=False)
    mse = 10 ** -3.1  # PSNR 31 dB

    def record(job, free, goal_mse=2 * mse):
        return _record(ctx, spec, job, out, free, mse, goal_mse, None, 2.0, 8.0, 4, 0.0, 0.05, {"device": "cpu"})

    r = record(Job(t, m, 0), True)
    assert r["psnr"] == pytest.approx(31.0) and r["failure"] is None and "anytime" not in r
    assert r["success"] and r["mean_joint_error"] == pytest.approx(0.01) and r["stop_reason"] == "goal_reached"
    assert r["goal_reached"] and r["explicit_goal"] == pytest.approx(list(q_goal + 0.2))
    assert r["stage1_mean_joint_error"] == pytest.approx(0.2) and r["path_points"] == 2
    assert r["seconds"] == 2.0 and r["batch_seconds"] == 8.0 and r["batch_problems"] == 4 and "path_free_mujoco" not in r
    m2 = M.METHODS["rrt_star_to_vrrt"]
    r2 = record(Job(t, m2, 0, np.asarray(q_goal + 0.3, np.float32)), False)
    assert not r2["success"] and r2["source"] == "vrrt" and r2["explicit_goal"] == pytest.approx(list(q_goal + 0.3))
    assert r2["failure"] == "collision"
    # pose tasks succeed on the joint error alone (Tab. 2)
    tp = dataclasses.replace(t, kind="pose", scene=None)
    r3 = record(Job(tp, M.METHODS["vrrt"], 0), False)
    assert r3["success"] and not r3["path_free"] and r3["failure"] is None
    # A free path that ends too far off: the model's fault when the true goal scores worse, else the search's.
    far = out._replace(final_q=q_goal + 0.1)
    for goal_mse, failure in ((2 * mse, "model"), (0.5 * mse, "search")):
        r4 = _record(ctx, spec, Job(t, M.METHODS["dr_robot"], 0), far, True, mse, goal_mse, None, 2.0, 8.0, 4, 0.0,
                     0.05, {})
        assert not r4["success"] and r4["failure"] == failure


def test_resize_image_keeps_content():
    from vrrt_jax.bench.context import resize_image

    img = np.zeros((96, 96, 3), np.float32)
    img[:48] = 1.0
    small = resize_image(img, 48)
    assert small.shape == (48, 48, 3) and small[:24].min() == 1.0 and small[24:].max() == 0.0
    assert resize_image(img, 128).shape == (128, 128, 3)


def test_report_refuses_to_average_runs_of_other_settings(tmp_path):
    a = [dict(r, settings_hash="aaaa") for r in synthetic_records()]
    write_jsonl(tmp_path / "a.jsonl", a)
    other = dict(a[2], task_id="t9", settings_hash="bbbb")  # vrrt on ur5e at another setting (e.g. stop rule)
    write_jsonl(tmp_path / "b.jsonl", [other])
    with pytest.raises(ValueError, match="records of vrrt on ur5e have 2 different settings"):
        report.load_records([str(tmp_path)])
    records, _ = report.load_records([str(tmp_path / "a.jsonl")])  # one setting: fine
    assert len(records) == len(a) and all("_file" not in r for r in records)
