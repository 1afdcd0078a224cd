"""The program store: keys that change with everything that fixes a program, and a second process
that plans from stored programs, without tracing, to the same answer."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vrrt_jax import program_store
from vrrt_jax.planning.vrrt import PlannerConfig


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Node:
    x: jax.Array
    table: tuple = dataclasses.field(metadata=dict(static=True))


def _key(config=PlannerConfig(), x=None, table=(1, 2)):
    x = jnp.zeros(3, jnp.float32) if x is None else x
    return program_store.fingerprint("advance", (config,), (_Node(x, table), jnp.int32(0)))


def test_keys_change_with_what_fixes_the_program():
    base = _key()
    assert _key() == base  # deterministic
    assert _key(config=PlannerConfig(batch_size=16)) != base  # a static argument
    assert _key(x=jnp.zeros(4, jnp.float32)) != base  # a shape
    assert _key(x=jnp.zeros(3, jnp.int32)) != base  # a dtype
    assert _key(table=(1, 3)) != base  # static metadata in the tree
    assert program_store.fingerprint("finish", (PlannerConfig(),), (_Node(jnp.zeros(3), (1, 2)), jnp.int32(0))) != base
    # The placeholder of a compile and the real array of a call give the same key.
    shape = jax.ShapeDtypeStruct((3,), jnp.float32, sharding=jnp.zeros(3).sharding)
    assert program_store.fingerprint("advance", (PlannerConfig(),), (_Node(shape, (1, 2)), jnp.int32(0))) == base


def test_static_numpy_and_mujoco_models_are_keyed_by_content():
    import mujoco

    def model(size):
        return mujoco.MjModel.from_xml_string(f"<mujoco><worldbody><geom size='{size}'/></worldbody></mujoco>")

    k = lambda aux: program_store.fingerprint("p", (), (_Node(jnp.zeros(2), aux),))  # noqa: E731
    assert k((np.arange(3),)) == k((np.arange(3),))
    assert k((np.arange(3),)) != k((np.arange(1, 4),))
    assert k((model(0.1),)) == k((model(0.1),))  # two compiles of one model
    assert k((model(0.1),)) != k((model(0.2),))


def test_what_cannot_be_described_bypasses_the_store(monkeypatch, tmp_path):
    monkeypatch.setattr(program_store, "_folder", str(tmp_path))

    class Opaque:
        pass

    args = (_Node(jnp.zeros(2), (Opaque(),)),)
    with pytest.raises(program_store.Unfingerprintable):
        program_store.fingerprint("p", (), args)
    assert program_store.key("p", (), args) is None
    assert program_store.key("p", (), (_Node(jnp.zeros(2), (1,)),)) is not None


def test_store_stays_off_beside_jax_persistent_cache(tmp_path):
    # The test session runs with JAX's persistent cache on (conftest): its executables cannot be stored.
    assert jax.config.jax_compilation_cache_dir
    assert program_store.enable(str(tmp_path)) is None and program_store.folder() is None


def test_prune_removes_the_least_recently_used_first(tmp_path):
    for i, name in enumerate(("old", "mid", "new")):
        path = tmp_path / f"{name}.program"
        path.write_bytes(b"x" * 100)
        os.utime(path, (1000 + i, 1000 + i))
    (tmp_path / "other.txt").write_bytes(b"x" * 1000)  # not a program: never counted or removed
    assert program_store.prune(str(tmp_path), 300) == []
    assert program_store.prune(str(tmp_path), 150) == ["old.program", "mid.program"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.program", "other.txt"]


def test_a_damaged_file_is_a_miss_and_is_removed(monkeypatch, tmp_path):
    monkeypatch.setattr(program_store, "_folder", str(tmp_path))
    (tmp_path / "abc.program").write_bytes(b"not a program")
    assert program_store.load("abc", (jnp.zeros(2),)) is None
    assert not (tmp_path / "abc.program").exists()


_PLAN = r"""
import json, sys
import numpy as np
sys.path.insert(0, {tests!r})
from vrrt_jax import api, program_store
assert program_store.enable({store!r}) is not None
from visual_fixtures import SIZE, tiny_planner
if sys.argv[1] == "load":  # nothing may be traced: every program must come from the store
    for name, program in list(api._PROGRAMS.items()):
        class NoTrace:
            def lower(self, *a, name=name):
                raise AssertionError(f"traced {{name}}")
        api._PROGRAMS[name] = NoTrace()
robot, rg, small = tiny_planner()
planner = api.Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE)
goal = np.random.default_rng(0).uniform(0, 1, (2 * SIZE, 2 * SIZE, 3)).astype(np.float32)
out = planner.plan(goal, seed=3)
# Programs compiled after the loads (jaxlib 0.7.0 once lost their kernels once a process had loaded an
# executable: BENCHMARKS.md section 11): the loss and gradient at another size, and small fusions.
program_store.disable()
import jax, jax.numpy as jnp
from visual_fixtures import value_and_grad
other = api.Planner(robot, rg, size=SIZE + 8, config=small.config, params=small.params, checker=small.checker)
loss, grad = value_and_grad(other.problem(goal[: SIZE + 8, : SIZE + 8]).objective, jnp.asarray(out.final_q))
fused = [float(jnp.sum(jax.jit(lambda x, y, i=i: jnp.tanh(x[:, None] + (i + 1) * y[None, :]) ** 2)(
    jnp.linspace(0, 1, 9 + i), jnp.linspace(-1, 1, 5 + i)))) for i in range(20)]
print(json.dumps(dict(q=[float(x) for x in out.final_q], loss=out.final_loss, n=out.n_nodes,
                      path=[[float(x) for x in p] for p in out.path], refined=out.refinement["loss"],
                      later=[float(loss)] + [float(g) for g in grad] + fused)))
"""


def test_a_second_process_plans_from_stored_programs(tmp_path):
    """Stored programs, loaded without tracing, plan exactly as the ones compiled (search and polish),
    and programs compiled after the loads in the same process still run and agree."""
    store = tmp_path / "programs"
    script = tmp_path / "plan.py"
    script.write_text(_PLAN.format(tests=os.path.dirname(__file__), store=str(store)))
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    run = lambda mode: subprocess.run([sys.executable, str(script), mode], env=env, capture_output=True,  # noqa: E731
                                      text=True, timeout=900)
    first = run("save")
    assert first.returncode == 0, first.stderr[-3000:]
    stored = sorted(p.name for p in store.iterdir())
    assert len(stored) == 5 and all(p.endswith(".program") for p in stored), stored  # start ... refine
    second = run("load")
    assert second.returncode == 0, second.stderr[-3000:]
    assert sorted(p.name for p in store.iterdir()) == stored  # nothing new was stored
    a, b = (json.loads(r.stdout.strip().splitlines()[-1]) for r in (first, second))
    assert a == b
