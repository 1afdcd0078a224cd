"""Can the model tell a half-turned joint from the goal? Failed demo runs that end with one joint
about half a turn off, scored against MuJoCo's images.

    python benchmarks/half_turns.py benchmarks/diagnostics/demo_rate_cpu_restarts2_tune*.json

For each failed run of a ``demo_rate.py`` results file whose final pose has a single joint off by
more than 2.5 rad (every other joint within 0.2 rad), at the demo's goal size: the mean squared
difference between MuJoCo's images of the true goal and of the final pose (what an exact model
would see), and the shipped model's loss at both poses against MuJoCo's image of the goal without
its obstacles (what ours sees; at the goal it is the model's own error). A difference between the
images far below the model's error at the goal means that error hides the half-turn. Writes ``benchmarks/diagnostics/half_turns_<device>.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os

import jax.numpy as jnp
import numpy as np

from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import default_settings, demo_checker, demo_problem
from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.models import load_model
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.objective import visual_goal
from vrrt_jax.robots import get_robot


def half_turned(run: dict) -> int | None:
    """The joint of a failed run that ends more than 2.5 rad off with every other within 0.2, else None."""
    err = np.asarray(run["joint_errors"])
    far = np.flatnonzero(err > 2.5)
    if run["success"] or len(far) != 1 or np.max(np.delete(err, far)) > 0.2:
        return None
    return int(far[0])


def model_preferred(run: dict) -> int | None:
    """The joint most off in a failed run whose final pose the model scored below the true goal, else None."""
    if run["success"] or not run["final_loss"] < run["goal_loss"]:
        return None
    return int(np.argmax(run["joint_errors"]))


def final_pose(run: dict) -> np.ndarray | None:
    """The run's final pose: recorded since 2026-12-24, or its chosen tree's with restarts."""
    if run.get("final_q") is not None:
        return np.asarray(run["final_q"], np.float64)
    chosen = [a for a in run.get("attempts") or [] if a["chosen"]]
    return np.asarray(chosen[0]["final_q"], np.float64) if chosen else None


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("results", nargs="+", help="demo_rate.py JSON files")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "diagnostics"))
    p.add_argument("--model", help="Gaussian checkpoint to score with instead of the shipped one; '{robot}' in the "
                                   "path is replaced by the robot's name")
    p.add_argument("--tag", default="", help="suffix of the results file name")
    p.add_argument("--model-preferred", action="store_true",
                   help="every failed run whose final pose the model scored below the goal (demo_rate's "
                        "'model prefers its answer'), half-turned or not; 'joint' is then the one most off")
    args = p.parse_args(argv)
    select = model_preferred if args.model_preferred else half_turned
    rows, robots = [], {}
    for path in args.results:
        for run in json.load(open(path))["runs"]:
            joint = select(run)
            if joint is None:
                continue
            if run["robot"] not in robots:  # (robot, its checker, Gaussians, kinematics), made once
                robot = get_robot(run["robot"])
                gaussians = load_model(robot, args.model and args.model.format(robot=robot.name))
                robots[run["robot"]] = (robot, demo_checker(robot), gaussians, make_kinematics(robot))
            robot, checker, gaussians, kinematics = robots[run["robot"]]
            settings = default_settings(robot=robot.name)
            _, q_goal, cameras, _ = demo_problem(robot, run["seed"], settings, checker)
            q_end = final_pose(run)
            if q_end is None:
                raise SystemExit(f"{path}: run {run['robot']} {run['seed']} has no final pose (rerun demo_rate.py)")
            with MujocoRenderer(robot, width=cameras[0].width, height=cameras[0].height,
                                supersample=settings.goal_supersample) as r:
                image_goal, image_end = (r.render_batch([q] * len(cameras), cameras, depth=False).rgb.astype(np.float64)
                                         for q in (q_goal, q_end))
            # The goal without its obstacles: the model's loss at the goal is then its own error alone.
            objective = visual_goal(gaussians, kinematics, cameras, image_goal.astype(np.float32))
            loss_goal, loss_end = (float(objective.value(jnp.asarray(q, jnp.float32))) for q in (q_goal, q_end))
            rows.append(dict(robot=robot.name, seed=run["seed"], joint=joint,
                             off=float(abs(q_end[joint] - q_goal[joint])),
                             joint_errors=np.abs(q_end - q_goal).tolist(),
                             images_mse=float(np.mean((image_goal - image_end) ** 2, axis=(1, 2, 3)).sum()),
                             loss_at_goal=loss_goal, loss_at_end=loss_end))
            print(rows[-1], flush=True)
    settings = default_settings()
    meta = stamp({"results": args.results, "selection": "model-preferred" if args.model_preferred else "half-turns",
                  "size": settings.goal_size, "model": args.model or "shipped",
                  "goal_supersample": settings.goal_supersample,
                  "views": {name: default_settings(robot=name).views for name in robots}})
    which = ("Failed demo runs whose final pose the model scored below the true goal ('joint': the one most off). "
             if args.model_preferred else
             "Failed demo runs ending with one joint more than 2.5 rad off (the rest within 0.2 rad). ")
    md = ("# " + ("Poses the model prefers to the goal" if args.model_preferred else "Half-turned joints")
          + ": what MuJoCo's images and the model see\n\n" + markdown_stamp(meta) + "\n" + which
          + "'Images differ': mean squared difference of MuJoCo's renders of the goal and of the final "
            "pose (no obstacles; summed over the demo's views, as the loss is). 'Model loss': the Gaussians (" + (args.model or "the shipped ones") + ") against MuJoCo's image of the goal without "
            "obstacles (at the goal: the model's own error).\n\n"
          + markdown_table(["robot", "seed", "joint", "off (rad)", "images differ (MSE)", "model loss at the goal",
                            "at the final pose", "model prefers"],
                           [[r["robot"], r["seed"], r["joint"] + 1, f"{r['off']:.2f}", f"{r['images_mse']:.2e}",
                             f"{r['loss_at_goal']:.3e}", f"{r['loss_at_end']:.3e}",
                             "the final pose" if r["loss_at_end"] < r["loss_at_goal"] else "the goal"] for r in rows]))
    write_results(os.path.join(args.out, f"half_turns_{device_name()}{args.tag}"), {**meta, "rows": rows}, md)


if __name__ == "__main__":
    main()
