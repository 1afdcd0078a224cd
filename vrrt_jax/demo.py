"""``vrrt demo``: generate a problem with a known answer, plan to its image, check.

A seeded scene of ten boxes, a goal about 1 rad from the start whose straight
joint-space segment from the start is collision-free (checked densely by C
MuJoCo on the original meshes, so the goal is reachable), its image rendered
by MuJoCo, then vRRT with the shipped Gaussians. Success is the paper's: a
collision-free path ending within 0.05 rad mean absolute joint error of the
true goal.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.api import Planner
from vrrt_jax.bench.dataset import mujoco_path_collides, sample_goal_candidates
from vrrt_jax.camera import look_at
from vrrt_jax.collision import make_checker
from vrrt_jax.outputs import write_plan_outputs
from vrrt_jax.planning.refine import RefineConfig
from vrrt_jax.planning.validity import node_is_free, scene_validity, start_free_test
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import generate_scene


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """The embedded defaults: small images on a CPU, the paper's 480 on a GPU.

    size: the tree search's image size. refine_size: the goal image's size,
    on which the best node is polished (``Planner(refine_size=...)``); None:
    the goal is rendered at ``size`` and not polished; refine: the polish's settings;
    restarts: fresh trees after one that stalls early (``Planner.plan``);
    goal_supersample: MuJoCo renders the goal with this many samples per pixel
    side, averaged, as a camera's pixels integrate (``MujocoRenderer``; 1: one
    sample at each pixel's centre, the staircase edges of a plain render).
    views: goal images from this many cameras (``demo_cameras``: the robot's
    default camera, then turned 90 degrees at a time about the vertical).
    """

    size: int
    config: PlannerConfig
    params: PlannerParams
    refine_size: int | None = None
    refine: RefineConfig = RefineConfig()
    restarts: int = 0
    goal_distance: tuple[float, float] = (0.9, 1.1)
    goal_supersample: int = 4
    views: int = 1

    def __post_init__(self):
        if isinstance(self.views, bool) or not isinstance(self.views, int) or not 1 <= self.views <= 4:
            raise ValueError(f"DemoSettings.views: expected 1 to 4 cameras, got {self.views!r}")

    @property
    def goal_size(self) -> int:
        return self.refine_size or self.size


# Robots whose demo goal is seen by two cameras, chosen on tuning seeds against one (BENCHMARKS.md,
# sections 17 and 18): Panda 10/10 against 9/10 (seeds 40-49) and ur5e_robotiq 10/10 against 7/10 (20-29).
# The Robotiq 2F-85 needs it most: from the default camera its roll is mirror-symmetric about a
# wrist-3 angle near the start's (MuJoCo's images of w3 = +a and -a differ by about 1e-5, mean
# squared at 192², where the turned camera sees 2-4e-4), and in some goals that camera does not see
# the roll at all. Fetch gains too: 18/20 against 15/20 on seeds 40-59, and 4/5 against 3/5 on the
# seeds of 60-79 run both ways on the device machine's CPU (section 18); its two-camera demo, 69 s
# warm and 165 s cold before the polish compiled once and in the background, now takes 53 s and 111 s.
# The bare UR5e, not tried, keeps one, as does any other robot. ``vrrt demo --views N`` chooses.
DEMO_VIEWS = {"panda": 2, "fetch": 2, "ur5e_robotiq": 2}


def default_settings(size: int | None = None, robot: str | None = None) -> DemoSettings:
    """The demo's settings on this backend; ``robot`` (a name) picks its number of views (``DEMO_VIEWS``)."""
    views = DEMO_VIEWS.get(robot, 1)
    on_gpu = jax.default_backend() != "cpu"
    if on_gpu:
        return DemoSettings(size or 480, PlannerConfig(capacity=8192, batch_size=32), PlannerParams(max_iterations=600),
                            views=views)
    # On the CPU: search at 96^2 and polish on the goal at 192^2, where the shipped models' loss minimum
    # lies closer to the true pose (benchmarks/model_bias.py); a tree of 4096 nodes grown 16 per
    # iteration (full after 256 iterations), ended earlier once the best loss has improved by less
    # than 1 % over 50 iterations: the rule chosen on tuning seeds 20-29 (BENCHMARKS.md, section 7).
    size = size or 96
    return DemoSettings(
        size,
        PlannerConfig(capacity=4096, batch_size=16, frontier_size=100, rewire_neighbours=4, history_length=400),
        PlannerParams(max_iterations=256, stop_tolerance=0.01, patience=50),
        refine_size=2 * size if size <= 128 else None,
        views=views,
    )


def demo_cameras(robot, size: int, views: int = 1) -> list:
    """``views`` cameras of ``size``² pixels: the robot's default camera, then that camera turned by
    90 degrees at a time about the vertical through its target (same distance, height and field of view)."""
    eye, target = np.asarray(robot.camera_eye, np.float64), np.asarray(robot.camera_target, np.float64)
    cameras = [robot.camera(size)]
    for i in range(1, views):
        a = np.pi / 2 * i
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        cameras.append(look_at(target + turn @ (eye - target), target, fovy_deg=robot.camera_fovy, width=size,
                               height=size))
    return cameras


def sample_goal(robot, scene, rng: np.random.Generator, distance=(0.9, 1.1), tries: int = 200,
                checker=None) -> np.ndarray:
    """A goal at ``distance`` rad from the start, straight-line reachable (C MuJoCo, meshes) and, with
    ``checker``, free in it too: its fitted primitives are conservative (8-15 % false alarms), and a
    goal they call colliding cannot end a plan (as the benchmark's datasets, which keep only goals
    the planner's checker can reach)."""
    lo, hi = distance
    validity = None if checker is None else scene_validity(checker, scene, robot)
    for _ in range(tries):
        for q in sample_goal_candidates(robot, rng, 0.5 * (lo + hi), 0.5 * (hi - lo), 8):
            if validity is not None and not bool(node_is_free(validity, jnp.asarray(q, jnp.float32))):
                continue
            if not mujoco_path_collides(robot, scene, np.stack([robot.q_start, q]), resolution=0.01):
                return q
    raise RuntimeError(f"no straight-line reachable goal found for {robot.name} in {tries} rounds")


def demo_problem(robot, seed: int, settings: DemoSettings, checker):
    """Seed ``seed``'s problem: (scene, goal configuration, cameras [V], MuJoCo goal images [V, H, W, 3] at
    ``settings.goal_size``)."""
    rng = np.random.default_rng(seed)
    scene = generate_scene(robot, seed, accept=start_free_test(checker, robot))
    q_goal = sample_goal(robot, scene, rng, settings.goal_distance, checker=checker)
    cameras = demo_cameras(robot, settings.goal_size, settings.views)
    with MujocoRenderer(robot, scene, width=settings.goal_size, height=settings.goal_size,
                        supersample=settings.goal_supersample) as r:
        goal_rgb = r.render_batch([q_goal] * len(cameras), cameras, depth=False).rgb
    return scene, q_goal, cameras, goal_rgb


def demo_checker(robot):
    """The demo's collision checker: on the CPU the hand-written distances (the same rows and values as
    MJX's), which run faster there; MJX elsewhere."""
    return make_checker(robot, n_slots=10, backend="jax" if jax.default_backend() == "cpu" else "mjx")


def demo_planner(robot, settings: DemoSettings, gaussians=None) -> Planner:
    """The demo's ``Planner`` for ``robot`` with ``settings`` (its checker: ``demo_checker``) and
    ``gaussians`` (default: the shipped model)."""
    return Planner(robot, gaussians, cameras=demo_cameras(robot, settings.size, settings.views),
                   config=settings.config, params=settings.params, checker=demo_checker(robot),
                   refine_size=settings.refine_size, refine=settings.refine, restarts=settings.restarts)


def run_demo(robot_name: str = "panda", *, seed: int = 0, out_dir: str = "vrrt_demo", size: int | None = None,
             progress: bool = True, plots: bool = True, settings: DemoSettings | None = None,
             gaussians=None) -> dict:
    """Plan one demo problem and write its outputs to ``out_dir``; returns the summary.

    settings: default ``default_settings(size, robot_name)``. gaussians: the planner's model (``RobotGaussians``;
    default: the shipped one).
    """
    robot = get_robot(robot_name)
    settings = default_settings(size, robot_name) if settings is None else settings
    planner = demo_planner(robot, settings, gaussians)
    checker = planner.checker
    # The planner's programs compile on another thread (XLA there, tracing between the GIL's turns)
    # while this one builds the scene, the goal and its image; the polish's goes on compiling while the
    # search runs (``Planner.compile(background=True)``).
    with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="vrrt-demo-compile") as pool:
        compiling = pool.submit(planner.compile, background=True)
        scene, q_goal, cameras, goal_rgb = demo_problem(robot, seed, settings, checker)
        if progress:
            print(f"{robot.name}: goal {np.linalg.norm(q_goal - robot.q_start):.2f} rad away, "
                  f"planning at {settings.size}x{settings.size}"
                  + (f", polishing at {settings.refine_size}x{settings.refine_size}" if settings.refine_size else "")
                  + (f", {settings.views} views" if settings.views > 1 else "")
                  + f" on {jax.default_backend()}; compiling ...", file=sys.stderr, flush=True)
        compile_s = compiling.result()
    out = planner.plan(goal_rgb, scene=scene, seed=seed, true_goal=q_goal, progress=progress)
    out.compile_seconds += compile_s
    return write_plan_outputs(out_dir, robot, scene, cameras[0], goal_rgb[0], out, plots=plots, true_goal=q_goal,
                              frontier_size=settings.config.frontier_size, progress=progress,
                              more_views=list(zip(cameras[1:], goal_rgb[1:])))
