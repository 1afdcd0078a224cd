"""Everything a robot's benchmark problems share, built once per process: the ``RobotContext``.

The robot, its Gaussian model (tied to the checkpoint file's content,
``results.model_identity``), camera, collision checker, the visual objective
and validity templates (``kinds.Shared``, replicated on the run's devices),
the scenes and goal images of the tasks, and the checks of a finished path:
the planner's checker every ``PATH_RESOLUTION`` rad (jitted, batched) and C
MuJoCo on the original meshes (``collision.contact_along_path``), and the
MuJoCo render's PSNR against the goal.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from PIL import Image

from vrrt_jax.bench.dataset import Task
from vrrt_jax.bench.executor import Executor
from vrrt_jax.bench.kinds import Shared
from vrrt_jax.bench.results import model_identity
from vrrt_jax.collision import contact_along_path, make_checker, path_is_free
from vrrt_jax.io import read_image
from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.metrics import psnr
from vrrt_jax.planning.validity import scene_validity
from vrrt_jax.render import checkpoint
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.objective import planning_raster, visual_goal
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import Scene, compile_scene

PATH_RESOLUTION = 0.01  # rad between checked configurations of a result path


class RobotContext:
    """Everything shared by a robot's problems, built once."""

    def __init__(self, name: str, size: int, model_path: str | None, raster: Mapping[str, Any], executor: Executor):
        self.robot = robot = get_robot(name)
        self.size = size
        # The identity of the file loaded (hashed just before loading it): records' settings hashes use it.
        self.model = model_identity(name, model_path)
        gaussians, _ = checkpoint.load(self.model["path"], robot)
        self.camera = robot.camera(size)
        self.checker = make_checker(robot, n_slots=10)
        objective = visual_goal(gaussians, make_kinematics(robot), self.camera, np.ones((size, size, 3), np.float32),
                                raster=planning_raster(size, **raster))
        validity = scene_validity(self.checker, None, robot)
        # Polishing methods' goals at a multiple of the size (``Method.refine_factor``; the benchmark's: 2).
        fine = {k: visual_goal(gaussians, make_kinematics(robot), robot.camera(k * size),
                               np.ones((k * size, k * size, 3), np.float32), raster=planning_raster(k * size, **raster))
                for k in (2,)}
        periods = jnp.asarray(robot.look_alike_periods, jnp.float32) if robot.look_alike_turns else None
        self.shared = Shared(objective, validity, fine, jnp.asarray(robot.q_start, jnp.float32),
                             jnp.asarray(robot.lower, jnp.float32), jnp.asarray(robot.upper, jnp.float32), periods)
        self.shared_on_devices = executor.replicate(self.shared)
        self._scenes: dict[str | None, Any] = {}
        self._mj: dict[str | None, Any] = {}
        self._renderer = None
        checker = self.checker

        self.path_free = jax.jit(jax.vmap(lambda path, n, boxes: path_is_free(checker, path, boxes, PATH_RESOLUTION, 0.0, n)))

        def render_mse(obj, q, goal):
            return jnp.mean(jnp.square(obj.render(q) - goal))

        self.render_mse = jax.jit(jax.vmap(render_mse, in_axes=(None, 0, 0)))

    def scene(self, dataset: str, rel: str | None):
        key = (os.path.abspath(dataset), rel)
        if key not in self._scenes:
            self._scenes[key] = None if rel is None else Scene.load(os.path.join(dataset, self.robot.name, rel))
        return self._scenes[key]

    def boxes(self, scene) -> tuple:
        s = Scene(self.robot.name) if scene is None else scene
        return tuple(np.asarray(a, np.float32) for a in s.arrays(self.checker.n_slots))

    def goal_image(self, dataset: str, task: Task, factor: int = 1) -> np.ndarray:
        """The task's goal image at ``factor`` times the run's size."""
        size = factor * self.size
        img = read_image(os.path.join(dataset, self.robot.name, task.image), name=f"goal image of {task.task_id}")
        if img.shape[:2] != (size, size):
            img = resize_image(img, size)
        return img

    def goal_images(self, dataset: str, task: Task, refine_factor: int | None) -> tuple[np.ndarray, np.ndarray]:
        """(search goal [H, W, 3], polish goal [kH, kW, 3] or [1, 1, 3] zeros), each resized from the dataset's
        image: a polishing method searches on the same image as the method without the polish, so the two
        grow the same tree and differ by the polish alone."""
        search = self.goal_image(dataset, task)
        if refine_factor is None:
            return search, np.zeros((1, 1, 3), np.float32)
        return search, self.goal_image(dataset, task, refine_factor)

    # -------------------------------------------------- MuJoCo (host) checks
    def mujoco_path_collides(self, scene_key, scene, path: np.ndarray) -> bool:
        """C MuJoCo on the original meshes along ``path`` [T, d], every ``PATH_RESOLUTION`` rad per joint
        (``collision.contact_along_path``; the scene's model is compiled once per ``scene_key``)."""
        if scene_key not in self._mj:
            model = compile_scene(self.robot, scene)
            self._mj[scene_key] = (model, mujoco.MjData(model))
        model, data = self._mj[scene_key]
        return contact_along_path(self.robot, model, data, path, PATH_RESOLUTION)

    def mujoco_psnr(self, q: np.ndarray, goal: np.ndarray) -> float:
        if self._renderer is None:
            self._renderer = MujocoRenderer(self.robot, None, width=self.size, height=self.size)
        rgb = self._renderer.render(q, self.camera, depth=False).rgb
        return psnr(np.asarray(rgb, np.float32), goal)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


_CONTEXTS: dict[tuple, RobotContext] = {}


def robot_context(name: str, size: int, model_path: str | None, raster: Mapping[str, Any], executor: Executor) -> RobotContext:
    """A cached ``RobotContext`` (its jitted checks compile once per process), one per model
    content: a checkpoint refitted in place gets a new context."""
    key = (name, size, model_identity(name, model_path)["sha256"], tuple(sorted(raster.items())),
           tuple(d.id for d in executor.devices), jax.process_count())
    if key not in _CONTEXTS:
        _CONTEXTS[key] = RobotContext(name, size, model_path, raster, executor)
    return _CONTEXTS[key]


def resize_image(img: np.ndarray, size: int) -> np.ndarray:
    """[H, W, 3] float in [0, 1] -> [size, size, 3] (area-averaging when shrinking)."""
    u8 = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    out = Image.fromarray(u8).resize((size, size), Image.Resampling.BOX if size < img.shape[0] else Image.Resampling.BICUBIC)
    return np.asarray(out, np.float32) / 255.0
