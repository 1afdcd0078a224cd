"""How often does ``vrrt demo`` succeed, and how long does it take?

    python benchmarks/demo_rate.py [--robots panda,ur5e,fetch] [--seeds 0-9] [--size N]

Runs the demo exactly as ``vrrt demo --robot R --seed S`` does (embedded
defaults: 96² on a CPU, 480² on a GPU) and records success, mean joint error,
whether the path is collision-free, the stop reason, iterations and wall
time per run, plus the image loss at the final pose and at the true goal
(the loss at the final pose below the true goal's means the model, not the
search, decided the outcome), and the search's best loss after each
iteration (to replay other stop rules on, ``planning.stopping.replay``).
``--set KEY=VALUE`` overrides a ``PlannerParams`` field of the demo's
settings, ``--set config.KEY=VALUE`` a ``PlannerConfig`` one (tuning runs:
choose on seeds the README does not report). Writes ``benchmarks/results/demo_rate_<device>.json``
and ``.md`` after every run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time

import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from vrrt_jax.bench.methods import parse_overrides
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import default_settings, run_demo
from vrrt_jax.models import load_model
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams
from vrrt_jax.render import checkpoint


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` or ``"0,3,5"``."""
    if "-" in text:
        a, b = (int(x) for x in text.split("-"))
        return list(range(a, b + 1))
    return [int(x) for x in text.split(",")]


def loss_at(robot, q_goal, q_final, settings, gaussians=None) -> tuple[float, float]:
    """Image loss (``gaussians``, default the shipped model, vs MuJoCo's goal images without obstacles from
    the demo's cameras, ``settings``) at the true goal and at the final pose."""
    from vrrt_jax.demo import demo_cameras
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.render.mujoco import MujocoRenderer
    from vrrt_jax.render.objective import visual_goal

    size = settings.goal_size
    cams = demo_cameras(robot, size, settings.views)
    with MujocoRenderer(robot, width=size, height=size, supersample=settings.goal_supersample) as r:
        goal = r.render_batch([np.asarray(q_goal)] * len(cams), cams, depth=False).rgb
    gaussians = load_model(robot) if gaussians is None else gaussians
    objective = visual_goal(gaussians, make_kinematics(robot), cams, goal)
    return tuple(float(objective.value(jnp.asarray(q, jnp.float32))) for q in (q_goal, q_final))


def model_record(robot, template: str | None) -> dict:
    """Which Gaussians a robot's runs use: the checkpoint's path, its SHA-256 and its held-out PSNR."""
    import hashlib

    from vrrt_jax.models import shipped_path

    path = shipped_path(robot.name) if template is None else template.format(robot=robot.name)
    with open(path, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    _, meta = checkpoint.load(path, robot)
    return {"path": os.path.relpath(path) if template else "shipped", "sha256": digest,
            "heldout_psnr_db": (meta.get("heldout") or {}).get("psnr")}


def main(argv=None):
    from vrrt_jax.robots import get_robot

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--size", type=int, help="image size (default: the demo's)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    p.add_argument("--tag", default="", help="suffix of the results file name (e.g. _panda)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a PlannerParams field of the demo's settings (e.g. stop_tolerance=0.005), or "
                        "a PlannerConfig field as config.NAME=VALUE; repeatable")
    p.add_argument("--restarts", type=int, help="fresh trees after one that stalls early (default: the demo's)")
    p.add_argument("--views", type=int, help="goal cameras (demo.demo_cameras; default: the demo's for each robot)")
    p.add_argument("--model", help="Gaussian checkpoint to plan with instead of the shipped one; '{robot}' in the "
                                   "path is replaced by each robot's name")
    p.add_argument("--merge", nargs="+", metavar="JSON",
                   help="plan nothing: join earlier runs' results files (one setting, e.g. seed slices run in "
                        "parallel by device_demo_tune.sh) into one, written as --out/demo_rate_<device><tag>")
    args = p.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.out, args.tag)
    overrides = parse_overrides(args.set)
    config_overrides = {k.removeprefix("config."): v for k, v in overrides.items() if k.startswith("config.")}
    param_overrides = {k: v for k, v in overrides.items() if not k.startswith("config.")}
    unknown = ({f"config.{k}" for k in set(config_overrides) - {f.name for f in dataclasses.fields(PlannerConfig)}}
               | (set(param_overrides) - {f.name for f in dataclasses.fields(PlannerParams)}))
    if unknown:
        p.error(f"--set: not PlannerParams (or config.PlannerConfig) fields: {', '.join(sorted(unknown))}")
    if args.views is not None and not 1 <= args.views <= 4:
        p.error(f"--views: expected 1 to 4, got {args.views}")

    def settings_for(robot_name: str):
        """The demo's settings for ``robot_name`` with this run's changes."""
        settings = default_settings(args.size, robot_name)
        changes = {k: v for k, v in (("restarts", args.restarts), ("views", args.views)) if v is not None}
        return dataclasses.replace(settings, params=dataclasses.replace(settings.params, **param_overrides),
                                   config=dataclasses.replace(settings.config, **config_overrides), **changes)

    robots = args.robots.split(",")
    settings = settings_for(robots[0])
    meta = stamp({"size": settings.size, "refine_size": settings.refine_size, "config": repr(settings.config), "params": repr(settings.params),
                  "refine": repr(settings.refine) if settings.refine_size else None, "restarts": settings.restarts,
                  "goal_supersample": settings.goal_supersample,
                  "views": {name: settings_for(name).views for name in robots},
                  "seeds": args.seeds, "overrides": overrides, "loadavg_start": os.getloadavg(),
                  "compilation_cache": os.environ.get("JAX_COMPILATION_CACHE_DIR"),
                  "models": {name: model_record(get_robot(name), args.model) for name in robots}})
    runs = []
    for name in robots:
        robot, settings = get_robot(name), settings_for(name)
        gaussians = load_model(robot, args.model and args.model.format(robot=name))
        for seed in parse_seeds(args.seeds):
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as out:
                r = run_demo(name, seed=seed, out_dir=os.path.join(out, "demo"), progress=False, plots=False,
                             settings=settings, gaussians=gaussians)
                with np.load(os.path.join(out, "demo", "plan.npz")) as z:
                    history = z["history_best_loss"][: int(r["iterations"])]
            wall = time.perf_counter() - t0
            goal_loss, final_loss = loss_at(robot, r["true_goal"], r["final_q"], settings, gaussians)
            runs.append(dict(robot=name, seed=seed, success=bool(r["success"]), mean_joint_error=r["mean_joint_error"],
                             path_collision_free=bool(r["path_collision_free"]), stop_reason=r["stop_reason"],
                             iterations=r["iterations"], wall_seconds=wall, plan_seconds=r["seconds"],
                             compile_seconds=r["compile_seconds"], refinement=r["refinement"],
                             goal_loss=goal_loss, final_loss=final_loss, final_q=r["final_q"], attempts=r.get("attempts"),
                             best_loss_history=[float(x) for x in history],
                             joint_errors=np.abs(np.asarray(r["final_q"]) - np.asarray(r["true_goal"])).tolist()))
            print(f"{name} seed {seed}: success {r['success']}, error {r['mean_joint_error']:.3f} rad, "
                  f"{r['stop_reason']} after {r['iterations']} iterations, {wall:.0f} s", flush=True)
            write(args.out, meta, runs, settings.size, args.tag)


def merge(paths: list[str], out_dir: str, tag: str = "") -> None:
    """One results file from several made with the same settings (their runs in the order given; the stamp
    is the first file's, with every file's seeds and commit listed)."""
    import json

    files = [json.load(open(path)) for path in paths]
    same = ("size", "refine_size", "config", "params", "refine", "restarts", "goal_supersample", "overrides")
    for path, f in zip(paths[1:], files[1:]):
        differ = [k for k in same if f["settings"].get(k) != files[0]["settings"].get(k)]
        if differ:
            raise SystemExit(f"demo_rate --merge: {path} differs from {paths[0]} in {', '.join(differ)}")
    meta = {k: v for k, v in files[0].items() if k != "runs"}
    meta["settings"] = {**files[0]["settings"], "seeds": " + ".join(f["settings"]["seeds"] for f in files),
                        "merged_from": [dict(path=os.path.basename(path), commit=f.get("commit"),
                                             seeds=f["settings"]["seeds"], runs=len(f["runs"]))
                                        for path, f in zip(paths, files)]}
    runs = [r for f in files for r in f["runs"]]
    seen = [(r["robot"], r["seed"]) for r in runs]
    twice = sorted({k for k in seen if seen.count(k) > 1})
    if twice:
        raise SystemExit(f"demo_rate --merge: runs in more than one file: {twice}")
    # write() names the file after this machine's device; a merge keeps the one the runs were made on.
    write(out_dir, meta, runs, files[0]["settings"]["size"], tag, device=device_name(files[0]["device"]))


def look_alike_rows(runs: list[dict]) -> list[list]:
    """Success with look-alike joint turns folded, for the robots that have any (table rows)."""
    from vrrt_jax.metrics import SUCCESS_JOINT_ERROR, look_alike_joint_errors
    from vrrt_jax.robots import get_robot

    rows = []
    for name, rs in by_robot(runs):
        robot = get_robot(name)
        if not robot.look_alike_turns:
            continue
        periods = robot.look_alike_periods
        folded = sum(bool(r["path_collision_free"]) and float(np.mean(look_alike_joint_errors(
            r["joint_errors"], np.zeros(robot.dof), periods))) < SUCCESS_JOINT_ERROR for r in rs)
        turns = ", ".join(f"{j} {a:.2f} rad" for j, a in robot.look_alike_turns)
        rows.append([name, turns, f"{sum(r['success'] for r in rs)} / {len(rs)}", f"{folded} / {len(rs)}"])
    return rows


def by_robot(runs: list[dict]) -> list[tuple[str, list[dict]]]:
    """(robot, its runs) in the order the robots first appear."""
    return [(name, [r for r in runs if r["robot"] == name]) for name in dict.fromkeys(r["robot"] for r in runs)]


def write(out_dir: str, meta: dict, runs: list[dict], size: int, tag: str = "", device: str | None = None) -> None:
    rows = []
    for name, rs in by_robot(runs):
        rows.append([name, f"{sum(r['success'] for r in rs)} / {len(rs)}",
                     f"{np.median([r['mean_joint_error'] for r in rs]):.3f}",
                     f"{sum(r['final_loss'] < r['goal_loss'] for r in rs)} / {len(rs)}",
                     f"{np.median([r['wall_seconds'] for r in rs]):.0f}", f"{max(r['wall_seconds'] for r in rs):.0f}",
                     ", ".join(f"{k} {v}" for k, v in sorted({s: sum(r['stop_reason'] == s for r in rs)
                                                             for s in {r['stop_reason'] for r in rs}}.items()))])
    md = (f"# `vrrt demo`: success rate and time ({size}x{size})\n\n" + markdown_stamp(meta)
          + "\nSuccess: collision-free path ending within 0.05 rad mean absolute joint error of the true goal. "
            "'Model prefers its answer': the image loss at the final pose is below the loss at the true goal.\n\n"
          + markdown_table(["robot", "success", "median error (rad)", "model prefers its answer",
                            "median wall time (s)", "worst (s)", "stop reasons"], rows))
    look_alike = look_alike_rows(runs)
    if look_alike:
        md += ("\nUp to look-alike turns (`Robot.look_alike_turns`: a joint turn that leaves the robot looking the "
               "same, such as the open 2F-85's half turn about wrist 3): the same runs with each such joint's "
               "error folded by its turn (`metrics.look_alike_joint_errors`). Not the paper's measure; no image "
               "can tell these poses apart.\n\n" + markdown_table(
                   ["robot", "look-alike turns", "success (paper)", "success up to look-alike turns"], look_alike))
    restarted = [r for r in runs if r.get("attempts")]
    if restarted:
        rows = []
        for name, rs in by_robot(restarted):
            rows.append([name, f"{sum(bool(r['attempts'][0]['success']) for r in rs)} / {len(rs)}",
                         f"{sum(r['success'] for r in rs)} / {len(rs)}",
                         f"{sum(len(r['attempts']) > 1 for r in rs)}",
                         f"{sum(r['attempts'][0]['success'] and not r['success'] for r in rs)}"])
        md += ("\nRestarts (`Planner.plan(restarts=...)`): the same runs scored on their first tree alone "
               "(the plan without restarts, paired), and how often a second tree grew.\n\n" + markdown_table(
                   ["robot", "first tree alone", "with restarts", "runs that restarted", "successes lost"], rows))
    per_joint = [[name, " ".join(f"{e:.3f}" for e in np.median([r["joint_errors"] for r in runs if r["robot"] == name], axis=0))]
                 for name in dict.fromkeys(r["robot"] for r in runs if "joint_errors" in r)]
    if per_joint:
        md += "\nMedian absolute error per joint (rad), joints in the robot's order:\n\n" + markdown_table(
            ["robot", "per-joint median error"], per_joint)
    timed = [r for r in runs if "compile_seconds" in r]
    if timed:
        def polished(r):
            ref = r["refinement"]
            if not ref:
                return "no polish"
            which = "search's best" if ref["node"] == ref["search_best_node"] else (
                f"another node (loss {ref['loss_before']:.4e} vs {ref['search_best_loss']:.4e})")
            return which + ("" if ref["accepted"] else ", not accepted")

        def trees(r):
            if not r.get("attempts"):
                return "1"
            return "; ".join(f"{a['iterations']} it, {a['mean_joint_error']:.3f}" + (" (chosen)" if a["chosen"] else "")
                             for a in r["attempts"])

        md += ("\nEach run: wall time = compilation + planning (the search and the polish) + the rest (scene, goal, "
               "MuJoCo renders, outputs); since commit 835c92b the compilation runs on a thread while the scene, "
               "the goal and its image are made, so the parts may add up to more than the wall time. 'Polished': "
               "the tree node the 192² re-scoring chose, with the full-size losses of it and of the search's best "
               "node.\n\n" + markdown_table(
                   ["robot", "seed", "success", "error (rad)", "wall (s)", "compile (s)", "planning (s)", "polished",
                    "trees (iterations, error rad)"],
                   [[r["robot"], r["seed"], "yes" if r["success"] else "no", f"{r['mean_joint_error']:.3f}",
                     f"{r['wall_seconds']:.0f}", f"{r['compile_seconds']:.0f}", f"{r['plan_seconds']:.0f}", polished(r),
                     trees(r)] for r in timed]))
    write_results(os.path.join(out_dir, f"demo_rate_{device or device_name()}{tag}"), {**meta, "runs": runs}, md)


if __name__ == "__main__":
    main()
