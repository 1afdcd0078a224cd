"""Ground truth: MuJoCo's offscreen renderer.

Renders RGB, a robot mask and depth at any configuration, from any
``vrrt_jax.camera.Camera`` (arbitrary intrinsics included: the OpenGL frustum
is set from fx, fy, cx, cy), at any size. Defaults follow the paper's goal
images: white background, robot only (obstacles hidden), no shadows, no
multisampling. ``supersample=k`` renders k x k samples per pixel and averages
them, as a camera's pixel integrates its area: without it every silhouette edge
is a staircase that depends on the sub-pixel pose, which no smooth model can
match (``benchmarks/BENCHMARKS.md``, section 16).

The GL backend is chosen when ``vrrt_jax`` is imported (``vrrt_jax.gl``):
``MUJOCO_GL`` if set, else EGL if its library loads, else OSMesa. On a machine
without a GPU EGL runs on Mesa's llvmpipe.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, NamedTuple, Sequence

import mujoco
import numpy as np

from vrrt_jax.camera import Camera, scale_camera
from vrrt_jax.render.objective import downsample
from vrrt_jax.robots import COLLISION_GROUP, OBSTACLE_GROUP, VISUAL_GROUP, Robot
from vrrt_jax.scene import FLOOR_GROUP, Scene, compile_scene


class RenderError(RuntimeError):
    """MuJoCo could not render (no GL backend, bad size, ...)."""


class Frame(NamedTuple):
    """One rendered view.

    rgb: [H, W, 3] float32 in [0, 1].
    mask: [H, W] bool, True where the robot is visible (covers at least half the pixel).
    depth: [H, W] float32 camera-frame z in metres (0 where nothing is drawn; supersampled: the
      sample nearest the pixel's centre).
    coverage: [H, W] float32 in [0, 1], the fraction of the pixel's samples that see the robot
      (``mask`` as 0 / 1 without supersampling).
    """

    rgb: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    coverage: np.ndarray


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """What is drawn.

    background: RGB in [0, 1] composited where nothing is drawn.
    show_obstacles: draw the scene's boxes (they never count in the mask).
    show_collision: draw the collision geoms (group 3) instead of the meshes.
    show_floor: draw a textured floor at z = 0 (``scene.add_floor``; never in the mask).
    show_robot: draw the robot (off: the obstacles or floor alone).
    """

    background: tuple[float, float, float] = (1.0, 1.0, 1.0)
    show_obstacles: bool = False
    show_collision: bool = False
    show_floor: bool = False
    show_robot: bool = True

    def __post_init__(self):
        try:
            bg = np.asarray(self.background, dtype=float)
        except (TypeError, ValueError):
            bg = np.full(0, np.nan)
        if bg.shape != (3,) or not np.all(np.isfinite(bg)) or bg.min() < 0 or bg.max() > 1:
            raise ValueError(f"background: expected 3 numbers in [0, 1] (RGB), got {self.background!r}")
        object.__setattr__(self, "background", tuple(float(x) for x in bg))


MAX_SIZE = 4096
NEAR_M, FAR_M = 0.01, 200.0  # clip planes (m from the camera)


class MujocoRenderer:
    """An offscreen MuJoCo renderer for one robot and scene.

    Use as a context manager (it owns a GL context)::

        with MujocoRenderer(robot, scene) as r:
            frame = r.render(q, robot.camera(480))
    """

    def __init__(self, robot: Robot, scene: Scene | None = None, *, width: int = 480, height: int = 480,
                 supersample: int = 1):
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, (int, np.integer)) or not 1 <= v <= MAX_SIZE:
                raise RenderError(f"{name} must be an integer in [1, {MAX_SIZE}], got {v!r}")
        if not isinstance(supersample, (int, np.integer)) or isinstance(supersample, bool) or supersample < 1 \
                or max(width, height) * supersample > MAX_SIZE:
            raise RenderError(f"supersample must be an integer >= 1 with {max(width, height)} x supersample "
                              f"<= {MAX_SIZE}, got {supersample!r}")
        self.supersample = int(supersample)
        self.robot = robot
        self.scene = scene if scene is not None else Scene(robot.name)
        self.model = compile_scene(robot, self.scene, floor=True)
        self.model.vis.quality.offsamples = 0
        # MuJoCo's clip planes are fractions of the model's extent, which the parked box slots (100 m
        # below) inflate to about 100 m: the near plane sat 1 m from the camera and cut the robot out
        # of any closer view. Fixed distances instead.
        extent = float(self.model.stat.extent)
        self.model.vis.map.znear = NEAR_M / extent
        self.model.vis.map.zfar = FAR_M / extent
        k = self.supersample
        self.model.vis.global_.offwidth = max(int(width) * k, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(int(height) * k, self.model.vis.global_.offheight)
        self.data = mujoco.MjData(self.model)
        self.width, self.height = int(width), int(height)
        try:
            # One visual geom per model geom at most (nothing else is drawn): a scene of 10,000 boxes
            # would overflow MuJoCo's default buffer of 10,000 and leave the robot out.
            self._renderer = mujoco.Renderer(self.model, self.height * k, self.width * k,
                                             max_geom=max(10000, self.model.ngeom + 100))
        except Exception as e:
            raise RenderError(
                f"MuJoCo could not open an offscreen GL context ({e}); install the EGL or OSMesa "
                "libraries (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri or libosmesa6) or set MUJOCO_GL"
            ) from e
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._robot_geom = self.model.geom_bodyid > 0

    # -- context manager
    def __enter__(self) -> "MujocoRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- rendering
    def _pose(self, q) -> None:
        q = self.robot.check_q(q)
        self.data.qpos[:] = self.robot.qpos(q, self.model)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def _options(self, options: RenderOptions) -> mujoco.MjvOption:
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        if options.show_robot:
            opt.geomgroup[COLLISION_GROUP if options.show_collision else VISUAL_GROUP] = 1
            if options.show_collision:
                # Fetch's meshes both draw and collide.
                opt.geomgroup[VISUAL_GROUP] = 1
        opt.geomgroup[OBSTACLE_GROUP] = int(options.show_obstacles)
        opt.geomgroup[FLOOR_GROUP] = int(options.show_floor)
        return opt

    def _update(self, opt: mujoco.MjvOption, camera: Camera) -> None:
        r = self._renderer
        r.update_scene(self.data, camera=-1, scene_option=opt)
        if r.scene.ngeom >= r.scene.maxgeom:  # MuJoCo drops what does not fit and only warns
            raise RenderError(f"MuJoCo's visual geom buffer ({r.scene.maxgeom}) is full; the scene has "
                              f"{self.model.ngeom} geoms")
        self._set_camera(camera)

    def _set_camera(self, camera: Camera) -> None:
        """Point both GL cameras of the scene along ``camera`` with its frustum,
        and move the headlight (the scene's first light) with them."""
        T = np.asarray(camera.T_cam_world, dtype=np.float64)
        R_world_cam = T[:3, :3].T
        eye = -R_world_cam @ T[:3, 3]
        fx, fy = float(camera.fx), float(camera.fy)
        cx, cy = float(camera.cx), float(camera.cy)
        for glcam in self._renderer.scene.camera:
            near = glcam.frustum_near
            glcam.pos[:] = eye
            glcam.forward[:] = R_world_cam[:, 2]
            glcam.up[:] = -R_world_cam[:, 1]
            glcam.frustum_center = (0.5 * camera.width - cx) / fx * near
            glcam.frustum_width = 0.5 * camera.width / fx * near
            glcam.frustum_top = cy / fy * near
            glcam.frustum_bottom = -(camera.height - cy) / fy * near
            glcam.orthographic = 0
        scn = self._renderer.scene
        if self.model.vis.headlight.active and scn.nlight > 0 and scn.lights[0].headlight:
            scn.lights[0].pos[:] = eye
            scn.lights[0].dir[:] = R_world_cam[:, 2]

    def render(self, q, camera: Camera, options: RenderOptions = RenderOptions(), *, depth: bool = True) -> Frame:
        """Render configuration ``q`` [d] from ``camera`` (its size must match the renderer's)."""
        if (camera.width, camera.height) != (self.width, self.height):
            raise RenderError(
                f"camera is {camera.width}x{camera.height} but the renderer is {self.width}x{self.height}"
            )
        if self._renderer is None:
            raise RenderError("renderer is closed")
        k = self.supersample
        if k > 1:
            camera = scale_camera(camera, k)
        self._pose(q)
        r = self._renderer
        opt = self._options(options)
        self._update(opt, camera)
        rgb = r.render().astype(np.float32) / 255.0

        r.enable_segmentation_rendering()
        self._update(opt, camera)
        seg = r.render()
        r.disable_segmentation_rendering()
        objid, objtype = seg[..., 0], seg[..., 1]
        drawn = objid >= 0
        is_geom = drawn & (objtype == int(mujoco.mjtObj.mjOBJ_GEOM))
        mask = np.zeros(objid.shape, dtype=bool)
        mask[is_geom] = self._robot_geom[objid[is_geom]]

        z = np.zeros(objid.shape, dtype=np.float32)
        if depth:
            r.enable_depth_rendering()
            self._update(opt, camera)
            z = r.render().astype(np.float32)
            r.disable_depth_rendering()
            z = np.where(drawn, z, 0.0).astype(np.float32)

        rgb = np.where(drawn[..., None], rgb, np.asarray(options.background, np.float32))
        if k == 1:
            return Frame(rgb=rgb, mask=mask, depth=z, coverage=mask.astype(np.float32))
        # The mean of each pixel's k x k samples (the box filter of a camera's pixel).
        rgb = downsample(rgb, k)
        coverage = downsample(mask, k, channels=False)
        return Frame(rgb=rgb, mask=coverage >= 0.5, depth=np.ascontiguousarray(z[k // 2 :: k, k // 2 :: k]),
                     coverage=coverage)

    def render_batch(
        self, qs: Iterable, cameras: Camera | Sequence[Camera], options: RenderOptions = RenderOptions(), *, depth: bool = True
    ) -> Frame:
        """Render every q in ``qs`` [n, d] from one camera, or each from its own.

        Returns a ``Frame`` of stacked arrays: rgb [n, H, W, 3], mask [n, H, W], depth [n, H, W].
        """
        qs = list(qs)
        cams = [cameras] * len(qs) if isinstance(cameras, Camera) else list(cameras)
        if len(cams) != len(qs):
            raise RenderError(f"{len(qs)} configurations but {len(cams)} cameras")
        frames = [self.render(q, c, options, depth=depth) for q, c in zip(qs, cams)]
        return Frame(*(np.stack(x) for x in zip(*frames)))


def obstacle_pixels(robot: Robot, scene: Scene, camera: Camera) -> np.ndarray:
    """[H, W] bool: where ``camera`` sees one of ``scene``'s boxes (the robot not drawn, so boxes behind
    where the robot may be count too): the pixels of a photo in which a known obstacle may hide the robot."""
    with MujocoRenderer(robot, scene, width=camera.width, height=camera.height) as r:
        frame = r.render(robot.q_start, camera, RenderOptions(show_obstacles=True, show_robot=False), depth=True)
    return frame.depth > 0


def render(
    robot: Robot,
    q,
    camera: Camera | None = None,
    scene: Scene | None = None,
    options: RenderOptions = RenderOptions(),
    *,
    size: int = 480,
    supersample: int = 1,
) -> Frame:
    """One-shot render of ``q`` (default camera at ``size`` x ``size``; ``supersample``: samples per pixel
    side, averaged)."""
    camera = robot.camera(size) if camera is None else camera
    with MujocoRenderer(robot, scene, width=camera.width, height=camera.height, supersample=supersample) as r:
        return r.render(q, camera, options)
