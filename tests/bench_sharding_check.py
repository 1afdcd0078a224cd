"""Plan a batch of cheap problems through the benchmark runner's batched solve
(``runner.make_solve`` + ``runner.Executor``: the code ``vrrt bench run`` uses)
and save every output, for the sharding tests (run as a script in a subprocess).

The problems are those of the runner with a cheap objective and checker: the
"goal image" carries the goal configuration in its pixels and the obstacles
are balls in configuration space (boxes' centres and half sizes), so every
planner kind compiles in seconds on a CPU.

    python tests/bench_sharding_check.py --devices all --out r.npz
    python tests/bench_sharding_check.py --distributed localhost:PORT,2,ID --devices all --out r.npz
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

D = 3
N_BOXES = 2
KINDS = ("vrrt", "dr_robot", "prof_robot", "dr_robot_rrt_star", "rrt_star")
SMALL = {"capacity": 96, "batch_size": 8, "frontier_size": 16, "rewire_neighbours": 2, "history_length": 8,
         "shortcut_attempts": 4, "max_iterations": 12, "patience": 4}


def fake_types():
    import jax
    import jax.numpy as jnp

    @jax.tree_util.register_dataclass
    @dataclasses.dataclass(frozen=True)
    class PixelGoal:
        """goal_rgb [1, 1, D, 3]: channel 0 holds the goal configuration."""

        goal_rgb: jax.Array

        def render(self, q):
            return jnp.broadcast_to(q[None, None, :, None], self.goal_rgb.shape)

        def value(self, q):
            return jnp.mean(jnp.square(q - self.goal_rgb[0, 0, :, 0]))

        def value_and_grad(self, q):
            return jax.value_and_grad(self.value)(q)

    @jax.tree_util.register_dataclass
    @dataclasses.dataclass(frozen=True)
    class BallValidity:
        """Balls in C-space at boxes[0] [n, 3] with radius boxes[1][:, 0]."""

        boxes: tuple
        lower: jax.Array
        upper: jax.Array

        def signed_distance(self, q):
            return jnp.min(jnp.linalg.norm(q[None] - self.boxes[0], axis=-1) - self.boxes[1][:, 0])

        def node_free(self, q):
            return (self.signed_distance(q) > 0) & jnp.all((q >= self.lower) & (q <= self.upper))

    return PixelGoal, BallValidity


def problems(n: int):
    """Host arrays of n problems (``runner.Item`` fields) and the shared template."""
    import jax.numpy as jnp

    from vrrt_jax.bench.runner import Item, Shared, task_key

    PixelGoal, BallValidity = fake_types()
    rng = np.random.default_rng(0)
    lower, upper = -np.pi * np.ones(D, np.float32), np.pi * np.ones(D, np.float32)
    goals = rng.uniform(-1.2, 1.2, (n, D)).astype(np.float32)
    centres = (0.5 * goals[:, None, :] + rng.normal(0, 0.05, (n, N_BOXES, D))).astype(np.float32)
    half = np.full((n, N_BOXES, 3), 0.15, np.float32)
    quat = np.tile(np.array([1, 0, 0, 0], np.float32), (n, N_BOXES, 1))
    items = Item(
        goal_rgb=np.tile(goals[:, None, None, :, None], (1, 1, 1, 1, 3)),
        goal_fine=np.zeros((n, 1, 1, 1, 3), np.float32),  # no polished kind here
        boxes=(centres, half, quat),
        hint=(goals + 0.1).astype(np.float32),
        has_hint=np.arange(n) % 2 == 0,
        target=goals,
        key=np.stack([task_key(f"task-{i}", 0) for i in range(n)]),
    )
    shared = Shared(PixelGoal(jnp.zeros((1, 1, D, 3))), BallValidity((jnp.zeros((N_BOXES, 3)), jnp.ones((N_BOXES, 3)),
                                                                       jnp.zeros((N_BOXES, 4))), jnp.asarray(lower),
                                                                      jnp.asarray(upper)),
                    {}, jnp.zeros(D), jnp.asarray(lower), jnp.asarray(upper))
    return items, shared


def solve_all(devices: str, n: int, batch: int) -> dict:
    """Every kind's outputs for n problems planned in batches of ``batch``."""
    import jax

    from vrrt_jax.bench.methods import METHODS
    from vrrt_jax.bench.runner import Executor, make_solve, method_params

    executor = Executor(devices)
    batch = executor.batch_size(batch)
    items, shared = problems(n)
    shared_d = executor.replicate(shared)
    out = {}
    for kind in KINDS:
        method = METHODS[kind].with_overrides(SMALL)
        params = executor.replicate(method_params(method))
        fn = executor.wrap(make_solve(method))
        rows = []
        for start in range(0, n, batch):
            idx = np.minimum(np.arange(start, start + batch), n - 1)  # pad with the last problem
            lo, hi = executor.local_rows(batch)
            chunk = jax.tree.map(lambda x: x[idx][lo:hi], items)
            res = executor.fetch(fn(shared_d, executor.shard(chunk, batch), params))
            rows.append(jax.tree.map(lambda x: x[: min(batch, n - start)], res))
        for field in rows[0]._fields:
            out[f"{kind}/{field}"] = np.concatenate([np.asarray(getattr(r, field)) for r in rows])
    out["n_devices"] = np.asarray(executor.n_devices)
    out["n_processes"] = np.asarray(jax.process_count())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--devices", default="1")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--distributed", help="COORDINATOR,NUM_PROCESSES,PROCESS_ID")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    sys.path.insert(0, os.path.dirname(__file__))
    import jax

    if args.distributed:
        from vrrt_jax.bench.distributed import initialize

        address, n_proc, pid = args.distributed.split(",")
        initialize(address, int(n_proc), int(pid))
    out = solve_all(args.devices, args.n, args.batch)
    if jax.process_index() == 0:
        np.savez(args.out, **out)
    else:  # every process has the gathered results: save them too, to compare
        np.savez(args.out.replace(".npz", f".p{jax.process_index()}.npz"), **out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
