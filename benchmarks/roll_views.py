"""How well does each demo camera see a joint? MuJoCo's images of a demo goal with one joint swept.

    python benchmarks/roll_views.py [--robot ur5e_robotiq] [--joint 6] [--seeds 0-9] [--views 2]

For each seed's demo goal, MuJoCo renders (no obstacles, supersampled as the demo's goals, at the
goal's size) the goal and the goal with joint ``--joint`` (1-based) set to ``--points`` values across
its range, from each of the demo's cameras (``demo.demo_cameras``: the default one, then turned 90
degrees at a time). Per camera and summed over the cameras (the loss sums its views): the mean squared
difference to the goal's image at the *rival*, the value 0.3 rad or more from the goal's (and from its
half turn) whose image is most alike, and at the half turn (the goal's value plus or minus pi, if within
the limits). An exact model can tell a rival from the goal only by that difference; our models' own
error at the goal is 1-3e-4 (``half_turns.py``). Writes ``benchmarks/diagnostics/roll_views_<device>_<robot>.{json,md}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import numpy as np

from demo_rate import parse_seeds  # benchmarks/ is on the path of a script run from it
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.demo import default_settings, demo_cameras, demo_checker, demo_problem
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.robots import get_robot


def wrapped(a: np.ndarray) -> np.ndarray:
    """Angles folded into [-pi, pi)."""
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def sweep_seed(robot, seed: int, joint: int, points: int, settings) -> dict:
    """The differences to the goal's images along ``joint`` (0-based) for ``seed``'s demo goal."""
    _, q_goal, _, _ = demo_problem(robot, seed, settings, demo_checker(robot))
    size = settings.goal_size
    cams = demo_cameras(robot, size, settings.views)
    values = np.linspace(robot.lower[joint], robot.upper[joint], points)
    half = [v for v in (q_goal[joint] + np.pi, q_goal[joint] - np.pi) if robot.lower[joint] <= v <= robot.upper[joint]]
    with MujocoRenderer(robot, width=size, height=size, supersample=settings.goal_supersample) as r:
        def images(q):
            return r.render_batch([q] * len(cams), cams, depth=False).rgb.astype(np.float64)

        goal = images(q_goal)

        def mse(v):  # [V]
            q = q_goal.copy()
            q[joint] = v
            return np.mean((images(q) - goal) ** 2, axis=(1, 2, 3))

        swept = np.stack([mse(v) for v in values])  # [points, V]
        half_mse = np.stack([mse(v) for v in half]).min(axis=0) if half else None
    off = np.abs(wrapped(values - q_goal[joint]))
    rival = (off >= 0.3) & (off <= np.pi - 0.3)
    per_view = swept[rival].min(axis=0)
    total = swept.sum(axis=1)
    i = int(np.flatnonzero(rival)[np.argmin(total[rival])])
    return dict(seed=seed, goal_value=float(q_goal[joint]), rival_per_view=per_view.tolist(),
                rival_value=float(values[i]), rival_total=float(total[i]),
                half_turn_per_view=None if half_mse is None else half_mse.tolist(),
                half_turn_total=None if half_mse is None else float(half_mse.sum()))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="ur5e_robotiq")
    p.add_argument("--joint", type=int, help="1-based (default: the last)")
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--views", type=int, default=2, help="demo cameras (default 2)")
    p.add_argument("--points", type=int, default=73, help="values across the joint's range")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "diagnostics"))
    args = p.parse_args(argv)
    robot = get_robot(args.robot)
    joint = (args.joint or robot.dof) - 1
    if not 0 <= joint < robot.dof:
        p.error(f"--joint: {robot.name} has joints 1 to {robot.dof}")
    settings = dataclasses.replace(default_settings(robot=robot.name), views=args.views)
    meta = stamp(dict(robot=robot.name, joint=joint + 1, joint_name=robot.joint_names[joint], seeds=args.seeds,
                      views=args.views, points=args.points, size=settings.goal_size,
                      goal_supersample=settings.goal_supersample))
    rows = []
    for seed in parse_seeds(args.seeds):
        rows.append(sweep_seed(robot, seed, joint, args.points, settings))
        print(rows[-1], flush=True)

    def cells(values):
        return " / ".join(f"{v:.1e}" for v in values)

    md = (f"# How the demo's cameras see {robot.name}'s joint {joint + 1} ({robot.joint_names[joint]})\n\n"
          + markdown_stamp(meta)
          + f"\nMuJoCo's images (no obstacles, {settings.goal_size}², {settings.goal_supersample}×{settings.goal_supersample} "
            "samples a pixel) of each demo goal and of the goal with this joint swept over its range "
            f"({args.points} values). Mean squared difference to the goal's images, per camera (1: the default, 2: turned "
            "90°, ...; each at its own most alike value) and summed: at the rival (the value 0.3 rad or more from the goal's and from its half turn "
            "that looks most alike, by the sum) and at the half turn. Our models' own error at the goal is 1–3·10⁻⁴.\n\n"
          + markdown_table(["seed", "goal (rad)", "rival per camera", "rival: value (rad), sum", "half turn per camera",
                            "half turn, sum"],
                           [[r["seed"], f"{r['goal_value']:.2f}", cells(r["rival_per_view"]),
                             f"{r['rival_value']:.2f}, {r['rival_total']:.1e}",
                             cells(r["half_turn_per_view"]) if r["half_turn_per_view"] else "–",
                             f"{r['half_turn_total']:.1e}" if r["half_turn_total"] is not None else "–"]
                            for r in rows]))
    write_results(os.path.join(args.out, f"roll_views_{device_name()}_{robot.name}"), {**meta, "rows": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
