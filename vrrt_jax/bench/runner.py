"""The benchmark runner (``vrrt bench run``): plan dataset tasks, one JSON line each.

Tasks of one (robot, method) are planned in batches of ``problems_per_batch``
problems with ``jax.vmap`` over problems: the goal image, the scene's boxes,
the hint and the PRNG key are batched (``kinds.Item``), the robot Gaussians,
kinematics and collision checker are shared (``context.RobotContext``). A
batch is compiled once per (robot, planner kind, static ``PlannerConfig``,
image size, batch size, devices); methods that differ only in traced
``PlannerParams`` (every r, eta, kappa, beta, hint ablation) reuse the
compilation. ``executor.Executor`` places the batch on one device or splits
it over several (and processes).

Timing: ``batch_seconds`` is the wall time of one batched planning call (after
compilation, measured separately as ``compile_seconds``); ``seconds``, the
per-task planning time, is ``batch_seconds / problems in the batch``, the
amortised cost (every problem of a batch waits for the slowest). Run with
``problems_per_batch=1`` for single-problem latencies.

Each record (one JSON line, see ``results.SCHEMA``) holds: task id, robot,
kind, bin, scene, method, seed, success, mean_joint_error, path_length,
seconds, psnr (robot Gaussians at the final configuration vs the goal image),
psnr_mujoco (MuJoCo render at the final configuration vs the goal image),
stop_reason, iterations, n_nodes, final_loss, path_free (the planner's
checker, every 0.01 rad), path_free_mujoco (C MuJoCo on the original meshes,
every 0.01 rad), final_q, the method's overrides and the hash of its resolved
settings (``results.settings_hash``; all resolved settings in
``<out>.meta.json``, with the run stamps).

Results are appended by rewriting the file atomically after every batch, so
an interrupted run loses at most one batch and a rerun skips every
(task, method, seed) already in the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import zlib
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from vrrt_jax.bench import anytime
from vrrt_jax.bench.context import RobotContext, robot_context
from vrrt_jax.bench.dataset import MOTION, Task
from vrrt_jax.bench.distributed import barrier, broadcast_from_first
from vrrt_jax.bench.executor import Executor
from vrrt_jax.bench.kinds import KINDS, Item, Out, compile_key, make_solve, method_params
from vrrt_jax.bench.methods import Method
from vrrt_jax.bench.results import (
    SCHEMA,
    ResultsFile,
    model_identity,
    settings_entry,
    settings_hash,
    spec_json,
    write_meta,
)
from vrrt_jax.bench.spec import RunSpec as RunSpec  # (``vrrt bench`` imports it from here)
from vrrt_jax.bench.spec import select_tasks
from vrrt_jax.bench.stamp import stamp
from vrrt_jax.metrics import is_success, mean_joint_error, psnr_from_mse
from vrrt_jax.planning.vrrt import STOP_REASONS


def task_key(task_id: str, seed: int) -> np.ndarray:
    """[2] uint32 PRNG key data of one (task, seed): independent of batching and devices."""
    key = jax.random.fold_in(jax.random.key(seed), zlib.crc32(task_id.encode()) & 0x7FFFFFFF)
    return np.asarray(jax.random.key_data(key), np.uint32)


def hint_for(task: Task, seed: int, sigma: float) -> np.ndarray:
    """The noisy goal hint q_goal + sigma * z, z ~ N(0, I) fixed per (task, seed)
    (the same z for every sigma: the noise levels differ only in scale)."""
    z = np.random.default_rng([seed, zlib.crc32(task.task_id.encode())]).standard_normal(len(task.q_goal))
    return np.asarray(task.q_goal) + sigma * z


@dataclasses.dataclass
class Job:
    task: Task
    method: Method
    seed: int
    target: np.ndarray | None = None  # explicit goal (RRT* kinds)


def plan_jobs(spec: RunSpec, tasks: Sequence[Task], results: ResultsFile) -> tuple[list[list[Job]], dict]:
    """Jobs not in ``results`` grouped per (robot, method), in run order; skipped counts."""
    skipped = {"done": 0, "no_source": 0}
    groups: list[list[Job]] = []
    by_robot: dict[str, list[Task]] = {}
    for t in tasks:
        by_robot.setdefault(t.robot, []).append(t)
    for method in spec.methods:
        for robot, rtasks in by_robot.items():
            jobs = []
            for seed in spec.seeds:
                for t in rtasks:
                    if (t.task_id, method.name, seed) in results.done:
                        skipped["done"] += 1
                        continue
                    target = None
                    if KINDS[method.kind].target == "task":
                        target = np.asarray(t.q_goal, np.float32)
                    elif KINDS[method.kind].target == "source":
                        src = results.done.get((t.task_id, method.source, seed))
                        if src is None:
                            skipped["no_source"] += 1
                            continue
                        target = np.asarray(src["final_q"], np.float32)
                    jobs.append(Job(t, method, seed, target))
            if jobs:
                groups.append(jobs)
    return groups, skipped


def _items(ctx: RobotContext, spec: RunSpec, jobs: Sequence[Job]) -> Item:
    d = ctx.robot.dof
    rows = []
    for j in jobs:
        scene = ctx.scene(spec.dataset, j.task.scene)
        hint = np.zeros(d, np.float32) if j.method.hint_noise is None else hint_for(j.task, j.seed, j.method.hint_noise)
        goal, goal_fine = ctx.goal_images(spec.dataset, j.task, j.method.refine_factor)
        rows.append(Item(
            goal_rgb=goal[None],
            goal_fine=goal_fine[None],
            boxes=ctx.boxes(scene),
            hint=np.asarray(hint, np.float32),
            has_hint=np.asarray(j.method.hint_noise is not None),
            target=np.zeros(d, np.float32) if j.target is None else j.target,
            key=task_key(j.task.task_id, j.seed),
        ))
    return jax.tree.map(lambda *xs: np.stack(xs), *rows)


def _record(ctx: RobotContext, spec: RunSpec, job: Job, out: Out, path_free: bool, final_mse: float, goal_mse: float,
            goal: np.ndarray, seconds: float, batch_seconds: float, n_batch: int, compile_s: float,
            seconds_per_iteration: float, stamp_short: dict) -> dict:
    t, m = job.task, job.method
    n = int(out.path_points)
    path = np.asarray(out.path[:n], np.float64)
    final_q = np.asarray(out.final_q, np.float64)
    err = mean_joint_error(final_q, t.q_goal)
    success = is_success(path_free or t.kind != MOTION, err)  # (pose tasks have no obstacles)
    rec = {
        "schema": SCHEMA,
        "task_id": t.task_id,
        "robot": t.robot,
        "kind": t.kind,
        "bin": t.bin,
        "distance": t.distance,
        "scene": t.scene,
        "method": m.name,
        "seed": job.seed,
        "success": success,
        "failure": anytime.failure_class(success, path_free or t.kind != MOTION, final_mse, goal_mse),
        "mean_joint_error": err,
        "path_length": float(out.path_length),
        "seconds": seconds,
        "psnr": psnr_from_mse(final_mse),
        "final_mse": final_mse,
        "goal_mse": goal_mse,
        "stop_reason": STOP_REASONS[int(out.stop_reason)],
        "iterations": int(out.iterations),
        "n_nodes": int(out.n_nodes),
        "final_loss": float(out.final_loss),
        "path_free": bool(path_free),
        "path_points": n,
        "final_q": [float(x) for x in final_q],
        "batch_seconds": batch_seconds,
        "batch_problems": n_batch,
        "seconds_per_iteration": seconds_per_iteration,
        "compile_seconds": compile_s,
        "image_size": ctx.size,
        "settings": {g: dict(getattr(m, g)) for g in ("config", "params", "descent", "rrt") if getattr(m, g)},
        "settings_hash": settings_hash(m, spec, ctx.size, ctx.model["sha256"]),
        **stamp_short,
    }
    points = int(out.trace_points)
    if points:
        rec["anytime"] = anytime.anytime_entries(out.trace_q, out.trace_loss, points, int(out.iterations), t.q_goal,
                                                 seconds_per_iteration)
    if out.refinement is not None:
        ref = out.refinement
        rec["refinement"] = {"factor": int(m.refine_factor), "accepted": bool(ref.accepted), "node": int(ref.node),
                             "search_best_node": int(ref.search_best_node),
                             "search_best_loss": float(ref.search_best_loss), "loss_before": float(ref.loss_before),
                             "loss": float(ref.loss), "moved": float(ref.moved)}
        # The anytime record is the search's; the polish changes only the final answer.
        rec["search_mean_joint_error"] = mean_joint_error(np.asarray(out.trace_q)[min(int(out.iterations), points - 1)],
                                                          t.q_goal)
    kind = KINDS[m.kind]
    if kind.trace == "tree":
        rec["changes"] = anytime.change_points(out.trace_q, out.trace_loss, points, t.q_goal)
    elif points and float(m.descent_params().stop_tolerance) < 0:  # stop rule off: keep every iterate for replays
        rec["trace"] = anytime.full_trace(out.trace_q, out.trace_loss, points, t.q_goal)
    if m.hint_noise is not None:
        rec["hint_noise"] = m.hint_noise
    if kind.target is not None:
        rec["goal_reached"] = bool(out.goal_reached)
        rec["explicit_goal"] = [float(x) for x in (out.stage_q if kind.target == "stage" else job.target)]
    if kind.target == "stage":
        rec["stage1_mean_joint_error"] = mean_joint_error(out.stage_q, t.q_goal)
    if kind.target == "source":
        rec["source"] = m.source
    if spec.mujoco_check:
        scene = ctx.scene(spec.dataset, t.scene)
        rec["path_free_mujoco"] = not ctx.mujoco_path_collides((os.path.abspath(spec.dataset), t.scene), scene, path)
        rec["psnr_mujoco"] = ctx.mujoco_psnr(final_q, goal)
    return rec


# Compiled batched planners, kept for later ``run`` calls of this process (notebooks, tests).
_COMPILED: dict[tuple, tuple[Callable, float]] = {}


def run(spec: RunSpec, *, log: Callable[[str], None] | None = None) -> dict:
    """Run ``spec``; returns a summary (counts per method, output path).

    Writes records to ``spec.out`` as they finish and run stamps with all
    resolved settings to ``<out>.meta.json``.
    """
    spec.check()
    executor = Executor(spec.devices)
    is_writer = jax.process_index() == 0
    results = ResultsFile(spec.out, writer=is_writer)
    tasks = select_tasks(spec)
    results.check_tasks(tasks)
    sizes = {t.robot: (spec.size or t.image_size) for t in tasks}
    models = {robot: model_identity(robot, spec.models.get(robot)) for robot in sizes}
    for m in spec.methods:
        for robot, size in sizes.items():
            sha = models[robot]["sha256"]
            results.check_settings(m.name, robot, settings_hash(m, spec, size, sha),
                                   settings_entry(m, spec, robot, size, models[robot]))
    groups, skipped = plan_jobs(spec, tasks, results)
    if executor.multiprocess:
        groups, skipped = _broadcast_jobs(groups, skipped, tasks, spec.methods)
    total = sum(len(g) for g in groups)
    batch = executor.batch_size(spec.problems_per_batch)

    info = stamp({"spec": spec_json(spec), "models": models, "batch": batch, "n_devices": executor.n_devices,
                  "n_processes": jax.process_count()})
    stamp_short = {"device": info["device"]["device_kind"], "n_devices": executor.n_devices,
                   "commit": info["commit"], "jax": info["versions"]["jax"]}
    if is_writer:
        write_meta(spec, info, sizes, models)

    bar = None
    if spec.progress and is_writer and total:
        bar = tqdm(total=total, desc="bench", unit="task", dynamic_ncols=True)
    compiled = _COMPILED
    contexts: dict[str, RobotContext] = {}
    counts: dict[str, dict] = {}
    t_start = time.perf_counter()
    stopped_early = False
    planned = 0
    try:
        for jobs in groups:
            robot = jobs[0].task.robot
            method = jobs[0].method
            if robot not in contexts:
                contexts[robot] = robot_context(robot, sizes[robot], spec.models.get(robot), spec.raster, executor)
            ctx = contexts[robot]
            if ctx.model["sha256"] != models[robot]["sha256"]:
                raise ValueError(f"--model: {models[robot]['path']!r} changed while the run started (refitted?); "
                                 f"run again")
            params = executor.replicate(method_params(method))
            ckey = (robot, ctx.size, tuple(sorted(spec.raster.items())), ctx.model["sha256"]) + compile_key(method) + (
                batch, tuple(d.id for d in executor.devices), jax.process_count())
            for start in range(0, len(jobs), batch):
                late = spec.time_limit is not None and time.perf_counter() - t_start > spec.time_limit
                if executor.multiprocess:  # every process must take the same decision
                    late = bool(broadcast_from_first(np.asarray(late), "time limit"))
                if late:
                    stopped_early = True
                    break
                chunk = jobs[start: start + batch]
                padded = list(chunk) + [chunk[-1]] * (batch - len(chunk))
                lo, hi = executor.local_rows(batch)
                items = executor.shard(_items(ctx, spec, padded[lo:hi]), batch)
                compile_s = 0.0
                if ckey not in compiled:
                    t0 = time.perf_counter()
                    fn = executor.wrap(make_solve(method)).lower(ctx.shared_on_devices, items, params).compile()
                    compiled[ckey] = (fn, time.perf_counter() - t0)
                    compile_s = compiled[ckey][1]
                fn = compiled[ckey][0]
                t0 = time.perf_counter()
                out = jax.block_until_ready(fn(ctx.shared_on_devices, items, params))
                batch_s = time.perf_counter() - t0
                out = executor.fetch(out)
                planned += len(chunk)
                if not is_writer:
                    continue
                records = _finish_batch(ctx, spec, chunk, out, batch_s, compile_s, stamp_short)
                results.append(records)
                c = counts.setdefault(method.name, {"n": 0, "success": 0})
                c["n"] += len(records)
                c["success"] += sum(r["success"] for r in records)
                if bar is not None:
                    bar.update(len(records))
                    bar.set_postfix_str(f"{method.name} {robot} SR {100 * c['success'] / max(c['n'], 1):.0f}%")
            if stopped_early:
                break
    finally:
        if bar is not None:
            bar.close()
        for ctx in contexts.values():
            ctx.close()
    if executor.multiprocess:
        # Process 0 checks and writes each batch after the others are done with it; wait for it here so
        # that no process reaches jax.distributed's shutdown barrier long before the others.
        barrier("results written")
    summary = {
        "out": spec.out,
        "ran": planned,  # jobs planned (on every process; process 0 writes their records)
        "skipped_done": skipped["done"],
        "skipped_no_source": skipped["no_source"],
        "remaining": total - planned,
        "stopped_by_time_limit": stopped_early,
        "batch": batch,
        "n_devices": executor.n_devices,
        "seconds": time.perf_counter() - t_start,
        "methods": {k: {**v, "sr": 100.0 * v["success"] / v["n"] if v["n"] else None} for k, v in counts.items()},
    }
    if log is not None and skipped["no_source"]:
        log(f"{skipped['no_source']} rrt_star_to job(s) skipped: their source method has no result for the task yet")
    return summary


def _broadcast_jobs(groups: list[list[Job]], skipped: dict, tasks: Sequence[Task], methods: Sequence[Method]):
    """Process 0's job list on every process (its results file decides what is left to do)."""
    payload = json.dumps({
        "groups": [[[j.task.task_id, j.method.name, j.seed, None if j.target is None else [float(x) for x in j.target]]
                    for j in g] for g in groups],
        "skipped": skipped,
    }).encode()
    n = int(broadcast_from_first(np.asarray(len(payload), np.int64), "job list size"))
    buf = np.zeros(n, np.uint8)
    if jax.process_index() == 0:
        buf[:] = np.frombuffer(payload, np.uint8)
    data = json.loads(bytes(np.asarray(broadcast_from_first(buf, "job list"), np.uint8)).decode())
    by_id = {t.task_id: t for t in tasks}
    by_name = {m.name: m for m in methods}
    out = [[Job(by_id[tid], by_name[name], int(seed), None if tgt is None else np.asarray(tgt, np.float32))
            for tid, name, seed, tgt in g] for g in data["groups"]]
    return out, data["skipped"]


def _finish_batch(ctx: RobotContext, spec: RunSpec, chunk: Sequence[Job], out: Out, batch_s: float, compile_s: float,
                  stamp_short: dict) -> list[dict]:
    n = len(chunk)
    rows = jax.tree.map(lambda x: x[:n], out)
    boxes = jax.tree.map(lambda *xs: np.stack(xs), *[ctx.boxes(ctx.scene(spec.dataset, j.task.scene)) for j in chunk])
    free = np.asarray(ctx.path_free(jnp.asarray(rows.path), jnp.asarray(rows.path_points), boxes))
    goals = np.stack([ctx.goal_image(spec.dataset, j.task)[None] for j in chunk])
    # The final configurations and the true goals, rendered in one call: PSNR and the failure class.
    q_goal = np.stack([np.asarray(j.task.q_goal, np.float32) for j in chunk])
    mse = np.asarray(ctx.render_mse(ctx.shared.objective, jnp.concatenate([jnp.asarray(rows.final_q), q_goal]),
                                    jnp.asarray(np.concatenate([goals, goals]))))
    # The batch's loop ran as many trips as its longest problem (plus the root's): spread its time evenly.
    trips = int(np.max(np.asarray(out.iterations))) + 1
    per_iteration = batch_s / trips / n
    records = []
    for i, job in enumerate(chunk):
        row = jax.tree.map(lambda x: x[i], rows)
        records.append(_record(ctx, spec, job, row, bool(free[i]), float(mse[i]), float(mse[n + i]), goals[i][0],
                               batch_s / n, batch_s, n, compile_s, per_iteration, stamp_short))
    return records
