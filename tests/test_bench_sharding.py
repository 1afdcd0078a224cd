"""Sharding the benchmark's problem batch over devices (issue #9), on the CPU:
4 host devices in one process (``--xla_force_host_platform_device_count``), and two
processes joined by ``jax.distributed`` on this machine. Results must be identical
to the single-device run for the same seeds."""

import json
import os
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
SCRIPTS = os.path.join(HERE, "scripts")  # helper scripts the tests start as subprocesses
SCRIPT = os.path.join(SCRIPTS, "bench_sharding_check.py")


def env_with_devices(n: int) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n}"
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = HERE + os.pathsep + env.get("PYTHONPATH", "")
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def run_ok(cmd, env, timeout=900):
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    return p


def run_two_processes(make_cmd, env, timeout=900):
    """Start processes 0 and 1 of a jax.distributed job; both must succeed.

    make_cmd(i, "localhost:PORT") -> argv; env: a dict, or env(i, "localhost:PORT")
    -> dict. Returns each process's (stdout, stderr).

    Output goes to files, not pipes: a process blocked on a full pipe that nobody
    reads (while we wait on the other one) never reaches the shutdown barrier, and
    jax.distributed then aborts the one that did."""
    addr = f"localhost:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        files = [(open(os.path.join(tmp, f"{i}.out"), "w+"), open(os.path.join(tmp, f"{i}.err"), "w+")) for i in (0, 1)]
        procs = [subprocess.Popen(make_cmd(i, addr), env=env(i, addr) if callable(env) else env, stdout=o, stderr=e,
                                  text=True) for i, (o, e) in zip((0, 1), files)]
        try:
            deadline = time.monotonic() + timeout
            for p in procs:
                p.wait(timeout=max(deadline - time.monotonic(), 1))
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        outs = []
        for o, e in files:
            o.seek(0), e.seek(0)
            outs.append((o.read(), e.read()))
            o.close(), e.close()
    failed = [f"process {i} exited with {p.returncode}:\n{err[-3000:]}" for i, (p, (_, err)) in enumerate(zip(procs, outs))
              if p.returncode != 0]
    assert not failed, "\n\n".join(failed)
    return outs


# The explicit-goal RRT* kinds' final loss (the goal distance of the same final_q) is summed in another
# order when a device holds 2 problems instead of 4: it may differ in its last bit (main's code did too,
# once this check ran). Their plans, and every other output, must be identical.
LAST_BIT = ("dr_robot_rrt_star/final_loss", "rrt_star/final_loss")


def assert_same(a, b, skip=("n_devices", "n_processes")):
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        if k in LAST_BIT:
            np.testing.assert_allclose(a[k], b[k], rtol=2.5e-7, atol=0, err_msg=k)
        elif k not in skip:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Every planner kind on 8 problems, batches of 4, one device."""
    out = str(tmp_path_factory.mktemp("shard") / "single.npz")
    run_ok([sys.executable, SCRIPT, "--devices", "1", "--out", out], env_with_devices(4))
    ref = np.load(out)
    assert int(ref["n_devices"]) == 1
    # the problems are not trivial: the planners do different things on them
    assert len({tuple(np.round(q, 4)) for q in ref["vrrt/final_q"]}) == 8
    assert np.all(ref["dr_robot/iterations"] >= 1)
    return ref


def test_four_devices_match_one(reference, tmp_path):
    # one batch of 8 over 4 devices (2 problems each) vs batches of 4 on one device
    out = str(tmp_path / "four.npz")
    run_ok([sys.executable, SCRIPT, "--devices", "all", "--batch", "8", "--out", out], env_with_devices(4))
    sharded = np.load(out)
    assert int(sharded["n_devices"]) == 4
    assert_same(reference, sharded)


def test_two_processes_with_jax_distributed_match_one_device(reference, tmp_path):
    out = str(tmp_path / "dist.npz")
    run_two_processes(lambda i, addr: [sys.executable, SCRIPT, "--devices", "all", "--distributed", f"{addr},2,{i}",
                                       "--out", out], env_with_devices(2))
    p0, p1 = np.load(out), np.load(out.replace(".npz", ".p1.npz"))
    assert int(p0["n_devices"]) == 4 and int(p0["n_processes"]) == 2
    assert_same(reference, p0)
    assert_same(p0, p1)  # every process has the gathered results


def test_a_process_that_comes_late_still_joins_the_gather():
    # gloo gives up making its context after 30 s: without the barrier in front, process 0 fails
    # ("Gloo context initialization failed", as CI saw when the processes' shares took unequal times)
    outs = run_two_processes(lambda i, addr: [sys.executable, os.path.join(SCRIPTS, "distributed_barrier_check.py"),
                                              "--coordinator", addr, "--process-id", str(i), "--lag", "35"],
                             env_with_devices(1), timeout=300)
    assert [o.strip() for o, _ in outs] == ["0,1", "0,1"]


def test_devices_argument_errors():
    from vrrt_jax.bench.executor import parse_devices

    assert parse_devices("all", 4) == 4 and parse_devices("2", 4) == 2
    with pytest.raises(ValueError, match="--devices: asked for 5"):
        parse_devices("5", 4)
    with pytest.raises(ValueError, match="--devices: expected 'all' or a number"):
        parse_devices("many", 4)


# ------------------------------------------------- the real command (slow: two processes compile Dr.Robot)

RUN = ["bench", "run", "--methods", "dr_robot", "--problems-per-batch", "4", "--no-mujoco-check", "--json",
       "--set", "max_iterations=6", "--set", "patience=3"]


@pytest.mark.slow
def test_vrrt_bench_run_distributed_two_processes(tmp_path):
    """`vrrt bench run --distributed --devices all` in two processes of two devices each: one batch
    over 4 devices, process 0 alone writes, and a rerun finds nothing left (jobs broadcast from process 0)."""
    from bench_fixtures import make_tiny_dataset

    data = tmp_path / "data"
    tasks = make_tiny_dataset(data)
    out = str(tmp_path / "dist.jsonl")

    def launch():
        outs = run_two_processes(
            lambda i, addr: [sys.executable, "-m", "vrrt_jax.cli", *RUN, "--dataset",
                             str(data), "--devices", "all", "--distributed", "--out", out],
            lambda i, addr: dict(env_with_devices(2), VRRT_COORDINATOR=addr, VRRT_NUM_PROCESSES="2",
                                 VRRT_PROCESS_ID=str(i)),
            timeout=1200)
        return [json.loads(o) for o, _ in outs]

    s0, s1 = launch()
    assert s0["n_devices"] == s1["n_devices"] == 4 and s0["batch"] == 4
    assert s0["ran"] == s1["ran"] == 2 and s0["methods"]["dr_robot"]["n"] == 2 and not s1["methods"]  # 0 writes
    records = [json.loads(line) for line in open(out)]
    assert [r["task_id"] for r in records] == [t.task_id for t in tasks]
    for r, t in zip(records, tasks):
        assert r["n_devices"] == 4 and r["method"] == "dr_robot" and 1 <= r["iterations"] <= 6
        assert r["mean_joint_error"] == pytest.approx(float(np.mean(np.abs(np.asarray(r["final_q"]) - t.q_goal))))
    assert [p for p in os.listdir(tmp_path) if p.endswith(".jsonl")] == ["dist.jsonl"]
    text = open(out).read()
    s0, s1 = launch()  # resume: both processes agree that nothing is left
    assert s0["ran"] == s1["ran"] == 0 and s0["skipped_done"] == 2 and open(out).read() == text
