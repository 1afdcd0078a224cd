"""The command line's persistent compilation cache: where it goes, how it is turned off, that it is used."""

import os
import subprocess
import sys

from vrrt_jax import compile_cache


def test_resolution_order(monkeypatch, tmp_path):
    for var in ("VRRT_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compile_cache.resolve() == str(tmp_path / "home" / ".cache" / "vrrt_jax" / "jax")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.resolve() == str(tmp_path / "xdg" / "vrrt_jax" / "jax")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jaxdir"))
    assert compile_cache.resolve() == str(tmp_path / "jaxdir")
    monkeypatch.setenv("VRRT_COMPILE_CACHE", str(tmp_path / "env"))
    assert compile_cache.resolve() == str(tmp_path / "env")
    assert compile_cache.resolve(str(tmp_path / "flag")) == str(tmp_path / "flag")
    for off in ("off", "OFF", "none", "0"):
        assert compile_cache.resolve(off) is None
    monkeypatch.setenv("VRRT_COMPILE_CACHE", "off")
    assert compile_cache.resolve() is None
    assert compile_cache.resolve(str(tmp_path / "flag")) == str(tmp_path / "flag")  # the flag wins


def test_unusable_folder_leaves_the_cache_off(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert compile_cache.enable(str(blocker / "cache")) is None
    assert compile_cache.enable(None) is None


def test_a_second_command_finds_its_programs_in_the_cache(tmp_path):
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "VRRT_COMPILE_CACHE")}
    cmd = [sys.executable, "-m", "vrrt_jax.cli", "--compile-cache", str(cache), "render", "--robot", "ur5e",
           "--renderer", "gaussians", "--size", "32", "--quiet"]
    subprocess.run(cmd + ["--out", str(tmp_path / "a.png")], check=True, env=env, capture_output=True, timeout=600)
    entries = sorted(os.listdir(cache))
    assert entries, "the first run wrote no compiled program"
    subprocess.run(cmd + ["--out", str(tmp_path / "b.png")], check=True, env=env, capture_output=True, timeout=600)
    assert sorted(os.listdir(cache)) == entries  # the second compiled nothing new
    off = subprocess.run([sys.executable, "-m", "vrrt_jax.cli", "--compile-cache", "off", "robots"], env=env,
                         capture_output=True, text=True, timeout=600)
    assert off.returncode == 0


def test_program_key_follows_static_arguments_shapes_and_dtypes():
    import jax.numpy as jnp

    from vrrt_jax.planning.vrrt import PlannerConfig

    x = jnp.zeros((3, 2), jnp.float32)
    key = compile_cache.program_key("f", (PlannerConfig(),), (x, {"a": 1.0}))
    assert key == compile_cache.program_key("f", (PlannerConfig(),), (jnp.ones((3, 2)), {"a": 2.0}))  # values: same
    others = [
        compile_cache.program_key("g", (PlannerConfig(),), (x, {"a": 1.0})),
        compile_cache.program_key("f", (PlannerConfig(capacity=128),), (x, {"a": 1.0})),
        compile_cache.program_key("f", (PlannerConfig(),), (jnp.zeros((3, 3)), {"a": 1.0})),
        compile_cache.program_key("f", (PlannerConfig(),), (x.astype(jnp.int32), {"a": 1.0})),
        compile_cache.program_key("f", (PlannerConfig(),), (x, {"b": 1.0})),
    ]
    assert len({key, *others}) == 1 + len(others)


def test_a_new_planner_loads_its_programs_without_tracing(monkeypatch, tmp_path):
    """With the executables on, a second Planner (as a second process would) traces nothing and plans the same.

    The suite's JAX cache (conftest) may already hold these programs: what is kept must still run
    (an executable JAX loaded from its cache would not, ``compile_cache.compile_to_keep``)."""
    import numpy as np
    from test_refine import PLANNER_PROGRAMS, lowerings
    from visual_fixtures import SIZE, tiny_planner

    from vrrt_jax.api import Planner
    from vrrt_jax.planning.refine import RefineConfig
    from vrrt_jax.scene import Box, Scene

    monkeypatch.setattr(compile_cache, "_EXECUTABLES", str(tmp_path / "executables"))
    robot, rg, small = tiny_planner()
    goal = np.random.default_rng(1).uniform(0, 1, (2 * SIZE, 2 * SIZE, 3)).astype(np.float32)
    scene = Scene(robot.name, (Box((-0.8, -0.8, 0.1), (0.05, 0.05, 0.05)),))

    def plan():
        planner = Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                          refine_size=2 * SIZE, refine=RefineConfig(steps=9))  # a polish no other test compiles
        return planner.plan(goal, scene=scene, seed=2, progress=True)

    first = plan()
    kept = sorted(os.listdir(tmp_path / "executables"))
    assert [name.split("-")[0] for name in kept] == sorted(["start", "advance", "finish", "path_free", "refine"])
    with lowerings() as lowered:
        second = plan()
    assert not [name for name in lowered if name.removeprefix("jit(").removesuffix(")") in PLANNER_PROGRAMS], lowered
    assert sorted(os.listdir(tmp_path / "executables")) == kept
    np.testing.assert_array_equal(second.path, first.path)
    assert second.final_loss == first.final_loss and second.iterations == first.iterations
    assert 0 < second.compile_seconds < first.compile_seconds

    # A file that is not an executable is skipped (and replaced), never trusted.
    for name in kept:
        (tmp_path / "executables" / name).write_bytes(b"not a pickle")
    third = plan()
    np.testing.assert_array_equal(third.path, first.path)
