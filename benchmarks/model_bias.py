"""Where does the shipped model's image loss put its minimum, by image size?

    python benchmarks/model_bias.py [--robots panda,ur5e,fetch] [--sizes 96,192] [--seeds 0-2] [--steps 300]

For the demo's goals (same scenes and sampler as ``vrrt demo --seed S``), Adam
starts *at the true goal* on the loss of the shipped Gaussians against the
MuJoCo goal image and runs ``--steps`` steps. How far it drifts is the
model's bias at that size: a planner, however good its search, cannot end
closer than the minimum it descends into. Also per joint: the loss's
curvature at the goal (finite differences, 0.05 rad) and MuJoCo's own image
change for 0.05 rad, which shows joints the image barely determines. Writes
``benchmarks/results/model_bias_<device>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax

import vrrt_jax  # noqa: F401
from demo_rate import parse_seeds  # benchmarks/ is on the path of a script run from it
from vrrt_jax.bench.gradient import joint_visibility
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results

STEP = 0.05  # rad, finite-difference step per joint


def measure(robot, seed: int, sizes: list[int], steps: int, learning_rate: float) -> list[dict]:
    from vrrt_jax.collision import make_checker
    from vrrt_jax.demo import sample_goal
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.models import load_shipped
    from vrrt_jax.planning.validity import start_free_test
    from vrrt_jax.render.mujoco import MujocoRenderer
    from vrrt_jax.render.objective import visual_goal
    from vrrt_jax.scene import generate_scene

    checker = make_checker(robot, n_slots=10)
    scene = generate_scene(robot, seed, accept=start_free_test(checker, robot))
    q_goal = sample_goal(robot, scene, np.random.default_rng(seed))
    gaussians, kinematics = load_shipped(robot), make_kinematics(robot)
    rows = []
    for size in sizes:
        camera = robot.camera(size)
        with MujocoRenderer(robot, width=size, height=size) as r:
            goal = r.render(q_goal, camera, depth=False).rgb
        mujoco_change = joint_visibility(robot, size, delta=STEP, poses=[q_goal]).tolist()
        value_and_grad = jax.jit(visual_goal(gaussians, kinematics, camera, goal).value_and_grad)
        q = jnp.asarray(q_goal, jnp.float32)
        opt = optax.adam(learning_rate)
        state = opt.init(q)
        loss_goal = float(value_and_grad(q)[0])
        for _ in range(steps):
            loss, grad = value_and_grad(q)
            updates, state = opt.update(grad, state)
            q = optax.apply_updates(q, updates)
        drift = np.asarray(q, np.float64) - q_goal
        curvature = []
        for e in np.eye(robot.dof):
            lp = float(value_and_grad(jnp.asarray(q_goal + STEP * e, jnp.float32))[0])
            lm = float(value_and_grad(jnp.asarray(q_goal - STEP * e, jnp.float32))[0])
            curvature.append((lp + lm - 2 * loss_goal) / STEP**2)
        rows.append(dict(robot=robot.name, seed=seed, size=size, loss_at_goal=loss_goal, loss_at_minimum=float(loss),
                         mean_abs_drift=float(np.mean(np.abs(drift))), drift=drift.tolist(),
                         curvature=curvature, mujoco_image_change=mujoco_change))
        print(f"{robot.name} seed {seed} {size}²: drift {rows[-1]['mean_abs_drift']:.3f} rad "
              f"(per joint {np.round(drift, 3)})", flush=True)
    return rows


def main(argv=None):
    from vrrt_jax.robots import get_robot

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--sizes", default="96,192")
    p.add_argument("--seeds", default="0-2")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--learning-rate", type=float, default=3e-3)
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    meta = stamp(dict(robots=args.robots, sizes=sizes, seeds=args.seeds, steps=args.steps,
                      learning_rate=args.learning_rate, finite_difference_step=STEP))
    runs = []
    for name in args.robots.split(","):
        robot = get_robot(name)
        for seed in parse_seeds(args.seeds):
            runs += measure(robot, seed, sizes, args.steps, args.learning_rate)
            write(args.out, meta, runs)


def write(out, meta, runs):
    table = []
    for (name, size) in dict.fromkeys((r["robot"], r["size"]) for r in runs):
        rs = [r for r in runs if r["robot"] == name and r["size"] == size]
        drifts = [r["mean_abs_drift"] for r in rs]
        per_joint = np.mean([np.abs(r["drift"]) for r in rs], axis=0)
        change = np.mean([r["mujoco_image_change"] for r in rs], axis=0)
        table.append([name, f"{size}²", len(rs), f"{min(drifts):.3f}–{max(drifts):.3f}",
                      " ".join(f"{x:.3f}" for x in per_joint), " ".join(f"{x:.1e}" for x in change)])
    md = ("# Model bias: Adam started at the true goal, by image size\n\n" + markdown_stamp(meta)
          + f"\nGoals of `vrrt demo --seed S`; {meta['settings']['steps']} Adam steps (learning rate "
          f"{meta['settings']['learning_rate']}) on the shipped model's image loss against MuJoCo's goal image. "
          f"MuJoCo image change: mean squared change of MuJoCo's own render for {STEP} rad of each joint.\n\n"
          + markdown_table(["robot", "size", "goals", "mean drift (rad), range", "mean |drift| per joint (rad)",
                            "MuJoCo image change per joint"], table))
    write_results(os.path.join(out, f"model_bias_{device_name()}"), {**meta, "runs": runs}, md)


if __name__ == "__main__":
    main()
