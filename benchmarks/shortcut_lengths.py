"""How much path the shortcut removes: one chunk (the rule before 2026-12-23) against ``shortcut_chunks``.

    python benchmarks/shortcut_lengths.py [--robot panda] [--seeds 0-5] [--work DIR]

For each seed the demo plans as ``vrrt demo`` does (its tree kept in
``--work``, reused when there), then the same tree path, root to the answer,
is shortcut three times (PRNG keys 0-2) with each rule inside the demo's
scene, on the planner's collision checker. The straight segment from the
start to the answer is the lower bound (the demo's goals are reachable in a
straight line, so it is also what a perfect shortcut finds). Writes
``benchmarks/results/shortcut_lengths_<device>_<robot>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import default_settings, demo_checker, demo_problem, run_demo
from vrrt_jax.planning.rrt_star import long_segment_free
from vrrt_jax.planning.shortcut import path_length, shortcut
from vrrt_jax.planning.validity import scene_validity
from vrrt_jax.robots import get_robot

ATTEMPTS, KEYS = 100, 3


def tree_path(plan_npz: str) -> np.ndarray:
    """[n, d] the tree path from the root to the node the demo's path ends at."""
    with np.load(plan_npz) as z:
        q, parent, path = z["q"], z["parent"], z["path"]
    node = int(np.argmin(np.abs(q - path[-1]).sum(axis=1)))
    nodes = [node]
    while parent[nodes[-1]] >= 0:
        nodes.append(int(parent[nodes[-1]]))
    return q[nodes[::-1]]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="panda")
    p.add_argument("--seeds", default="0-5", help="first-last")
    p.add_argument("--work", help="folder for the demo outputs (default: a temporary one)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    first, last = (int(x) for x in args.seeds.split("-"))
    robot, settings = get_robot(args.robot), default_settings(robot=args.robot)
    config = settings.config
    checker = demo_checker(robot)
    work = args.work or tempfile.mkdtemp(prefix="vrrt_shortcut_")
    meta = stamp({"robot": args.robot, "seeds": args.seeds, "attempts": ATTEMPTS, "keys": KEYS,
                  "shortcut_points": config.shortcut_points, "shortcut_chunks": config.shortcut_chunks,
                  "resolution": float(settings.params.edge_resolution)})
    rows = []
    for seed in range(first, last + 1):
        out = os.path.join(work, f"{args.robot}_{seed}")
        if not os.path.exists(os.path.join(out, "plan.npz")):
            run_demo(args.robot, seed=seed, out_dir=out, progress=False, plots=False, settings=settings)
        raw = tree_path(os.path.join(out, "plan.npz"))
        scene = demo_problem(robot, seed, settings, checker)[0]
        validity = scene_validity(checker, scene, robot)
        padded = np.repeat(raw[-1:], max(1024, len(raw)), axis=0)
        padded[: len(raw)] = raw
        row = dict(seed=seed, nodes=len(raw), tree_path=float(np.linalg.norm(np.diff(raw, axis=0), axis=1).sum()),
                   straight=float(np.linalg.norm(raw[-1] - raw[0])))
        for chunks in (1, config.shortcut_chunks):
            def cut(path, n, key, chunks=chunks):
                check = lambda a, b: long_segment_free(validity.node_free, a, b, config.shortcut_points,  # noqa: E731
                                                       settings.params.edge_resolution, chunks)
                return path_length(*shortcut(path, n, check, ATTEMPTS, key))

            cut = jax.jit(cut)
            row[f"chunks_{chunks}"] = float(np.mean([cut(jnp.asarray(padded), jnp.asarray(len(raw)), jax.random.key(k))
                                                     for k in range(KEYS)]))
        rows.append(row)
        print(json.dumps(row), flush=True)
    c = config.shortcut_chunks
    md = (f"# Shortcut: path length with one chunk against {c} ({args.robot} demo trees)\n\n" + markdown_stamp(meta)
          + f"\n`benchmarks/shortcut_lengths.py`. The same tree path shortcut {ATTEMPTS} attempts, mean over "
            f"{KEYS} keys; segments checked at {config.shortcut_points} points a chunk, "
            f"{float(settings.params.edge_resolution)} rad apart or closer. 'Straight': start to answer.\n\n"
          + markdown_table(["seed", "tree nodes", "tree path (rad)", "1 chunk (rad)", f"{c} chunks (rad)",
                            "straight (rad)"],
                           [[r["seed"], r["nodes"], f"{r['tree_path']:.3f}", f"{r['chunks_1']:.3f}",
                             f"{r[f'chunks_{c}']:.3f}", f"{r['straight']:.3f}"] for r in rows])
          + f"\nMean: 1 chunk {np.mean([r['chunks_1'] for r in rows]):.3f} rad, {c} chunks "
            f"{np.mean([r[f'chunks_{c}'] for r in rows]):.3f} rad, straight {np.mean([r['straight'] for r in rows]):.3f} rad.\n")
    write_results(os.path.join(args.out, f"shortcut_lengths_{device_name()}_{args.robot}"), {**meta, "runs": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
