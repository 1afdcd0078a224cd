"""Polish variants on the same search trees: the demo's problems, one search per seed, every variant
of ``RefineConfig`` applied to its tree.

    python benchmarks/refine_sweep.py [--robots panda,fetch] [--seeds 20-29] [--sweeps 0,16,32]
        [--margins 0.05,0.02] [--min-moves 0,0.25] [--views 2] [--tag _x]

Each seed's problem is ``vrrt demo``'s (scene, goal, MuJoCo goal image at 192², the search at
96² with the demo's settings; ``vrrt_jax.demo``). The search runs once; then each variant polishes
its tree (``Planner.refine_result``): ``--sweeps`` lists ``RefineConfig.sweep_points`` values (0: the
demo's polish without the sweep), ``--passes`` the sweep's passes, ``--margins`` its
``sweep_margin`` values, ``--min-moves`` its ``sweep_min_move`` values; ``--views`` sets the goal
cameras; ``--model`` plans with another checkpoint. Paired on the same trees, the variants
differ only by the polish. Records per seed and variant: success (collision-free path within
0.05 rad mean joint error), the error per joint, the full-size losses at the final pose and at the
true goal, and the polish's seconds. Writes ``benchmarks/diagnostics/refine_sweep_<device><tag>.json``
and ``.md`` after every seed (choose on tuning seeds, 20 and up; the README reports 0-19).
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from demo_rate import parse_seeds  # benchmarks/ is on the path of a script run from it
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.planning.refine import RefineConfig
from vrrt_jax.models import load_model


def variants(base: RefineConfig, sweeps: str, passes: int, margins: str | None = None,
             min_moves: str | None = None) -> list[tuple[str, RefineConfig]]:
    """The polish variants of ``base``: one per ``sweeps`` value (0: no sweep) and, for a sweep, per
    ``margins`` value and per ``min_moves`` value (``RefineConfig.sweep_min_move``)."""
    out = []
    for text in sweeps.split(","):
        points = int(text)
        if points == 0:
            out.append(("polish", dataclasses.replace(base, sweep_points=0, sweep_passes=1)))
            continue
        for margin in ([base.sweep_margin] if margins is None else [float(m) for m in margins.split(",")]):
            for move in ([base.sweep_min_move] if min_moves is None else [float(m) for m in min_moves.split(",")]):
                name = (f"sweep{points}" + (f"x{passes}" if passes > 1 else "")
                        + ("" if margins is None else f"_m{margin:g}") + ("" if min_moves is None else f"_move{move:g}"))
                out.append((name, dataclasses.replace(base, sweep_points=points, sweep_passes=passes,
                                                      sweep_margin=margin, sweep_min_move=move)))
    return out


def run_seed(robot, seed: int, planner, settings, cases) -> list[dict]:
    from vrrt_jax.demo import demo_problem

    scene, q_goal, _, goal_rgb = demo_problem(robot, seed, settings, planner.checker)
    problem, fine = planner._goal_problem(goal_rgb, None, scene, (1.0, 1.0, 1.0), None, None)
    result, search_s, _ = planner.run(problem, seed=seed, fine=fine)
    goal_loss = float(fine.value(jnp.asarray(q_goal, jnp.float32)))
    rows = []
    for name, refine in cases:
        planner.refine = refine
        report, refined, _ = planner.refine_result(result, fine, problem, seed=seed)
        out = planner.output(refined, problem, search_s, 0.0, q_goal, report)
        errors = np.abs(out.final_q - q_goal)
        rows.append(dict(robot=robot.name, seed=seed, variant=name, success=bool(out.success),
                         mean_joint_error=float(out.mean_joint_error), joint_errors=[float(e) for e in errors],
                         path_collision_free=bool(out.path_collision_free), final_loss=float(report["loss"]),
                         goal_loss=goal_loss, accepted=report["accepted"], moved=report["moved"],
                         swept_move=report["swept_move"], descents=report["descents"],
                         polish_seconds=report["seconds"], search_seconds=search_s,
                         iterations=out.iterations, settings=dataclasses.asdict(refine)))
        print(f"{robot.name} seed {seed} {name}: error {out.mean_joint_error:.3f} rad "
              f"({'yes' if out.success else 'no'}), polish {report['seconds']:.1f} s, sweep moved "
              f"{report['swept_move']:.3f} rad, {report['descents']} descents", flush=True)
    return rows


def write(rows: list[dict], meta: dict, path: str) -> None:
    names = list(dict.fromkeys(r["variant"] for r in rows))
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    summary = []
    for robot in robots:
        for name in names:
            mine = [r for r in rows if r["robot"] == robot and r["variant"] == name]
            summary.append([robot, name, f"{sum(r['success'] for r in mine)} / {len(mine)}",
                            f"{np.median([r['mean_joint_error'] for r in mine]):.3f}",
                            f"{np.median([r['polish_seconds'] for r in mine]):.1f}"])
    per_seed = []
    for robot in robots:
        for seed in dict.fromkeys(r["seed"] for r in rows if r["robot"] == robot):
            mine = {r["variant"]: r for r in rows if r["robot"] == robot and r["seed"] == seed}
            per_seed.append([robot, seed] + [
                f"{mine[n]['mean_joint_error']:.3f}{'' if mine[n]['success'] else ' ✗'}" if n in mine else "–"
                for n in names])
    md = [f"# Polish variants on the demo's search trees ({meta['settings']['size']}² search, "
          f"{meta['settings']['refine_size']}² polish)", "", markdown_stamp(meta), "",
          "`benchmarks/refine_sweep.py`: one search per seed, each polish variant on its tree. sweepN: the "
          "coordinate sweep of N values per joint (`RefineConfig.sweep_points`), Adam from its pose as well "
          "as from the node's, the swept one kept only if its loss ends `sweep_margin` lower. Success: "
          "collision-free path within 0.05 rad mean absolute joint error.", "",
          markdown_table(["robot", "variant", "success", "median error (rad)", "median polish (s)"], summary), "",
          "Mean joint error per seed (rad; ✗: failed):", "",
          markdown_table(["robot", "seed", *names], per_seed)]
    write_results(path, dict(meta, rows=rows), "\n".join(md) + "\n")


def main(argv=None):
    from vrrt_jax.demo import default_settings, demo_planner
    from vrrt_jax.robots import get_robot

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda,fetch")
    p.add_argument("--seeds", default="20-29")
    p.add_argument("--sweeps", default="0,16,32")
    p.add_argument("--passes", type=int, default=1)
    p.add_argument("--margins", help="RefineConfig.sweep_margin values of the sweeps (default: the demo's)")
    p.add_argument("--min-moves", help="RefineConfig.sweep_min_move values of the sweeps (default: the demo's)")
    p.add_argument("--views", type=int, help="goal cameras (default: the demo's for each robot, demo.DEMO_VIEWS)")
    p.add_argument("--model", help="Gaussian checkpoint to plan with instead of the shipped one ('{robot}': the robot's name)")
    p.add_argument("--tag", default="")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "diagnostics"))
    args = p.parse_args(argv)
    settings = default_settings()
    if settings.refine_size is None:
        p.error("the demo polishes only on a CPU (refine_size); run this on one")
    cases = variants(settings.refine, args.sweeps, args.passes, args.margins, args.min_moves)
    meta = stamp(dict(robots=args.robots, seeds=args.seeds, size=settings.size, refine_size=settings.refine_size,
                      variants={n: dataclasses.asdict(c) for n, c in cases}, model=args.model or "shipped",
                      views=args.views or "the demo's"))
    path = os.path.join(args.out, f"refine_sweep_{device_name()}{args.tag}")
    rows = []
    for robot_name in args.robots.split(","):
        robot, settings = get_robot(robot_name), default_settings(robot=robot_name)
        if args.views is not None:
            settings = dataclasses.replace(settings, views=args.views)
        gaussians = load_model(robot, args.model and args.model.format(robot=robot_name))
        planner = demo_planner(robot, settings, gaussians)
        for seed in parse_seeds(args.seeds):
            rows += run_seed(robot, seed, planner, settings, cases)
            write(rows, meta, path)
    print(f"wrote {path}.md")


if __name__ == "__main__":
    main()
