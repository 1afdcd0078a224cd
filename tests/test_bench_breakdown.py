"""The cost-breakdown benchmark (benchmarks/bench_breakdown.py) at a tiny size: 32 px, batch 4, capacity 64."""

import importlib.util
import json
import math
import os
import statistics

import pytest

_PATH = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "bench_breakdown.py")
_spec = importlib.util.spec_from_file_location("bench_breakdown", _PATH)
bench_breakdown = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_breakdown)


@pytest.mark.slow  # compiles the whole planner once, plus each part
def test_breakdown_times_every_part_and_writes_results(tmp_path):
    stem = bench_breakdown.main(["--robots", "panda", "--size", "32", "--batch", "4", "--capacity", "64",
                                 "--iterations", "2", "--repeats", "2", "--plan-repeats", "1",
                                 "--out", str(tmp_path)])
    assert os.path.isfile(stem + ".json") and os.path.isfile(stem + ".md")
    with open(stem + ".json") as f:
        data = json.load(f)
    assert data["settings"]["config"]["batch_size"] == 4 and data["settings"]["size"] == 32
    assert len(data["settings"]["loadavg_start"]) == 3
    (r,) = data["results"]
    assert r["robot"] == "panda" and r["iterations_timed"] == 2

    ms = r["ms_per_iteration"]
    for name in (*bench_breakdown.COMPONENTS, "whole"):
        assert math.isfinite(ms[name]) and ms[name] > 0, (name, ms[name])
    # Each reported time is the one its raw repeats give: a part, the median of its own repeats; the whole
    # iteration, the median plan of --iterations less the median plan of none, per iteration run.
    raw = r["part_repeats_s"]
    assert set(raw) == set(bench_breakdown.COMPONENTS) and all(len(v) == 2 for v in raw.values())
    for name in bench_breakdown.COMPONENTS:
        assert math.isclose(ms[name], 1e3 * statistics.median(raw[name]), rel_tol=1e-9), name
    ps = r["plan_seconds"]
    assert len(ps["repeats_n"]) == len(ps["repeats_zero"]) == 1
    whole = 1e3 * (statistics.median(ps["repeats_n"]) - statistics.median(ps["repeats_zero"])) / r["iterations_timed"]
    assert math.isclose(ms["whole"], whole, rel_tol=1e-9)
    # Shares are of the whole iteration (not of the parts' sum), "other" included.
    share = r["share_percent"]
    assert set(share) == {*bench_breakdown.COMPONENTS, "other"}
    for name in share:
        assert math.isclose(share[name], 100.0 * ms[name] / ms["whole"], rel_tol=1e-9), name

    # the tree the parts ran on was grown by the planner: the root plus kept children of
    # the default 64 // 2 // 4 = 8 fill iterations
    assert r["fill_iterations"] == 8 and 1 < r["tree_count"] <= 1 + 8 * 4
    assert r["checks_per_iteration"] == {"renders": 4, "edges": 4 * 9, "configurations": 4 * 9 * 13}

    mem = r["memory"]
    plan_mem = mem["plan"]
    assert plan_mem is None or all(v is None or (isinstance(v, int) and v >= 0) for v in plan_mem.values())
    for part in mem["parts"].values():
        assert part is None or all(v is None or isinstance(v, int) for v in part.values())
    assert mem["device_peak_bytes"] is None or isinstance(mem["device_peak_bytes"], int)
    # the tree's own bytes: capacity rows of every field plus the count
    assert isinstance(mem["tree_bytes"], int) and mem["tree_bytes"] == sum(mem["tree_bytes_by_field"].values())
    assert mem["tree_bytes_by_field"]["q"] == 64 * 7 * 4 and mem["tree_bytes_by_field"]["count"] == 4

    with open(stem + ".md") as f:
        md = f.read()
    for name in (*bench_breakdown.COMPONENTS, "other", "whole iteration"):
        assert f"| panda | {name}" in md or f"| panda | **{name}**" in md, name
