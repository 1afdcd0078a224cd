"""The visual objective: render the robot Gaussians at q and compare with goal images.

``VisualGoal`` is a pytree with ``value_and_grad(q)``, the planner's objective.
It holds one or more views (cameras stacked along a leading axis, goal
images [V, H, W, 3]); the loss is the sum over views of the per-pixel L2
(mean squared error over pixels and channels, the paper's loss), optionally
weighted by a per-pixel mask (1 = compare, 0 = ignore), with the render
composited over a known background colour or image per view.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.camera import Camera
from vrrt_jax.io import check_image
from vrrt_jax.kinematics import Kinematics
from vrrt_jax.render.gaussians import RobotGaussians, render_q, validate
from vrrt_jax.render.rasterize import RasterConfig

def planning_raster(size: int, **overrides) -> RasterConfig:
    """The planner's rasterizer settings for images whose longer side is ``size`` pixels.

    * Only the busiest half of the tiles is composited: an arm seen by its
      default camera covers far fewer, so the image is the same.
    * The per-tile budget must hold the busiest tile's hits, and the smaller
      the image, the more of the robot falls into one tile; small tiles waste
      less, since a pixel sees a few dozen of its tile's Gaussians. So: up to
      128 px, 4-px tiles; up to 256 px, 8-px tiles; larger, 16-px tiles; a
      budget of 1,024 hits per tile throughout.
    * The flat hit list has ``intersections_per_gaussian`` slots per Gaussian
      for the tiles of each one's bounding rectangle, before the exact test:
      12 up to 96 px, 14 up to 128, 16 up to 256 hold the shipped robots'
      largest need over their start and 64 random poses (8.2, 11.0 and 8.8
      per Gaussian, Fetch) with a margin.

    The measurements behind these choices: ``benchmarks/BENCHMARKS.md``, section 12.

    Whatever is dropped is counted in the render's ``overflow``. ``overrides``
    replace fields (``RasterConfig``'s names).
    """
    if size <= 128:
        isects = 12 if size <= 96 else 14
        base = RasterConfig(tile_size=4, max_gaussians_per_tile=1024, intersections_per_gaussian=isects,
                            tile_groups=7)
    elif size <= 256:
        base = RasterConfig(tile_size=8, max_gaussians_per_tile=1024, intersections_per_gaussian=16)
    else:
        base = RasterConfig(tile_size=16, max_gaussians_per_tile=1024)
    return dataclasses.replace(base, active_tile_fraction=0.5, **overrides)


def downsample(images, factor: int, *, channels: bool = True):
    """Area-average images by a whole ``factor`` along height and width.

    images: [..., H, W, C] (``channels``) or [..., H, W] (masks); H and W
    multiples of ``factor``. Returns float32 [..., H / factor, W / factor(, C)].
    """
    a = np.asarray(images, np.float32)
    if not channels:
        return downsample(a[..., None], factor)[..., 0]
    h, w = a.shape[-3:-1]
    if h % factor or w % factor:
        raise ValueError(f"downsample: a {h}x{w} image is not a multiple of {factor}")
    return a.reshape(*a.shape[:-3], h // factor, factor, w // factor, factor, a.shape[-1]).mean(axis=(-4, -2))


def cut_out(goal_rgb, mask, background):
    """The robot of a goal photo on the planner's background: ``mask * goal + (1 - mask) * background``.

    goal_rgb: [..., H, W, 3] in [0, 1]; mask: [..., H, W] in [0, 1], 1 where
    the robot is; background: RGB [3] or images [..., H, W, 3], the one the
    render is composited over. Everything that is not the robot (obstacles,
    floor, walls) then matches the render wherever the robot is not, and
    only the robot is compared. (``visual_goal``'s own ``mask`` instead
    weights pixels: 0 ignores a pixel.)
    """
    goal = np.asarray(goal_rgb, np.float32)
    m = np.asarray(mask, np.float32)
    if m.shape != goal.shape[:-1]:
        raise ValueError(f"mask: expected shape {goal.shape[:-1]} of the goal image(s), got {m.shape}")
    if not np.all(np.isfinite(m)) or m.min() < 0 or m.max() > 1:
        raise ValueError("mask: expected values in [0, 1]")
    if m.max() == 0:
        raise ValueError("mask: selects no pixel (the robot is nowhere in the goal image)")
    bg = np.broadcast_to(np.asarray(background, np.float32), goal.shape)
    return m[..., None] * goal + (1.0 - m[..., None]) * bg


def stack_cameras(cameras: Sequence[Camera]) -> Camera:
    """Cameras of one size stacked along a leading view axis."""
    sizes = {(c.width, c.height) for c in cameras}
    if len(sizes) != 1:
        raise ValueError(f"all views must share one image size, got {sorted(sizes)}")
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *cameras)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VisualGoal:
    """Goal images seen by the robot Gaussians.

    gaussians: fitted ``RobotGaussians``.
    kinematics: ``Kinematics`` of the same robot.
    cameras: ``Camera`` with leading axis V (``stack_cameras``).
    goal_rgb: [V, H, W, 3] in [0, 1].
    background: [V, H, W, 3] composited behind the render.
    weight: [V, H, W] per-pixel weight (mask).
    raster: rasterizer settings (static).
    """

    gaussians: RobotGaussians
    kinematics: Kinematics
    cameras: Camera
    goal_rgb: jax.Array
    background: jax.Array
    weight: jax.Array
    raster: RasterConfig = dataclasses.field(metadata=dict(static=True))

    def render(self, q: jax.Array) -> jax.Array:
        """[V, H, W, 3] renders at ``q`` [d]."""
        return jax.vmap(lambda cam, bg: render_q(self.gaussians, self.kinematics, q, cam, bg, self.raster).rgb)(
            self.cameras, self.background
        )

    def value(self, q: jax.Array) -> jax.Array:
        diff = jnp.square(self.render(q) - self.goal_rgb).mean(axis=-1)  # [V, H, W]
        w = self.weight
        per_view = jnp.sum(diff * w, axis=(1, 2)) / jnp.maximum(jnp.sum(w, axis=(1, 2)), 1.0)
        return jnp.sum(per_view)

    def value_and_grad(self, q: jax.Array):
        return jax.value_and_grad(self.value)(q)


def visual_goal(
    gaussians: RobotGaussians,
    kinematics: Kinematics,
    cameras: Camera | Sequence[Camera],
    goal_rgb,
    *,
    background=(1.0, 1.0, 1.0),
    mask=None,
    raster: RasterConfig | None = None,
) -> VisualGoal:
    """Build a ``VisualGoal`` from one camera and image or several of each.

    goal_rgb: [H, W, 3] or [V, H, W, 3] float in [0, 1] (validated).
    background: RGB [3], or image(s) [H, W, 3] / [V, H, W, 3].
    mask: None, or [H, W] / [V, H, W] weights in [0, 1].
    raster: rasterizer settings (default: ``planning_raster`` of the image size).
    """
    cams = [cameras] if isinstance(cameras, Camera) else list(cameras)
    if not cams:
        raise ValueError("cameras: expected at least one Camera")
    if not all(isinstance(c, Camera) for c in cams):
        raise ValueError(f"cameras: expected Camera objects, got {[type(c).__name__ for c in cams]}")
    validate(gaussians)
    nbody = len(kinematics.body_names)
    body = np.asarray(gaussians.body)
    if body.size and (body.min() < 0 or body.max() >= nbody):
        raise ValueError(f"gaussians: body ids [{body.min()}, {body.max()}] outside [0, {nbody}) of the kinematics "
                         "(Gaussians of another robot?)")
    try:
        goal = np.asarray(goal_rgb)
    except (TypeError, ValueError):
        raise ValueError(f"goal_rgb: expected an image array, got {type(goal_rgb).__name__}") from None
    if goal.dtype == object:
        raise ValueError(f"goal_rgb: expected an image array, got {type(goal_rgb).__name__}")
    if goal.ndim == 3:
        goal = goal[None]
    if goal.ndim != 4 or goal.shape[0] != len(cams):
        raise ValueError(f"goal_rgb: expected {len(cams)} image(s) [H, W, 3] for {len(cams)} camera(s), got shape {np.shape(goal_rgb)}")
    H, W = cams[0].height, cams[0].width
    goal = np.stack([check_image(g, size=(H, W), name=f"goal image {i}") for i, g in enumerate(goal)])
    bg = np.asarray(background, np.float32)
    if bg.shape == (3,):
        bg = np.broadcast_to(bg, (len(cams), H, W, 3))
    elif bg.shape == (H, W, 3):
        bg = np.broadcast_to(bg, (len(cams), H, W, 3))
    if bg.shape != (len(cams), H, W, 3) or not np.all(np.isfinite(bg)):
        raise ValueError(f"background: expected an RGB colour [3] or finite image(s) of {H}x{W}, got shape {np.shape(background)}")
    if mask is None:
        weight = np.ones((len(cams), H, W), np.float32)
    else:
        weight = np.asarray(mask, np.float32)
        weight = np.broadcast_to(weight, (len(cams), H, W)) if weight.shape == (H, W) else weight
        if weight.shape != (len(cams), H, W) or not np.all(np.isfinite(weight)) or weight.min() < 0:
            raise ValueError(f"mask: expected non-negative weights of shape [{H}, {W}], got {np.shape(mask)}")
        if weight.sum() == 0:
            raise ValueError("mask: selects no pixel")
    return VisualGoal(
        gaussians=gaussians,
        kinematics=kinematics,
        cameras=stack_cameras(cams),
        goal_rgb=jnp.asarray(goal),
        background=jnp.asarray(bg),
        weight=jnp.asarray(weight),
        raster=planning_raster(max(H, W)) if raster is None else raster,
    )
