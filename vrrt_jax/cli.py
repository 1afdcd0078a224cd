"""The ``vrrt`` command.

Every failure the user can cause (unknown robot, bad configuration, bad file,
unwritable output) ends in one line on stderr and exit status 2, never a
traceback. Internal errors still show a traceback: they are bugs.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import vrrt_jax  # noqa: F401  (chooses the GL backend)
from vrrt_jax.io import OutputError, write_image
from vrrt_jax.robots import ROBOT_NAMES, RobotError, get_robot
from vrrt_jax.scene import Scene, SceneError, generate_scene

USER_ERRORS = (RobotError, SceneError, OutputError, ValueError, FileNotFoundError, PermissionError)


class CliError(Exception):
    """A user-facing error: printed as one line."""


class Parser(argparse.ArgumentParser):
    """Argument errors (unknown flag, missing or mistyped value) are ``CliError`` s, so one line
    too. Subcommand parsers are of this class as well (``add_subparsers`` uses the parent's)."""

    def error(self, message):
        raise CliError(f"{message} (see `{self.prog} --help`)")


def parse_q(text: str, robot, flag: str = "--q") -> np.ndarray:
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise CliError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
    return robot.check_q(values, flag)


def load_scene(path: str | None, robot) -> Scene | None:
    if path is None:
        return None
    scene = Scene.load(path)
    if scene.robot != robot.name:
        raise CliError(f"--scene: {path!r} is a scene for {scene.robot!r}, not {robot.name!r}")
    return scene


def check_out_dir(path: str, flag: str = "--out") -> None:
    """Fail before any work if the output folder ``path`` cannot be made or written."""
    import os

    path = os.path.abspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise CliError(f"{flag}: {path!r} is a file, not a folder")
    parent = path
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise CliError(f"{flag}: {path!r} cannot be created ({parent!r} is a file)")
    if not os.access(parent, os.W_OK):
        raise CliError(f"{flag}: {parent!r} is not writable")


def check_range(flag: str, value: int, lo: int, hi: int | None = None) -> None:
    if value < lo or (hi is not None and value > hi):
        raise CliError(f"{flag}: expected an integer in [{lo}, {hi}], got {value}" if hi is not None
                       else f"{flag}: expected an integer >= {lo}, got {value}")


def configuration(args, robot) -> np.ndarray:
    """The configuration named by --q, --random-q/--seed, or the start pose."""
    if args.q is not None and args.random_q:
        raise CliError("give either --q or --random-q, not both")
    if args.q is not None:
        return parse_q(args.q, robot)
    if args.random_q:
        return robot.random_q(np.random.default_rng(args.seed))
    return robot.q_start.copy()


# ----------------------------------------------------------------- commands


def cmd_robots(args) -> int:
    rows = []
    for name in ROBOT_NAMES:
        r = get_robot(name)
        rows.append(
            dict(
                name=name,
                dof=r.dof,
                joints=list(r.joint_names),
                lower=[round(float(x), 4) for x in r.lower],
                upper=[round(float(x), 4) for x in r.upper],
                q_start=[round(float(x), 4) for x in r.q_start],
                source=r.source,
            )
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        print(f"{row['name']}  ({row['dof']} DoF)  assets: {row['source']}")
        for j, lo, hi, q0 in zip(row["joints"], row["lower"], row["upper"], row["q_start"]):
            print(f"    {j:32s} [{lo:+8.4f}, {hi:+8.4f}]  start {q0:+.4f}")
    return 0


def cmd_render(args) -> int:
    from vrrt_jax.render.mujoco import MujocoRenderer, RenderOptions

    robot = get_robot(args.robot)
    if not 8 <= args.size <= 4096:
        raise CliError(f"--size must be in [8, 4096], got {args.size}")
    q = configuration(args, robot)
    scene = load_scene(args.scene, robot)
    camera = robot.camera(args.size)
    if args.renderer == "mujoco":
        with MujocoRenderer(robot, scene, width=args.size, height=args.size) as r:
            rgb = r.render(q, camera, RenderOptions(show_obstacles=scene is not None), depth=False).rgb
    else:
        if scene is not None:
            raise CliError("--scene: the Gaussian renderer draws the robot only; drop --scene or use --renderer mujoco")
        rgb = render_gaussians(robot, q, camera, args.model)
    write_image(args.out, rgb)
    if not args.quiet:
        print(f"wrote {args.out}  ({args.renderer}, {robot.name}, q = {np.array2string(q, precision=4)})")
    return 0


def load_gaussians(robot, model_path: str | None):
    """The shipped model of ``robot``, or the checkpoint at ``model_path``."""
    from vrrt_jax.models import load_shipped
    from vrrt_jax.render import checkpoint

    if model_path is None:
        return load_shipped(robot)
    rg, _ = checkpoint.load(model_path, robot)
    return rg


def render_gaussians(robot, q, camera, model_path: str | None) -> np.ndarray:
    import jax
    import jax.numpy as jnp

    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.render.gaussians import render_q
    from vrrt_jax.render.rasterize import RasterConfig

    rg = load_gaussians(robot, model_path)
    raster = RasterConfig(max_gaussians_per_tile=1024)
    # One compiled program (cached across runs), not op by op.
    render = jax.jit(lambda rg, kin, q, camera: render_q(rg, kin, q, camera, jnp.ones(3), raster).rgb)
    return np.asarray(render(rg, make_kinematics(robot), jnp.asarray(q, jnp.float32), camera))


def cmd_fit(args) -> int:
    import dataclasses

    from vrrt_jax.io import _check_writable
    from vrrt_jax.render import checkpoint
    from vrrt_jax.render.fit import FitConfig, evaluate, fit

    robot = get_robot(args.robot)
    _check_writable(args.out, name="--out")
    if not args.out.endswith(".npz"):
        raise CliError(f"--out: checkpoints are .npz files, got {args.out!r}")
    for flag, value, lo, hi in (("--eval-poses", args.eval_poses, 1, None), ("--eval-size", args.eval_size, 8, 4096)):
        check_range(flag, value, lo, hi)
    # FitConfig checks its fields; its errors name them, here renamed to the flags.
    flags = {"n_gaussians": "--gaussians", "steps": "--steps", "image_size": "--size", "n_poses": "--poses",
             "seed": "--seed"}
    try:
        config = dataclasses.replace(FitConfig(), **{f: getattr(args, flag[2:]) for f, flag in flags.items()})
    except ValueError as e:
        field, _, why = str(e).partition(":")
        raise CliError(f"{flags.get(field, field)}:{why}") from None
    rg, history = fit(robot, config, progress=not args.quiet)
    ev = evaluate(rg, robot, n_poses=args.eval_poses, size=args.eval_size, progress=not args.quiet)
    meta = {"fit": config.to_json(), "heldout": {k: v for k, v in ev.items() if k != "per_view"}}
    checkpoint.save(args.out, rg, meta, robot=robot)
    summary = {"out": args.out, "robot": robot.name, "n_gaussians": args.gaussians, "heldout_psnr_db": ev["psnr"],
               "eval_size": args.eval_size, "fit_seconds": history.get("train_s")}
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(f"wrote {args.out}  ({robot.name}, {args.gaussians} Gaussians, held-out PSNR {ev['psnr']:.2f} dB "
              f"at {args.eval_size}x{args.eval_size})")
    return 0


def cmd_scene(args) -> int:
    robot = get_robot(args.robot)
    scene = generate_scene(robot, args.seed, n_boxes=args.boxes)
    scene.save(args.out)
    if not args.quiet:
        print(f"wrote {args.out}  ({len(scene.boxes)} boxes for {robot.name}, seed {args.seed})")
    return 0


def planner_settings(args):
    from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams

    check_range("--batch", args.batch, 1)
    check_range("--capacity", args.capacity, args.batch + 1)
    check_range("--iterations", args.iterations, 1)
    config = PlannerConfig(capacity=args.capacity, batch_size=args.batch, history_length=max(args.iterations, 1))
    params = PlannerParams(max_iterations=args.iterations)
    return config, params


def write_plan_outputs(out_dir, robot, scene, camera, goal_rgb, out, *, plots: bool, true_goal=None, frontier_size=200,
                       progress: bool = False):
    """result.json, path animation (GIF + MP4), final/overlay/strip images, plots.

    progress: a bar on stderr over the output steps (rendering dominates).
    """
    import os

    from tqdm import tqdm

    from vrrt_jax.io import write_text_atomic
    from vrrt_jax.viz.animation import path_frames, write_animation, write_comparison_images

    os.makedirs(out_dir, exist_ok=True)
    files = {}
    bar = tqdm(total=6 if plots else 5, desc="outputs", unit="step", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)

    def step(name):
        bar.set_postfix_str(name, refresh=False)
        bar.update(1)

    with bar:
        frames = path_frames(robot, scene, out.path, camera, goal_rgb, n_frames=min(60, max(12, 4 * len(out.path))))
        step("frames")
        files["animation_gif"] = write_animation(os.path.join(out_dir, "path.gif"), frames)
        step("path.gif")
        files["animation_mp4"] = write_animation(os.path.join(out_dir, "path.mp4"), frames)
        step("path.mp4")
        files.update(write_comparison_images(out_dir, robot, scene, out.path, camera, goal_rgb))
        step("final/overlay/strip")
        from vrrt_jax.viz.plots import save_plan_arrays, write_plots

        files["plan_arrays"] = save_plan_arrays(os.path.join(out_dir, "plan.npz"), out.result,
                                                frontier_size=frontier_size, goal_q=true_goal)
        step("plan.npz")
        if plots:
            tree_png, progress_png = write_plots(out.result, out_dir, frontier_size=frontier_size, goal_q=true_goal)
            files.update(tree=tree_png, progress=progress_png)
            step("plots")
    summary = out.summary()
    summary.update(robot=robot.name, files={k: os.path.basename(v) for k, v in files.items()})
    if true_goal is not None:
        summary["true_goal"] = [float(x) for x in true_goal]
    write_text_atomic(os.path.join(out_dir, "result.json"), json.dumps(summary, indent=2) + "\n")
    return summary


def cmd_plan(args) -> int:
    from vrrt_jax.api import Planner
    from vrrt_jax.io import read_image

    robot = get_robot(args.robot)
    check_out_dir(args.out)
    goal = read_image(args.goal_image, name="--goal-image")
    size = goal.shape[0]
    if goal.shape[0] != goal.shape[1]:
        raise CliError(f"--goal-image: the default camera is square; got {goal.shape[1]}x{goal.shape[0]}")
    if args.size is not None and args.size != size:
        raise CliError(f"--goal-image is {size}x{size} but --size is {args.size}")
    search = size if args.search_size is None else args.search_size
    if not (8 <= search <= size and size % search == 0):
        raise CliError(f"--search-size must divide the goal image size {size} (and be at least 8), got {search}")
    start = parse_q(args.start, robot, "--start") if args.start else None
    scene = load_scene(args.scene, robot)
    config, params = planner_settings(args)
    planner = Planner(robot, load_gaussians(robot, args.model), size=search, config=config, params=params,
                      refine_size=size if search < size else None)
    out = planner.plan(goal, q_start=start, scene=scene, seed=args.seed, progress=not args.quiet)
    summary = write_plan_outputs(args.out, robot, scene, robot.camera(size), goal, out, plots=args.plots,
                                 progress=not args.quiet)
    report(args, summary)
    return 0


def report(args, summary):
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "path"}))
    elif not args.quiet:
        keys = ("success", "mean_joint_error", "path_collision_free", "final_loss", "path_length", "iterations",
                "n_nodes", "stop_reason", "seconds", "compile_seconds")
        for k in keys:
            if summary.get(k) is not None:
                v = summary[k]
                print(f"{k:20s} {v:.4f}" if isinstance(v, float) else f"{k:20s} {v}")
        print(f"outputs in {args.out}")


def cmd_demo(args) -> int:
    from vrrt_jax import demo

    get_robot(args.robot)
    if args.size is not None and not 8 <= args.size <= 4096:
        raise CliError(f"--size must be in [8, 4096], got {args.size}")
    check_out_dir(args.out)
    summary = demo.run_demo(args.robot, seed=args.seed, out_dir=args.out, size=args.size, progress=not args.quiet)
    report(args, summary)
    return 0


def cmd_plot(args) -> int:
    import os

    from vrrt_jax.viz.plots import load_plan_arrays, write_plots

    path = os.path.join(args.result, "plan.npz")
    result, frontier_size, goal_q = load_plan_arrays(path)
    files = write_plots(result, args.out or args.result, frontier_size=frontier_size, goal_q=goal_q)
    if not args.quiet:
        print("wrote " + ", ".join(files))
    return 0


# ------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="vrrt", description="Visual-RRT: plan robot motions toward goal images.")
    p.add_argument("--compile-cache", metavar="DIR",
                   help="persistent JAX compilation cache folder, or 'off' (default: $VRRT_COMPILE_CACHE, else "
                        "$JAX_COMPILATION_CACHE_DIR, else ~/.cache/vrrt_jax/jax)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("robots", help="list the built-in robots")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(fn=cmd_robots)

    s = sub.add_parser("render", help="render a robot configuration to an image")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--q", help="joint values v1,v2,... (rad); default: the start pose")
    s.add_argument("--random-q", action="store_true", help="a configuration uniform within the limits")
    s.add_argument("--seed", type=int, default=0, help="seed for --random-q")
    s.add_argument("--scene", help="scene JSON (obstacles are drawn)")
    s.add_argument("--size", type=int, default=480, help="image width and height (px)")
    s.add_argument("--renderer", choices=("mujoco", "gaussians"), default="mujoco",
                   help="MuJoCo ground truth, or the differentiable robot Gaussians")
    s.add_argument("--model", help="Gaussian checkpoint (.npz) for --renderer gaussians; default: the shipped one")
    s.add_argument("--out", required=True, help="output .png")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_render)

    s = sub.add_parser("fit", help="fit robot Gaussians to MuJoCo renders")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--out", required=True, help="output checkpoint (.npz)")
    s.add_argument("--gaussians", type=int, default=10000)
    s.add_argument("--steps", type=int, default=3000)
    s.add_argument("--size", type=int, default=256, help="training image size (px)")
    s.add_argument("--poses", type=int, default=200, help="training configurations (12 views each)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--eval-poses", type=int, default=8)
    s.add_argument("--eval-size", type=int, default=480)
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--json", action="store_true", help="print a JSON summary")
    s.set_defaults(fn=cmd_fit)

    def planner_flags(s):
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--batch", type=int, default=32, help="expansions per iteration")
        s.add_argument("--capacity", type=int, default=4096, help="maximum tree nodes")
        s.add_argument("--iterations", type=int, default=1000, help="iteration limit")
        s.add_argument("--plots", action="store_true", help="also write tree and progression plots")
        s.add_argument("--quiet", action="store_true")
        s.add_argument("--json", action="store_true", help="print the summary as JSON")

    s = sub.add_parser("plan", help="plan toward a goal image")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--goal-image", required=True, help="goal image (PNG/JPEG, square, from the default camera)")
    s.add_argument("--start", help="start configuration v1,v2,... (default: the robot's start pose)")
    s.add_argument("--scene", help="scene JSON with the obstacles")
    s.add_argument("--model", help="Gaussian checkpoint (.npz); default: the shipped one")
    s.add_argument("--size", type=int, help="expected goal image size (px)")
    s.add_argument("--search-size", type=int, help="search on the goal image area-averaged to this size (it must "
                   "divide the goal's size), then polish the best pose on the full image (default: search at full size)")
    s.add_argument("--out", required=True, help="output folder")
    planner_flags(s)
    s.set_defaults(fn=cmd_plan)

    s = sub.add_parser("demo", help="plan to a generated goal image and report success")
    s.add_argument("--robot", default="panda", help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--size", type=int, default=None, help="image size (default: 96 on CPU, 480 on GPU)")
    s.add_argument("--out", default="vrrt_demo", help="output folder")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_demo)

    s = sub.add_parser("plot", help="tree and progression plots of a `vrrt plan` output folder")
    s.add_argument("--result", required=True, help="folder written by `vrrt plan` or `vrrt demo`")
    s.add_argument("--out", help="where to write the plots (default: the result folder)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_plot)

    s = sub.add_parser("scene", help="generate a scene of box obstacles")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--boxes", type=int, default=10)
    s.add_argument("--out", required=True, help="output .json")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_scene)

    from vrrt_jax.bench.cli import register as register_bench

    register_bench(sub)  # vrrt bench make-dataset | run | report | methods
    return p


def main(argv=None) -> int:
    from vrrt_jax import compile_cache

    try:
        args = build_parser().parse_args(argv)
        compile_cache.enable(compile_cache.resolve(args.compile_cache))
        return args.fn(args)
    except (CliError, *USER_ERRORS) as e:
        msg = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        print(f"vrrt: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vrrt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
