"""Problems per hour of the benchmark runner on 1, 2, 4, 8 local devices (issue #9).

Strong scaling: the same ``--problems`` dataset tasks are planned by each
device count, in batches of ``--per-device`` problems per device, with the
runner's own batched solve (``kinds.make_solve`` + ``executor.Executor``:
``jit(vmap)`` on one device, ``shard_map`` over a 1-D ``("problems",)`` mesh
on several). Compilation is timed apart; the throughput is
``problems * 3600 / planning seconds`` (host-side result checks excluded). A
batch takes as long as its slowest problem, so per-device batches of the
same size on more devices give near-linear scaling only if the problems'
planning times are similar; the table shows the measured efficiency. Every
device count's results are also compared with the one-device run (they must
be identical: ``identical`` column).

    python benchmarks/bench_scaling.py --dataset DATA --robot ur5e --method vrrt \
        --problems 32 --per-device 8 --devices 1,2,4,8

Writes ``benchmarks/results/scaling_<method>_<robot>_<device>.json`` and ``.md``.
On a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N host
devices that share the cores (a functional check, not a scaling measurement).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import vrrt_jax  # noqa: F401


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--robot", default="ur5e")
    ap.add_argument("--kind", default="motion")
    ap.add_argument("--method", default="vrrt")
    ap.add_argument("--problems", type=int, default=32, help="tasks planned by every device count")
    ap.add_argument("--per-device", type=int, default=8, help="problems per device per batch")
    ap.add_argument("--devices", default="1,2,4,8", help="device counts (those above the available are skipped)")
    ap.add_argument("--size", type=int, default=None, help="plan at this image size (default: the dataset's)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="method override (as `vrrt bench run --set`)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed runs of the first batch after compiling")
    ap.add_argument("--compile-cache", help="persistent JAX compilation cache folder")
    ap.add_argument("--out", help="results stem (default benchmarks/results/scaling_<method>_<robot>_<device>)")
    args = ap.parse_args(argv)

    import jax

    if args.compile_cache:
        jax.config.update("jax_compilation_cache_dir", args.compile_cache)
    from vrrt_jax.bench.context import robot_context
    from vrrt_jax.bench.executor import Executor
    from vrrt_jax.bench.kinds import make_solve, method_params
    from vrrt_jax.bench.methods import get_method, parse_overrides
    from vrrt_jax.bench.runner import Job, RunSpec, _items
    from vrrt_jax.bench.spec import select_tasks
    from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results

    method = get_method(args.method).with_overrides(parse_overrides(args.set))
    spec = RunSpec(dataset=args.dataset, out="unused.jsonl", methods=(method,), kind=args.kind, robots=(args.robot,),
                   size=args.size, progress=False)
    tasks = select_tasks(spec)[: args.problems]
    if len(tasks) < args.problems:
        print(f"bench_scaling: only {len(tasks)} tasks in the dataset; using them all", file=sys.stderr)
    if method.kind == "rrt_star_to":
        raise SystemExit("bench_scaling: rrt_star_to needs another method's results; pick another --method")
    jobs = [Job(t, method, 0, np.asarray(t.q_goal, np.float32) if method.kind == "rrt_star" else None) for t in tasks]
    size = args.size or tasks[0].image_size
    available = len(jax.local_devices())
    counts = [n for n in (int(x) for x in args.devices.split(",")) if n <= available]
    rows, reference = [], None
    for n in counts:
        executor = Executor(str(n))
        ctx = robot_context(args.robot, size, None, {}, executor)
        batch = args.per_device * n
        params = executor.replicate(method_params(method))
        fn = executor.wrap(make_solve(method))
        batches = [jobs[i: i + batch] for i in range(0, len(jobs), batch)]
        inputs = []
        for chunk in batches:
            padded = list(chunk) + [chunk[-1]] * (batch - len(chunk))
            inputs.append(executor.shard(_items(ctx, spec, padded), batch))
        t0 = time.perf_counter()
        compiled = fn.lower(ctx.shared_on_devices, inputs[0], params).compile()
        compile_s = time.perf_counter() - t0
        for _ in range(args.warmup):  # untimed: first-run allocations
            jax.block_until_ready(compiled(ctx.shared_on_devices, inputs[0], params))
        outs = []
        t0 = time.perf_counter()
        for items in inputs:
            outs.append(jax.block_until_ready(compiled(ctx.shared_on_devices, items, params)))
        seconds = time.perf_counter() - t0
        final_q = np.concatenate([np.asarray(o.final_q)[: len(c)] for o, c in zip(outs, batches)])
        iters = np.concatenate([np.asarray(o.iterations)[: len(c)] for o, c in zip(outs, batches)])
        if reference is None:
            reference = (final_q, iters)
        identical = bool(np.array_equal(final_q, reference[0]) and np.array_equal(iters, reference[1]))
        row = {"n_devices": n, "batch": batch, "n_batches": len(batches), "problems": len(jobs), "seconds": seconds,
               "compile_seconds": compile_s, "problems_per_hour": len(jobs) * 3600.0 / seconds,
               "mean_iterations": float(iters.mean()), "identical_to_1_device": identical}
        rows.append(row)
        print({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}, flush=True)
    base = rows[0]["problems_per_hour"] / rows[0]["n_devices"]
    for r in rows:
        r["speedup"] = r["problems_per_hour"] / rows[0]["problems_per_hour"]
        r["efficiency"] = r["problems_per_hour"] / (base * r["n_devices"])
    meta = stamp({"dataset": os.path.abspath(args.dataset), "robot": args.robot, "kind": args.kind, "method": method.name,
                  "method_settings": method.settings(), "problems": len(jobs), "per_device": args.per_device,
                  "image_size": size, "device_counts": counts, "warmup": args.warmup})
    stem = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                    f"scaling_{method.name}_{args.robot}_{device_name()}")
    md = (f"# Benchmark runner scaling: {method.name} on {args.robot} ({args.kind}), {len(jobs)} problems\n\n"
          + markdown_stamp(meta)
          + f"Image size {size}, {args.per_device} problems per device per batch (shard_map over a 1-D mesh); "
          "planning time only (compilation apart).\n\n"
          + markdown_table(["devices", "batch", "batches", "seconds", "problems / hour", "speedup", "efficiency",
                            "compile (s)", "identical to 1 device"],
                           [[r["n_devices"], r["batch"], r["n_batches"], f"{r['seconds']:.1f}",
                             f"{r['problems_per_hour']:.0f}", f"{r['speedup']:.2f}", f"{r['efficiency']:.2f}",
                             f"{r['compile_seconds']:.1f}", r["identical_to_1_device"]] for r in rows]))
    write_results(stem, {**meta, "rows": rows}, md)
    print(f"wrote {stem}.json, {stem}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
