"""The ``vrrt`` command.

Every failure the user can cause (unknown robot, bad configuration, bad file,
unwritable output) ends in one line on stderr and exit status 2, never a
traceback. Internal errors still show a traceback: they are bugs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401  (chooses the GL backend)
from vrrt_jax import compile_cache, demo
from vrrt_jax.api import Planner
from vrrt_jax.bench.cli import register as register_bench
from vrrt_jax.camera import Camera, CameraError, scale_camera
from vrrt_jax.io import (OutputError, check_image_path, check_out_dir, check_writable, read_image, read_mask,
                         write_image, write_mask)
from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.models import load_model
from vrrt_jax.outputs import write_plan_outputs
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams
from vrrt_jax.render import checkpoint
from vrrt_jax.render.fit import FitConfig, evaluate, fit
from vrrt_jax.render.gaussians import render_q
from vrrt_jax.render.mujoco import MAX_SIZE as MAX_RENDER_SIZE
from vrrt_jax.render.mujoco import MujocoRenderer, RenderOptions, obstacle_pixels
from vrrt_jax.render.objective import cut_out
from vrrt_jax.render.rasterize import RasterConfig
from vrrt_jax.robots import ROBOT_NAMES, RobotError, get_robot
from vrrt_jax.scene import Scene, SceneError, generate_scene
from vrrt_jax.viz.plots import load_plan_arrays, write_plots

USER_ERRORS = (RobotError, SceneError, CameraError, OutputError, ValueError, FileNotFoundError, PermissionError)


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


def parse_numbers(text: str, flag: str, n: int) -> list[float]:
    """``n`` comma-separated finite numbers."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise CliError(f"{flag}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n or not all(np.isfinite(values)):
        raise CliError(f"{flag}: expected {n} comma-separated finite numbers, got {text!r}")
    return values


def load_camera(path: str, robot, flag: str = "--camera") -> Camera:
    """A camera file (its pose in ``robot``'s base frame) as a world-frame ``Camera``."""
    try:
        return Camera.load(path, robot.T_world_base)
    except CameraError as e:
        raise CliError(f"{flag}: {e}") from None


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
    robot = get_robot(args.robot)
    if args.camera is not None and args.size is not None:
        raise CliError("give --size or --camera, not both (the camera file sets the image size)")
    size = 480 if args.size is None else args.size
    if not 8 <= size <= 4096:
        raise CliError(f"--size must be in [8, 4096], got {size}")
    q = configuration(args, robot)
    scene = load_scene(args.scene, robot)
    camera = robot.camera(size) if args.camera is None else load_camera(args.camera, robot)
    check_image_path(args.out)
    if args.mask_out is not None:
        check_image_path(args.mask_out, mask=True, name="--mask-out")
    check_range("--supersample", args.supersample, 1, 16)
    if args.renderer == "mujoco":
        if max(camera.width, camera.height) * args.supersample > MAX_RENDER_SIZE:
            raise CliError(f"--supersample: {camera.width}x{camera.height} times {args.supersample} is more than "
                           f"{MAX_RENDER_SIZE} px a side")
        with MujocoRenderer(robot, scene, width=camera.width, height=camera.height, supersample=args.supersample) as r:
            frame = r.render(q, camera, RenderOptions(show_obstacles=scene is not None, show_floor=args.floor),
                             depth=False)
        rgb = frame.rgb
    else:
        for flag, given in (("--scene", scene is not None), ("--floor", args.floor), ("--mask-out", args.mask_out),
                            ("--supersample", args.supersample != 1)):
            if given:
                raise CliError(f"{flag}: the Gaussian renderer draws the robot only; drop {flag} or use --renderer mujoco")
        rgb = render_gaussians(robot, q, camera, args.model)
    write_image(args.out, rgb)
    if args.mask_out is not None:
        write_mask(args.mask_out, frame.mask)
    if not args.quiet:
        print(f"wrote {args.out}{' and ' + args.mask_out if args.mask_out else ''}  ({args.renderer}, {robot.name}, "
              f"{camera.width}x{camera.height}, q = {np.array2string(q, precision=4)})")
    return 0


def cmd_camera(args) -> int:
    """Write a camera file: the robot's default camera, moved or resized by the flags."""
    robot = get_robot(args.robot)
    check_writable(args.out, name="--out")
    if not args.out.endswith(".json"):
        raise CliError(f"--out: camera files are .json files, got {args.out!r}")
    T_base_world = np.linalg.inv(robot.T_world_base)
    to_base = lambda p: (T_base_world[:3, :3] @ np.asarray(p, float) + T_base_world[:3, 3]).tolist()
    eye = parse_numbers(args.eye, "--eye", 3) if args.eye else to_base(robot.camera_eye)
    target = parse_numbers(args.target, "--target", 3) if args.target else to_base(robot.camera_target)
    up = parse_numbers(args.up, "--up", 3) if args.up else (T_base_world[:3, :3] @ [0.0, 0.0, 1.0]).tolist()
    width = args.width
    height = width if args.height is None else args.height
    for flag, v in (("--width", width), ("--height", height)):
        check_range(flag, v, 8, 4096)
    fovy = robot.camera_fovy if args.fovy is None else args.fovy
    if not 0.0 < fovy < 180.0:
        raise CliError(f"--fovy: expected degrees in (0, 180), got {fovy}")
    fy = 0.5 * height / np.tan(np.radians(fovy) / 2.0)
    d = dict(width=width, height=height, fx=fy, fy=fy, cx=0.5 * width, cy=0.5 * height, eye=eye, target=target, up=up)
    for k in ("fx", "fy", "cx", "cy"):
        if getattr(args, k) is not None:
            d[k] = getattr(args, k)
    try:
        camera = Camera.from_json(d, robot.T_world_base)
    except CameraError as e:
        field, _, why = str(e).partition(":")
        flag = {"fx": "--fx", "fy": "--fy", "cx": "--cx", "cy": "--cy", "look_at": "--eye/--target/--up"}.get(field)
        raise CliError(f"{flag}:{why}" if flag else str(e)) from None
    camera.save(args.out, robot.T_world_base)
    if not args.quiet:
        print(f"wrote {args.out}  ({robot.name}, {width}x{height}, fx {float(camera.fx):.1f}, eye {np.round(eye, 3).tolist()}"
              f" -> target {np.round(target, 3).tolist()} in the base frame)")
    return 0


def render_gaussians(robot, q, camera, model_path: str | None) -> np.ndarray:
    rg = load_model(robot, model_path)
    raster = RasterConfig(max_gaussians_per_tile=1024)
    # One compiled program (cached across runs), not op by op.
    render = jax.jit(lambda rg, kin, q, camera: render_q(rg, kin, q, camera, jnp.ones(3), raster).rgb)
    return np.asarray(render(rg, make_kinematics(robot), jnp.asarray(q, jnp.float32), camera))


def cmd_fit(args) -> int:
    robot = get_robot(args.robot)
    check_writable(args.out, name="--out")
    if not args.out.endswith(".npz"):
        raise CliError(f"--out: checkpoints are .npz files, got {args.out!r}")
    for flag, value, lo, hi in (("--eval-poses", args.eval_poses, 1, None), ("--eval-size", args.eval_size, 8, 4096)):
        check_range(flag, value, lo, hi)
    # FitConfig checks its fields; its errors name them, here renamed to the flags.
    flags = {"n_gaussians": "--gaussians", "steps": "--steps", "image_size": "--size", "n_poses": "--poses",
             "seed": "--seed", "supersample": "--supersample"}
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
    check_range("--batch", args.batch, 1)
    check_range("--capacity", args.capacity, args.batch + 1)
    check_range("--iterations", args.iterations, 1)
    config = PlannerConfig(capacity=args.capacity, batch_size=args.batch, history_length=max(args.iterations, 1))
    params = PlannerParams(max_iterations=args.iterations)
    return config, params


def goal_views(args, robot):
    """The goal images, their cameras, masks and backgrounds named on the command line, checked.

    Returns (goals [V, H, W, 3], cameras [V], background: RGB [3] or [V, H, W, 3], masks [V, H, W] or None,
    views: what each view was made of, for result.json).
    """

    images, cams = args.goal_image, args.camera or []
    masks, backgrounds = args.mask or [], args.background or []
    n = len(images)
    for flag, given in (("--camera", cams), ("--mask", masks), ("--background", backgrounds)):
        if given and len(given) != n:
            raise CliError(f"{flag}: {n} --goal-image but {len(given)} {flag}; give one {flag} per --goal-image, "
                           "in the same order")
    if n > 1 and not cams:
        raise CliError(f"--camera: {n} --goal-image need one --camera each (the views' camera files)")
    if backgrounds and args.background_color is not None:
        raise CliError("give --background or --background-color, not both")
    goals, cameras = [], []
    for i, path in enumerate(images):
        goal = read_image(path, name="--goal-image")
        h, w = goal.shape[:2]
        if cams:
            camera = load_camera(cams[i], robot)
            if (camera.width, camera.height) != (w, h):
                raise CliError(f"--goal-image: {path!r} is {w}x{h} (WxH) but its camera {cams[i]!r} is "
                               f"{camera.width}x{camera.height}")
        else:
            if h != w:
                raise CliError(f"--goal-image: the default camera is square; got {w}x{h} (give the image's --camera file)")
            camera = robot.camera(w)
        if goals and goal.shape != goals[0].shape:
            raise CliError(f"--goal-image: all views must share one image size (they are rendered as one batch); "
                           f"{images[0]!r} is {goals[0].shape[1]}x{goals[0].shape[0]}, {path!r} is {w}x{h}")
        goals.append(goal)
        cameras.append(camera)
    goals = np.stack(goals)
    size = goals.shape[1:3]
    if backgrounds:
        background = np.stack([read_image(p, size=size, name="--background") for p in backgrounds])
    elif args.background_color is not None:
        background = np.asarray(parse_numbers(args.background_color, "--background-color", 3), np.float32)
        if background.min() < 0 or background.max() > 1:
            raise CliError(f"--background-color: expected R,G,B in [0, 1], got {args.background_color!r}")
    else:
        background = np.ones(3, np.float32)
    mask = np.stack([read_mask(p, size=size, name="--mask") for p in masks]) if masks else None
    if mask is not None:
        empty = [masks[i] for i in range(n) if mask[i].max() == 0]
        if empty:
            raise CliError(f"--mask: {empty[0]!r} selects no pixel (white marks the robot)")
    views = [dict(goal_image=images[i], camera=cams[i] if cams else "default", mask=masks[i] if masks else None,
                  background=backgrounds[i] if backgrounds else (args.background_color or "1,1,1"))
             for i in range(n)]
    return goals, cameras, background, mask, views


def search_factor(args, size: tuple[int, int]) -> int:
    """The whole factor by which ``--search-size`` shrinks goal images of ``size`` = (H, W)."""
    h, w = size
    longest = max(h, w)
    search = longest if args.search_size is None else args.search_size
    k = longest // search if 8 <= search <= longest else 0
    if not (k and longest % search == 0 and h % k == 0 and w % k == 0 and min(h, w) // k >= 8):
        also = "" if h == w else f" by a whole factor that also divides its other side {min(h, w)}"
        raise CliError(f"--search-size must divide the goal image size {longest}{also} (and be at least 8), got {search}")
    return k


def occlusion_weights(robot, scene, cameras, mask, views):
    """[V, H, W] pixel weights that leave out where a known obstacle may hide the robot, or None.

    A pixel is left out (weight 0) where one of the scene's boxes is drawn from that view and the
    goal's mask (if given) shows no robot: the robot may be behind the box there, and comparing its
    render with the box (or with the background a cut-out puts there) would pull it away.
    """
    if scene is None or not scene.boxes:
        return None

    hidden = np.stack([obstacle_pixels(robot, scene, c) for c in cameras])
    if mask is not None:
        hidden &= mask < 0.5
    for v, n in zip(views, hidden.sum(axis=(1, 2))):
        v["ignored_pixels"] = int(n)
    return 1.0 - hidden.astype(np.float32)


def cmd_plan(args) -> int:
    robot = get_robot(args.robot)
    check_out_dir(args.out, plan=True)
    goals, cameras, background, mask, views = goal_views(args, robot)
    h, w = goals.shape[1:3]
    if args.size is not None and (h, w) != (args.size, args.size):
        raise CliError(f"--goal-image is {w}x{h} but --size is {args.size}")
    k = search_factor(args, (h, w))
    start = parse_q(args.start, robot, "--start") if args.start else None
    scene = load_scene(args.scene, robot)
    config, params = planner_settings(args)
    target = goals if mask is None else cut_out(goals, mask, background)
    weight = occlusion_weights(robot, scene, cameras, mask, views)
    one = len(cameras) == 1
    planner = Planner(robot, load_model(robot, args.model), cameras=[scale_camera(c, 1 / k) for c in cameras],
                      config=config, params=params, refine_size=max(h, w) if k > 1 else None,
                      restarts=args.restarts)
    out = planner.plan(target[0] if one else target, q_start=start, scene=scene, seed=args.seed,
                       background=background[0] if (one and background.ndim == 4) else background,
                       mask=None if weight is None else (weight[0] if one else weight), progress=not args.quiet)
    summary = write_plan_outputs(args.out, robot, scene, cameras[0], goals[0], out, plots=args.plots,
                                 progress=not args.quiet, more_views=list(zip(cameras[1:], goals[1:])), views=views)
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
    robot = get_robot(args.robot)
    if args.size is not None and not 8 <= args.size <= 4096:
        raise CliError(f"--size must be in [8, 4096], got {args.size}")
    settings = None
    if args.views is not None:
        if not 1 <= args.views <= 4:
            raise CliError(f"--views must be 1 to 4 cameras, got {args.views}")
        settings = dataclasses.replace(demo.default_settings(args.size, robot.name), views=args.views)
    check_out_dir(args.out, plan=True)
    summary = demo.run_demo(args.robot, seed=args.seed, out_dir=args.out, size=args.size, progress=not args.quiet,
                            gaussians=load_model(robot, args.model), settings=settings)
    report(args, summary)
    return 0


def cmd_plot(args) -> int:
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
                   help="persistent compilation cache folder, or 'off' (default: $VRRT_COMPILE_CACHE, else "
                        "$JAX_COMPILATION_CACHE_DIR, else ~/.cache/vrrt_jax/jax); plan and demo keep the "
                        "planner's programs in its 'programs' subfolder")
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
    s.add_argument("--size", type=int, help="image width and height (px) of the default camera (default 480)")
    s.add_argument("--camera", help="camera file (JSON, see `vrrt camera`): its view and image size")
    s.add_argument("--floor", action="store_true", help="draw a textured floor (MuJoCo only)")
    s.add_argument("--supersample", type=int, default=1,
                   help="MuJoCo only: samples per pixel side, averaged, as a camera's pixel integrates (1: one at its "
                        "centre, staircase edges; the demo's goals use 4)")
    s.add_argument("--renderer", choices=("mujoco", "gaussians"), default="mujoco",
                   help="MuJoCo ground truth, or the differentiable robot Gaussians")
    s.add_argument("--model", help="Gaussian checkpoint (.npz) for --renderer gaussians; default: the shipped one")
    s.add_argument("--out", required=True, help="output .png")
    s.add_argument("--mask-out", help="also write the robot's mask (MuJoCo's segmentation; white = robot) as a .png")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_render)

    s = sub.add_parser("camera", help="write a camera file: the robot's default camera, moved or resized")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--eye", help="camera position x,y,z (m, the robot's base frame); default: the default camera's")
    s.add_argument("--target", help="point looked at x,y,z (m, base frame); default: the default camera's")
    s.add_argument("--up", help="direction that is up in the image x,y,z (base frame); default: the base's +z")
    s.add_argument("--width", type=int, default=480, help="image width (px)")
    s.add_argument("--height", type=int, help="image height (px); default: the width")
    s.add_argument("--fovy", type=float, help="vertical field of view (degrees); default: the default camera's")
    for k in ("fx", "fy", "cx", "cy"):
        s.add_argument(f"--{k}", type=float, help=f"intrinsic {k} (px, OpenCV convention); default: from --fovy, "
                       "centred principal point")
    s.add_argument("--out", required=True, help="output .json")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_camera)

    s = sub.add_parser("fit", help="fit robot Gaussians to MuJoCo renders")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--out", required=True, help="output checkpoint (.npz)")
    s.add_argument("--gaussians", type=int, default=10000)
    s.add_argument("--steps", type=int, default=3000)
    s.add_argument("--size", type=int, default=256, help="training image size (px)")
    s.add_argument("--poses", type=int, default=200, help="training configurations (12 views each)")
    s.add_argument("--supersample", type=int, default=4,
                   help="MuJoCo's samples per pixel side in the training images, averaged (1: plain renders)")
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
        s.add_argument("--restarts", type=int, default=0, help="fresh trees after one that the stop rule ends "
                       "with iterations to spare (the answer of lowest loss wins; default 0: one tree)")
        s.add_argument("--plots", action="store_true", help="also write tree and progression plots")
        s.add_argument("--quiet", action="store_true")
        s.add_argument("--json", action="store_true", help="print the summary as JSON")

    s = sub.add_parser("plan", help="plan toward a goal image")
    s.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOT_NAMES)}")
    s.add_argument("--goal-image", required=True, action="append",
                   help="goal image (PNG/JPEG); repeat it with --camera for several views of one goal")
    s.add_argument("--camera", action="append", help="camera file of the --goal-image in the same position "
                   "(default: the robot's default camera, square images)")
    s.add_argument("--mask", action="append", help="grey image marking the robot in the --goal-image in the same "
                   "position (white = robot); the rest of the goal is replaced by the background")
    s.add_argument("--background", action="append", help="image of the scene without the robot, one per "
                   "--goal-image; the render is composited over it")
    s.add_argument("--background-color", help="R,G,B in [0, 1] behind the render (default 1,1,1: white)")
    s.add_argument("--start", help="start configuration v1,v2,... (default: the robot's start pose)")
    s.add_argument("--scene", help="scene JSON with the obstacles (pixels where a box may hide the robot, "
                   "i.e. drawn and not in the --mask, are not compared)")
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
    s.add_argument("--model", help="Gaussian checkpoint (.npz) to plan with; default: the shipped one")
    per_robot = ", ".join(f"{n} for {name}" for name, n in demo.DEMO_VIEWS.items())
    s.add_argument("--views", type=int, help="goal cameras: the default one, then turned 90 degrees at a time "
                   f"(default: {per_robot}, 1 for the others; vrrt_jax.demo.DEMO_VIEWS)")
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


    register_bench(sub)  # vrrt bench make-dataset | run | report | methods
    return p


VECTOR_FLAGS = ("--q", "--start", "--eye", "--target", "--up", "--background-color")
_NUMBER_LIST = re.compile(r"^-[0-9.][0-9eE.+\-]*(,\s*[-+]?[0-9.][0-9eE.+\-]*)*,?$|^-(nan|inf)(,.*)?$", re.IGNORECASE)


def join_negative_vectors(argv: list[str]) -> list[str]:
    """``--eye -1.2,0.5,0.8`` as ``--eye=-1.2,0.5,0.8``: argparse takes a value that starts with ``-``
    and has commas for an unknown option, so a vector whose first number is negative needs this."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in VECTOR_FLAGS and i + 1 < len(argv) and _NUMBER_LIST.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv=None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = build_parser().parse_args(join_negative_vectors([str(a) for a in argv]))
        compile_cache.enable(compile_cache.resolve(args.compile_cache), planner_programs=args.fn in (cmd_plan, cmd_demo))
        return args.fn(args)
    except (CliError, *USER_ERRORS) as e:
        msg = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        print(f"vrrt: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Exit now: a polish still compiling on a background thread (``Planner.compile``) would hold
        # the interpreter's exit until XLA finishes, up to half a minute on a CPU. Outputs are written
        # atomically, so nothing half-written is left.
        print("vrrt: interrupted", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)


if __name__ == "__main__":
    sys.exit(main())
