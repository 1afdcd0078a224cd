"""vrrt_jax: Visual-RRT motion planning toward goal images, in JAX.

The stages of the data flow, each in one module::

    robots      Robot, get_robot, from_mjcf        the arm (MJCF, limits, start, camera)
    scene       Scene, generate_scene              box obstacles
    kinematics  make_kinematics, forward_kinematics
    collision   make_checker                       MJX collision of the arm with itself and the boxes
    render      RobotGaussians, rasterize          3D Gaussians posed by kinematics, splatted
    objective   visual_goal, VisualGoal            the image loss of a configuration
    planning    plan = finish(search(...))         vRRT (pure, jit-able), refine_plan
    api         Planner                            host-side checks, compilation, timings

Typical use::

    import vrrt_jax as vr
    planner = vr.Planner(vr.get_robot("panda"), size=96)
    out = planner.plan(goal_rgb, scene=scene, seed=0)
"""

import contextlib as _contextlib
import io as _io

from vrrt_jax import gl as _gl  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

# mujoco.mjx prints a notice on stdout when the optional Warp backend is
# absent; import it once here, quietly, so commands' output stays clean.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401

from vrrt_jax.api import Planner, PlanningError, PlanOutput  # noqa: E402
from vrrt_jax.camera import Camera, look_at, scale_camera  # noqa: E402
from vrrt_jax.collision import CollisionChecker, make_checker  # noqa: E402
from vrrt_jax.kinematics import forward_kinematics, make_kinematics  # noqa: E402
from vrrt_jax.models import load_shipped  # noqa: E402
from vrrt_jax.planning.refine import RefineConfig, Refinement, refine_plan  # noqa: E402
from vrrt_jax.planning.validity import SceneValidity, scene_validity  # noqa: E402
from vrrt_jax.planning.vrrt import (  # noqa: E402
    PlannerConfig,
    PlannerParams,
    PlanResult,
    Problem,
    Search,
    finish,
    plan,
    search,
)
from vrrt_jax.render.gaussians import RobotGaussians, render_q  # noqa: E402
from vrrt_jax.render.objective import VisualGoal, planning_raster, visual_goal  # noqa: E402
from vrrt_jax.render.rasterize import Gaussians, RasterConfig, rasterize  # noqa: E402
from vrrt_jax.robots import Robot, get_robot  # noqa: E402
from vrrt_jax.robots.mjcf import from_mjcf  # noqa: E402
from vrrt_jax.scene import Box, Scene, generate_scene  # noqa: E402

from vrrt_jax._version import __version__  # noqa: E402

__all__ = [
    "Box", "Camera", "CollisionChecker", "Gaussians", "PlanOutput", "PlanResult", "Planner", "PlannerConfig",
    "PlannerParams", "PlanningError", "Problem", "RasterConfig", "RefineConfig", "Refinement", "Robot",
    "RobotGaussians", "Scene", "SceneValidity", "Search", "VisualGoal", "finish", "forward_kinematics", "from_mjcf",
    "generate_scene", "get_robot", "load_shipped", "look_at", "make_checker", "make_kinematics", "plan",
    "planning_raster", "rasterize", "refine_plan", "render_q", "scale_camera", "scene_validity", "search",
    "visual_goal",
]
