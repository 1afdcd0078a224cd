"""``vrrt bench``: make-dataset, run, report (registered by ``vrrt_jax.cli``).

User errors raise ``ValueError`` with a message naming the argument; the
``vrrt`` entry point prints them as one line with exit status 2.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys

import jax

from vrrt_jax.bench import report
from vrrt_jax.bench.dataset import BINS, MOTION, POSE, DatasetConfig, make_dataset
from vrrt_jax.bench.distributed import initialize_from_env
from vrrt_jax.bench.methods import GROUPS, METHODS, parse_overrides, resolve_methods
from vrrt_jax.bench.runner import RunSpec, run
from vrrt_jax.io import check_out_dir, check_writable, write_text_atomic
from vrrt_jax.robots import ROBOT_NAMES


def _floats(text: str, name: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ValueError(f"{name}: no value given")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: expected finite numbers, got {text!r}")
    return vals


def _ints(text: str, name: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated integers, got {text!r}") from None
    if not vals:
        raise ValueError(f"{name}: no value given")
    return vals


def _names(text: str | None, name: str, known=None) -> tuple[str, ...] | None:
    if text is None:
        return None
    vals = tuple(v.strip() for v in text.split(",") if v.strip())
    if not vals:
        raise ValueError(f"{name}: no value given")
    if known is not None:
        bad = [v for v in vals if v not in known]
        if bad:
            raise ValueError(f"{name}: unknown {', '.join(bad)}; known: {', '.join(known)}")
    return vals


def _models(items) -> dict[str, str]:
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ValueError(f"--model: expected ROBOT=FILE.npz, got {item!r}")
        robot, path = item.split("=", 1)
        if robot not in ROBOT_NAMES:
            raise ValueError(f"--model: unknown robot {robot!r}; known: {', '.join(ROBOT_NAMES)}")
        if not os.path.isfile(path):
            raise ValueError(f"--model: checkpoint {path!r} does not exist")
        out[robot] = path
    return out


def _compile_cache(path: str | None) -> None:
    if path:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# ------------------------------------------------------------------ commands


def cmd_make_dataset(args) -> int:
    robots = _names(args.robots, "--robots", ROBOT_NAMES) or ROBOT_NAMES
    kinds = _names(args.kinds, "--kinds", (MOTION, POSE))
    bins = _floats(args.bins, "--bins")
    if len(set(bins)) < len(bins) or any(abs(10 * b - round(10 * b)) > 1e-9 for b in bins):
        raise ValueError(f"--bins: expected distinct bin centres in steps of 0.1 rad (task ids and reports name "
                         f"bins '0.5', '1.0', ...), got {args.bins!r}")
    # 32 expansions per feasibility RRT iteration: the tree holds the root and one iteration at least.
    for name, v, lo in (("--tasks-per-bin", args.tasks_per_bin, 1), ("--scenes", args.scenes, 1),
                        ("--rrt-iterations", args.rrt_iterations, 1), ("--rrt-capacity", args.rrt_capacity, 33),
                        ("--candidates", args.candidates, 1), ("--max-rounds", args.max_rounds, 1),
                        ("--seed", args.seed, 0)):
        if v < lo:
            raise ValueError(f"{name} must be at least {lo}, got {v}")
    if not 8 <= args.size <= 4096:
        raise ValueError(f"--size must be in [8, 4096], got {args.size}")
    if not 0 < args.bin_halfwidth < math.inf:
        raise ValueError(f"--bin-halfwidth must be a positive number (rad), got {args.bin_halfwidth}")
    if any(b - args.bin_halfwidth <= 0 for b in bins):
        raise ValueError(f"--bin-halfwidth ({args.bin_halfwidth}) must be below every bin centre")
    check_writable(args.out, folder=True, name="--out")
    _compile_cache(args.compile_cache)
    config = dataclasses.replace(
        DatasetConfig(), robots=robots, bins=bins, bin_halfwidth=args.bin_halfwidth, tasks_per_bin=args.tasks_per_bin,
        n_scenes=args.scenes, image_size=args.size, seed=args.seed, rrt_iterations=args.rrt_iterations,
        rrt_capacity=args.rrt_capacity, candidates_per_round=args.candidates, kinds=kinds, max_rounds=args.max_rounds)
    manifest = make_dataset(config, args.out, progress=not args.quiet)
    if args.json:
        print(json.dumps({"out": args.out, "counts": manifest["counts"], "seconds": manifest.get("seconds")}))
    elif not args.quiet:
        print(f"wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in manifest["counts"].items()))
    return 0


def cmd_run(args) -> int:
    if args.distributed:
        initialize_from_env()
    _compile_cache(args.compile_cache)
    overrides = parse_overrides(args.set)
    methods = tuple(m.with_overrides(overrides) for m in resolve_methods(args.methods))
    spec = RunSpec(
        dataset=args.dataset,
        out=args.out,
        methods=methods,
        kind=args.kind,
        robots=_names(args.robots, "--robots", ROBOT_NAMES),
        bins=_floats(args.bins, "--bins") if args.bins else None,
        scenes=_ints(args.scenes, "--scenes") if args.scenes else None,
        task_ids=_names(args.tasks, "--tasks"),
        per_bin=args.per_bin,
        seeds=_ints(args.seeds, "--seeds"),
        problems_per_batch=args.problems_per_batch,
        size=args.size,
        models=_models(args.model),
        raster=parse_overrides(args.raster),
        devices=args.devices,
        mujoco_check=not args.no_mujoco_check,
        time_limit=args.time_limit,
        progress=not (args.quiet or args.json),
    )
    log = None if args.quiet or args.json else (lambda msg: print(msg, file=sys.stderr))
    summary = run(spec, log=log)
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        ms = ", ".join(f"{k} {v['success']}/{v['n']}" for k, v in summary["methods"].items()) or "nothing new"
        print(f"{summary['out']}: ran {summary['ran']} ({ms}); skipped {summary['skipped_done']} done"
              + (f"; {summary['remaining']} left (time limit)" if summary["stopped_by_time_limit"] else ""))
    return 0


def cmd_report(args) -> int:
    _names(args.ablation_robot, "--ablation-robot", ROBOT_NAMES)
    if args.out:
        check_out_dir(args.out)
    records, notes = report.load_records(args.results, device=args.device)
    if args.json:
        print(json.dumps(report.tab1_json(records, args.kind), indent=None if args.compact else 2))
        return 0
    text = report.build_report(records, notes, ablation_robot=args.ablation_robot)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        write_text_atomic(os.path.join(args.out, "report.md"), text)
        files = [os.path.join(args.out, "report.md")]
        if not args.no_plots:
            files += report.write_plots(records, args.out, ablation_robot=args.ablation_robot)
        if not args.quiet:
            print("wrote " + ", ".join(files))
    else:
        print(text, end="")
    return 0


# -------------------------------------------------------------------- parser


def register(sub) -> None:
    """Add ``bench`` and its subcommands to the ``vrrt`` subparsers."""
    bench = sub.add_parser("bench", help="benchmark: make-dataset, run, report (the paper's tables)")
    bsub = bench.add_subparsers(dest="bench_command", required=True)

    s = bsub.add_parser("make-dataset", help="generate the benchmark dataset (scenes, feasible goals, goal images)")
    s.add_argument("--out", required=True, help="output folder, new or empty (renamed into place when complete)")
    s.add_argument("--robots", help="comma-separated robots (default: panda,ur5e,fetch)")
    s.add_argument("--kinds", default="motion,pose", help="motion (scenes with boxes) and/or pose (no obstacles)")
    s.add_argument("--bins", default=",".join(f"{b:g}" for b in BINS), help="bin centres of ||q_start - q_goal|| (rad)")
    s.add_argument("--bin-halfwidth", type=float, default=0.25, help="goals lie within centre +- this (rad)")
    s.add_argument("--tasks-per-bin", type=int, default=100, help="tasks per bin, robot and kind (paper: 100)")
    s.add_argument("--scenes", type=int, default=6, help="scenes of ten boxes per robot")
    s.add_argument("--size", type=int, default=480, help="goal image size (px)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--rrt-iterations", type=int, default=400, help="feasibility RRT budget (iterations of 32)")
    s.add_argument("--rrt-capacity", type=int, default=8192, help="feasibility RRT tree capacity")
    s.add_argument("--candidates", type=int, default=16, help="goal candidates verified per vmapped RRT call")
    s.add_argument("--max-rounds", type=int, default=400, help="give up on a bin after this many rounds")
    s.add_argument("--compile-cache", help="persistent JAX compilation cache folder")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--json", action="store_true", help="print a JSON summary")
    s.set_defaults(fn=cmd_make_dataset)

    s = bsub.add_parser("run", help="plan dataset tasks; one JSON line per task (resumable)")
    s.add_argument("--dataset", required=True, help="folder written by `vrrt bench make-dataset`")
    s.add_argument("--out", required=True, help="results file (.jsonl): appended to, finished tasks are skipped")
    s.add_argument("--methods", default="table1",
                   help=f"comma-separated methods and/or groups ({', '.join(GROUPS)}); `vrrt bench methods` lists them")
    s.add_argument("--kind", default="motion", help="motion (Tab. 1, ablations) or pose (Tab. 2)")
    s.add_argument("--robots", help="comma-separated robots (default: all in the dataset)")
    s.add_argument("--bins", help="comma-separated bins (default: all)")
    s.add_argument("--scenes", help="comma-separated scene indices (default: all)")
    s.add_argument("--tasks", help="comma-separated task ids")
    s.add_argument("--per-bin", type=int, help="only the first N tasks of each robot and bin")
    s.add_argument("--seeds", default="0", help="comma-separated planner seeds")
    s.add_argument("--problems-per-batch", type=int, default=8, help="problems planned at once (vmap; rounded up "
                   "to a multiple of the devices)")
    s.add_argument("--devices", default="1", help="'all' or a number: shard each batch over local devices")
    s.add_argument("--size", type=int, help="plan at this image size (goal images are resized)")
    s.add_argument("--model", action="append", help="ROBOT=FILE.npz Gaussian checkpoint (repeatable)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a PlannerConfig / PlannerParams / DescentParams field of every method "
                        "(prefix config., params., descent. or rrt. to pick one group); repeatable")
    s.add_argument("--raster", action="append", metavar="KEY=VALUE", help="RasterConfig override; repeatable")
    s.add_argument("--no-mujoco-check", action="store_true",
                   help="skip the C MuJoCo mesh check of result paths and the MuJoCo PSNR")
    s.add_argument("--time-limit", type=float, help="start no new batch after this many seconds")
    s.add_argument("--compile-cache", help="persistent JAX compilation cache folder (reused across runs)")
    s.add_argument("--distributed", action="store_true",
                   help="initialise jax.distributed from VRRT_COORDINATOR, VRRT_NUM_PROCESSES, VRRT_PROCESS_ID")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--json", action="store_true", help="print the run summary as JSON (no progress bar)")
    s.set_defaults(fn=cmd_run)

    s = bsub.add_parser("report", help="markdown tables in the paper's layout (+ plots) from result files")
    s.add_argument("--results", action="append", help="results file or folder (repeatable; default: benchmarks/results)")
    s.add_argument("--out", help="write report.md and the plots to this folder (default: print the markdown)")
    s.add_argument("--device", help="only records from this device kind")
    s.add_argument("--ablation-robot", default="ur5e", help="robot of the ablation tables (paper: ur5e)")
    s.add_argument("--kind", default="motion", choices=("motion", "pose"), help="task kind of --json")
    s.add_argument("--json", action="store_true", help="print {robot: {method: {bin: {sr, time_s, pl, n}}}}")
    s.add_argument("--compact", action="store_true", help="one-line JSON")
    s.add_argument("--no-plots", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_report)

    s = bsub.add_parser("methods", help="list the named methods and groups")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_methods)


def cmd_methods(args) -> int:
    if args.json:
        print(json.dumps({"methods": {n: m.settings() for n, m in METHODS.items()}, "groups": GROUPS}))
        return 0
    for n, m in METHODS.items():
        over = {g: dict(getattr(m, g)) for g in ("config", "params", "descent", "rrt") if getattr(m, g)}
        extra = f" hint_noise={m.hint_noise}" if m.hint_noise is not None else ""
        extra += f" source={m.source}" if m.source else ""
        print(f"{n:24s} {m.kind:18s} {json.dumps(over) if over else ''}{extra}")
    print()
    for g, names in GROUPS.items():
        print(f"group {g}: {', '.join(names)}")
    return 0
