"""Do stored programs change what later programs in the same process compute? (jaxlib 0.7.0 once
lost kernels after a load: BENCHMARKS.md, section 11.)

    python benchmarks/program_store_check.py

Runs one battery in four processes and compares their answers, which must be identical: the store
off; filling an empty store; a store holding only the first planner's 5 programs (loaded, the
other 10 and 40 small fused programs compiled after them); the full store (all 15 loaded). The
battery: the tiny test planner (tests/visual_fixtures.py), two planners of other sizes and robots,
40 small jitted programs with broadcast adds, and the first planner again. About 5 minutes on a
2-core CPU; exits 1 on any difference.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

BATTERY = r"""
import json, sys
import numpy as np
sys.path.insert(0, {tests!r})
import jax, jax.numpy as jnp
from vrrt_jax import api, program_store
if {store!r}:
    assert program_store.enable({store!r}) is not None
from visual_fixtures import SIZE, tiny_planner
from vrrt_jax.render import mesh_init
from vrrt_jax.robots import get_robot
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams

def plan(planner, size, seed):
    goal = np.random.default_rng(seed).uniform(0, 1, (size, size, 3)).astype(np.float32)
    o = planner.plan(goal, seed=seed)
    return dict(q=[float(x) for x in o.final_q], loss=float(o.final_loss), n=int(o.n_nodes),
                refined=float(o.refinement["loss"]))

robot, rg, small = tiny_planner()
out = {{}}
first = api.Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                    refine_size=2 * SIZE)
out["first"] = plan(first, 2 * SIZE, 3)
config = PlannerConfig(capacity=48, batch_size=4, frontier_size=8, history_length=8, shortcut_attempts=3,
                       shortcut_points=8, rewire_neighbours=4)
few = PlannerParams(max_iterations=4)
other_size = api.Planner(robot, rg, size=SIZE + 8, config=config, params=few, refine_size=2 * (SIZE + 8))
out["other_size"] = plan(other_size, 2 * (SIZE + 8), 5)
panda = get_robot("panda")
other_robot = api.Planner(panda, mesh_init.init_from_meshes(panda, 40, 1), size=SIZE, config=config, params=few,
                          refine_size=2 * SIZE)
out["other_robot"] = plan(other_robot, 2 * SIZE, 7)
fused = []
for i in range(40):
    f = jax.jit(lambda x, y, i=i: jnp.sum(jnp.tanh(x[:, None] + y[None, :] * (i + 1)) ** (1 + i % 3), axis=0))
    fused.append(float(jnp.sum(f(jnp.linspace(0, 1, 17 + i), jnp.linspace(-1, 1, 5 + i)))))
out["fused"] = fused
out["first_again"] = plan(first, 2 * SIZE, 4)
print("RESULT " + json.dumps(out))
"""


def run(script: str, store: str, tmp: str, name: str) -> tuple[dict, float]:
    path = os.path.join(tmp, f"{name}.py")
    with open(path, "w") as f:
        f.write(BATTERY.format(tests=os.path.join(os.path.dirname(__file__), "..", "tests"), store=store))
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "VRRT_COMPILE_CACHE")}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, path], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{name} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):]), seconds


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        full, part = os.path.join(tmp, "full"), os.path.join(tmp, "part")
        answers = {}
        answers["store off"] = run(BATTERY, "", tmp, "off")
        answers["filling the store"] = run(BATTERY, full, tmp, "fill")
        programs = sorted(os.listdir(full), key=lambda n: os.path.getmtime(os.path.join(full, n)))
        os.makedirs(part)
        for name in programs[:5]:  # the first planner's, stored first
            shutil.copy(os.path.join(full, name), part)
        answers["5 loaded, the rest compiled after"] = run(BATTERY, part, tmp, "part")
        answers[f"all {len(programs)} loaded"] = run(BATTERY, full, tmp, "all")
    reference = answers["store off"][0]
    same = True
    for name, (answer, seconds) in answers.items():
        ok = answer == reference
        same &= ok
        print(f"{name:40s} {seconds:6.1f} s  {'identical' if ok else 'DIFFERENT'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
