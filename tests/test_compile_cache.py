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
    # The render's programs compile in under the 1 s below which the cache keeps nothing on a fast CPU.
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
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


def test_planning_commands_store_programs_instead_of_jax_cache(tmp_path):
    """``vrrt plan`` and ``vrrt demo`` keep the planner's programs in ``programs/`` and leave JAX's cache off
    (an executable JAX loaded from its cache cannot be stored again); with JAX's cache already on
    ($JAX_COMPILATION_CACHE_DIR), they use JAX's cache, in the folder given."""
    code = ("import sys, jax; from vrrt_jax import compile_cache, program_store; "
            "compile_cache.enable(sys.argv[1], planner_programs=True); "
            "print(program_store.folder(), jax.config.jax_compilation_cache_dir)")
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "VRRT_COMPILE_CACHE")}
    cache = str(tmp_path / "c")
    out = subprocess.run([sys.executable, "-c", code, cache], env=env, capture_output=True, text=True, timeout=300)
    assert out.stdout.split() == [os.path.join(cache, "programs"), "None"], out.stderr[-2000:]
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "jax")
    out = subprocess.run([sys.executable, "-c", code, cache], env=env, capture_output=True, text=True, timeout=300)
    assert out.stdout.split() == ["None", cache], out.stderr[-2000:]
