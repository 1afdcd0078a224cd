"""A small plan's result, pinned bit for bit: restructuring code must not change what the planner does.

``Planner.plan`` (search at 16², polish at 32², shipped-style pipeline on the
tiny UR5e of ``visual_fixtures``, one box) is run and its result compared with
``tests/data/pinned_plan.json``: exactly (float32 bits) when this machine's
CPU is the one the pin was made on, else to 1e-5 (XLA's CPU code depends on
the instruction set). Regenerate the pin only for an intended change of
behaviour: ``python tests/test_pinned_plan.py --write`` (and say why in the
commit).
"""

from __future__ import annotations

import json
import os
import platform
import sys

import numpy as np

PIN = os.path.join(os.path.dirname(__file__), "data", "pinned_plan.json")


def cpu_fingerprint() -> str:
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("model name", "flags")):
                    flags += line.split(":", 1)[1].strip() + ";"
                if line.startswith("flags"):
                    break
    except OSError:
        pass
    return f"{platform.machine()}|{flags}"


def run_pinned_plan() -> dict:
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(__file__))
    from visual_fixtures import SIZE, tiny_planner
    from vrrt_jax.api import Planner
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.planning.refine import RefineConfig
    from vrrt_jax.render.gaussians import render_q
    from vrrt_jax.scene import Box, Scene

    robot, rg, small = tiny_planner()
    planner = Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE, refine=RefineConfig(steps=40, learning_rate=3e-3))  # as test_refine: shared programs
    q_goal = np.clip(robot.q_start + np.array([0.15, -0.1, 0.12, 0.05, 0.0, -0.05]), robot.lower, robot.upper)
    goal = np.asarray(render_q(rg, make_kinematics(robot), jnp.asarray(q_goal, jnp.float32), robot.camera(2 * SIZE),
                               jnp.ones(3), planner.raster).rgb)
    scene = Scene(robot.name, (Box((-0.6, -0.5, 0.3), (0.05, 0.05, 0.05)),))
    out = planner.plan(goal, scene=scene, seed=3, true_goal=q_goal)
    r = jax.device_get(out.result)
    bits = lambda a: np.asarray(a, np.float32).view(np.uint32).tolist()  # noqa: E731
    return {
        "path": bits(out.path), "final_q": bits(out.final_q), "final_loss": bits(out.final_loss),
        "tree_q": bits(r.tree.q[: int(r.tree.count)]), "tree_loss": bits(r.tree.loss[: int(r.tree.count)]),
        "tree_parent": np.asarray(r.tree.parent[: int(r.tree.count)]).tolist(),
        "iterations": out.iterations, "n_nodes": out.n_nodes, "stop_reason": out.stop_reason,
        "refinement": {k: v for k, v in out.refinement.items() if k != "seconds"},
    }


def _floats(bits):
    return np.asarray(bits, np.uint32).view(np.float32)


def test_plan_result_is_pinned():
    with open(PIN) as f:
        pin = json.load(f)
    got = run_pinned_plan()
    same_cpu = pin["cpu"] == cpu_fingerprint()
    for key in ("iterations", "n_nodes", "stop_reason", "tree_parent"):
        assert got[key] == pin[key], key
    for key in ("path", "final_q", "final_loss", "tree_q", "tree_loss"):
        if same_cpu:
            assert got[key] == pin[key], f"{key} changed (bit for bit, on the pin's CPU)"
        else:
            np.testing.assert_allclose(_floats(got[key]), _floats(pin[key]), rtol=1e-5, atol=1e-6, err_msg=key)
    for key, value in pin["refinement"].items():
        if isinstance(value, float) and not same_cpu:
            assert got["refinement"][key] == np.float32(value) or abs(got["refinement"][key] - value) <= 1e-5 * max(
                1.0, abs(value)), key
        else:
            assert got["refinement"][key] == value, key


if __name__ == "__main__" and "--write" in sys.argv:
    os.makedirs(os.path.dirname(PIN), exist_ok=True)
    data = dict(run_pinned_plan(), cpu=cpu_fingerprint())
    with open(PIN, "w") as f:
        json.dump(data, f)
    print(f"wrote {PIN}: {data['iterations']} iterations, {data['n_nodes']} nodes, refinement {data['refinement']}")
