"""What a Gaussian fit is given: its configuration, cameras and training images.

``FitConfig`` (with ``LearningRates``) holds every setting of ``render.fit.fit``
and checks it when built. ``make_dataset`` renders the training data once, up
front, on the host: ``config.n_poses`` random configurations, each seen by
``config.views_per_pose`` cameras from ``sphere_cameras`` (random azimuth and
elevation around the robot's default camera target, at the default camera's
distance, optionally zoomed toward the links), as uint8 images with MuJoCo's
robot mask. ``check_headlight`` tests that the renderer's headlight follows its
camera, which body-frame view-dependent colour needs.

Every random draw of a fit and of its held-out evaluation comes from
``np.random.default_rng((seed, stream))`` with one of the streams below, so
training and held-out data never share a stream.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from vrrt_jax.camera import Camera, look_at
from vrrt_jax.io import MAX_IMAGE_SIZE
from vrrt_jax.kinematics import forward_kinematics_numpy
from vrrt_jax.render import mesh_init
from vrrt_jax.render.gaussians import VIEW_DIRS
from vrrt_jax.render.mesh_init import InitConfig
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.rasterize import RasterConfig
from vrrt_jax.robots import Robot

# Streams of ``np.random.default_rng((seed, stream))``: fit and held-out draws never share one.
STREAM_INIT, STREAM_POSES, STREAM_CAMERAS, STREAM_POOL = 0, 1, 2, 3
STREAM_EVAL_POSES, STREAM_EVAL_CAMERAS = 101, 102


# ---------------------------------------------------------------------------
# Configuration.


def _check(name: str, v, lo: float, hi: float = math.inf, *, integer: bool = False, open_lo: bool = False,
           open_hi: bool = False) -> None:
    """``v`` is a number (``integer``: an integer) from ``lo`` to ``hi`` (bounds
    included unless ``open_*``); else a ``ValueError`` naming ``name`` and the range."""
    types = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if not (isinstance(v, types) and not isinstance(v, bool) and math.isfinite(v)
            and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)):
        bounds = (f"{'>' if open_lo else '>='} {lo:g}" if hi == math.inf
                  else f"in {'(' if open_lo else '['}{lo:g}, {hi:g}{')' if open_hi else ']'}")
        raise ValueError(f"{name}: expected {'an integer' if integer else 'a finite number'} {bounds}, got {v!r}")


def _check_interval(name: str, v, lo: float, hi: float = math.inf) -> tuple[float, float]:
    """``v`` is a pair ``(low, high)`` with ``lo < low <= high < hi``; returns it as floats."""
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        a = b = math.nan
    if not lo < a <= b < hi:
        upper = f" < {hi:g}" if hi < math.inf else ""
        raise ValueError(f"{name}: expected (low, high) with {lo:g} < low <= high{upper}, got {v!r}")
    return a, b


@dataclasses.dataclass(frozen=True)
class LearningRates:
    """Adam step sizes per parameter.

    3DGS's ratios (small for means, larger for scales, opacity and colour) at
    about twice its values, for runs of hundreds to a few thousand steps
    rather than 30k (measured: ``benchmarks/BENCHMARKS.md``, section 12). The degree > 0 harmonics carry the headlight
    shading here (not a small correction as in 3DGS), so ``sh_rest`` is a
    fifth of ``sh_dc`` instead of a twentieth.

    means: initial step of the body-frame means (m), decayed exponentially to
      ``means_final`` at the last step. quats: orientation. log_scales,
    opacity_logits: as named. sh_dc: degree-0 colour; sh_rest: higher degrees.
    """

    means: float = 3e-4
    means_final: float = 3e-5
    quats: float = 2e-3
    log_scales: float = 1e-2
    opacity_logits: float = 5e-2
    sh_dc: float = 1e-2
    sh_rest: float = 2e-3

    def __post_init__(self):
        for f in dataclasses.fields(self):
            _check(f"lrs.{f.name}", getattr(self, f.name), 0.0, open_lo=True)


def fit_raster(size: int) -> RasterConfig:
    """Training rasterizer settings for ``size``² images: every tile composited, tiles as the planner's
    (4 px up to 128, 8 up to 256, else 16; ``objective.planning_raster``), 1,024 hits per tile and 64
    per Gaussian.

    A zoomed training view (focal length up to 5x) makes each Gaussian cover up to 25 times as many
    tiles. With the earlier 16-px tiles, 512 hits per tile and 8 per Gaussian, the Fetch's zoomed
    views dropped thousands of their back-most hits at 192^2 (up to 6,178 per image; 500-600 at
    96^2), so the fit trained against renders that were not the model's. These settings drop none on
    the same views (``benchmarks/BENCHMARKS.md``, "Gaussian fit").
    """
    tile = 4 if size <= 128 else 8 if size <= 256 else 16
    return RasterConfig(tile_size=tile, max_gaussians_per_tile=1024, intersections_per_gaussian=64,
                        active_tile_fraction=1.0)


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Everything a fit depends on (hashable; saved with the checkpoint). A value
    out of range raises ``ValueError`` naming the field and the range.

    Attributes:
      n_gaussians: N (static through the fit).
      sh_degree: SH degree of the colours, 0..3.
      view_dir: ``"axis"`` or ``"ray"`` (see ``gaussians``).
      antialiased: fit (and mark the model for rendering) with the opacity
        compensation of the rasterizer's dilation (``RobotGaussians``).
      n_poses: random training configurations.
      views_per_pose: cameras per configuration.
      image_size: training images are ``image_size`` squared.
      supersample: MuJoCo renders each training image with this many samples
        per pixel side and averages them (``MujocoRenderer``): edges as a
        camera sees them. A plain render's staircase edges change with the
        sub-pixel pose and no smooth model matches them; 4 leaves 1.4e-5 of
        mean squared difference to 6 (Fetch, 192^2).
      steps: optimisation steps.
      batch_size: views per step.
      lrs: learning rates.
      ssim_weight: lambda of ``(1 - lambda) L1 + lambda D-SSIM``.
      mask_weight: weight of ``L1(alpha, MuJoCo mask)`` (0 disables).
      random_background: composite targets and renders over a random colour
        per view (else white).
      elevation_deg: range of camera elevations above the target, degrees.
      distance_scale: camera distance as a multiple of the default camera's.
      zoom: range ``(lo, hi)`` of the training cameras' focal length as a
        multiple of the default camera's, drawn log-uniformly per camera
        ("zoom augmentation"; None: the default focal length). Zoomed views
        aim toward a random body of the pose and may crop the robot. Training
        at one pixel scale lets Gaussians shrink below a pixel, where the
        rasterizer's 0.3 px^2 dilation hides them, and such a model erodes
        when rendered larger (``benchmarks/BENCHMARKS.md``, section 12). Cover the scales the model will be rendered
        at: with 256^2 training, (1, 3) spans 256^2..768^2-equivalent.
      prune_every: re-seed every this many steps (0 disables).
      prune_opacity: re-seed Gaussians whose opacity fell below this.
      prune_max_scale: ... or whose largest std-dev exceeds this (m).
      prune_until: fraction of the steps after which re-seeding stops.
      pool_factor: re-seeding draws from ``pool_factor * N`` fresh surface samples.
      seed: seeds every random choice of the fit.
      raster: rasterizer settings for training; None (the default): ``fit_raster(image_size)``,
        which composites every hit of the zoomed training views.
      init: initial shapes.
    """

    n_gaussians: int = 30000
    sh_degree: int = 1
    view_dir: str = "axis"
    antialiased: bool = True
    n_poses: int = 200
    views_per_pose: int = 12
    image_size: int = 256
    supersample: int = 4
    steps: int = 10000
    batch_size: int = 8
    lrs: LearningRates = LearningRates()
    ssim_weight: float = 0.2
    mask_weight: float = 0.1
    random_background: bool = True
    elevation_deg: tuple[float, float] = (-20.0, 70.0)
    distance_scale: float = 1.0
    zoom: tuple[float, float] | None = (1.0, 3.0)
    prune_every: int = 500
    prune_opacity: float = 0.02
    prune_max_scale: float = 0.05
    prune_until: float = 0.8
    pool_factor: int = 4
    seed: int = 0
    raster: RasterConfig | None = None
    init: InitConfig = InitConfig()

    def __post_init__(self):
        for name, lo, hi in (("n_gaussians", 1, math.inf), ("sh_degree", 0, 3), ("n_poses", 1, math.inf),
                             ("views_per_pose", 1, math.inf), ("image_size", 8, MAX_IMAGE_SIZE),
                             ("steps", 0, math.inf), ("batch_size", 1, math.inf), ("prune_every", 0, math.inf),
                             ("supersample", 1, 16),
                             ("pool_factor", 1, math.inf), ("seed", 0, math.inf)):
            _check(name, getattr(self, name), lo, hi, integer=True)
        _check("ssim_weight", self.ssim_weight, 0.0, 1.0)
        _check("mask_weight", self.mask_weight, 0.0)
        _check("distance_scale", self.distance_scale, 0.0, open_lo=True)
        _check("prune_opacity", self.prune_opacity, 0.0, 1.0, open_hi=True)
        _check("prune_max_scale", self.prune_max_scale, 0.0, open_lo=True)
        _check("prune_until", self.prune_until, 0.0, 1.0)
        if self.view_dir not in VIEW_DIRS:
            raise ValueError(f"view_dir: expected one of {VIEW_DIRS}, got {self.view_dir!r}")
        for name, cls in (("lrs", LearningRates), ("raster", RasterConfig), ("init", InitConfig)):
            if not isinstance(getattr(self, name), cls) and not (name == "raster" and self.raster is None):
                raise ValueError(f"{name}: expected a {cls.__name__}, got {getattr(self, name)!r}")
        # Tuples (the config is hashable: a static argument of the jitted step).
        object.__setattr__(self, "elevation_deg", _check_interval("elevation_deg", self.elevation_deg, -90.0, 90.0))
        if self.zoom is not None:
            object.__setattr__(self, "zoom", _check_interval("zoom", self.zoom, 0.0))

    @property
    def train_raster(self) -> RasterConfig:
        """The rasterizer settings training uses: ``raster``, or ``fit_raster(image_size)`` if None (kept
        unresolved, so ``dataclasses.replace(config, image_size=...)`` sizes it again)."""
        return fit_raster(self.image_size) if self.raster is None else self.raster

    def to_json(self) -> dict:
        """The settings, with the rasterizer's as training uses them."""
        return {**dataclasses.asdict(self), "raster": dataclasses.asdict(self.train_raster)}


# ---------------------------------------------------------------------------
# Cameras and data.


def sphere_cameras(
    robot: Robot,
    n: int,
    rng: np.random.Generator,
    size: int,
    *,
    elevation_deg: tuple[float, float] = (-20.0, 70.0),
    distance_scale: float = 1.0,
    zoom: tuple[float, float] | None = None,
    aim_points: np.ndarray | None = None,
) -> list[Camera]:
    """``n`` cameras looking at the default target from random azimuths
    (uniform) and elevations (uniform in degrees), at the default camera's
    distance times ``distance_scale``, with its field of view, or zoomed in by
    a focal-length factor drawn log-uniformly from ``zoom = (lo, hi)``.

    ``aim_points`` [P, 3] (world, metres): a zoomed camera (factor z > 1)
    aims at a random one of these points instead, moved from the default
    target toward it by ``1 - 1/z`` (so zoomed views show parts of the robot
    rather than only what is around the target).
    """
    default_target = np.asarray(robot.camera_target, dtype=float)
    dist = distance_scale * float(np.linalg.norm(np.asarray(robot.camera_eye) - default_target))
    lo, hi = (math.radians(e) for e in _check_interval("elevation_deg", elevation_deg, -90.0, 90.0))
    az = rng.uniform(0.0, 2 * math.pi, n)
    el = rng.uniform(lo, hi, n)
    if zoom is None:
        z = np.ones(n)
    else:
        z_lo, z_hi = _check_interval("zoom", zoom, 0.0)
        z = np.exp(rng.uniform(math.log(z_lo), math.log(z_hi), n))
    tan_default = math.tan(math.radians(robot.camera_fovy) / 2)
    fovy = np.degrees(2 * np.arctan(tan_default / z))
    cams = []
    for a, e, fv, zi in zip(az, el, fovy, z):
        target = default_target
        if aim_points is not None and len(aim_points) and zi > 1.0:
            p = np.asarray(aim_points[rng.integers(len(aim_points))], dtype=float)
            target = default_target + (1.0 - 1.0 / zi) * (p - default_target)
        eye = target + dist * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        cams.append(look_at(eye, target, fovy_deg=float(fv), width=size, height=size))
    return cams


def stack_cameras(cameras: Sequence[Camera]) -> Camera:
    """One ``Camera`` with a leading batch axis on every traced field."""
    sizes = {(c.width, c.height) for c in cameras}
    if len(sizes) != 1:
        raise ValueError(f"cameras must share one image size, got {sorted(sizes)}")
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *cameras)


class FitData(NamedTuple):
    """Training images rendered by MuJoCo.

    qs: [P, d] configurations. pose_index: [M] int32 pose of each image.
    cameras: ``Camera`` with [M] batch axis. rgb: [M, H, W, 3] uint8 (white
    background). mask: [M, H, W] uint8 robot coverage of each pixel times 255
    (0 or 255 unless supersampled: ``MujocoRenderer``'s ``Frame.coverage``).
    """

    qs: jax.Array
    pose_index: jax.Array
    cameras: Camera
    rgb: jax.Array
    mask: jax.Array


def render_dataset(
    robot: Robot,
    qs: np.ndarray,
    cameras_per_pose: Sequence[Sequence[Camera]],
    *,
    progress: bool = False,
    supersample: int = 1,
) -> FitData:
    """Render every configuration ``qs[i]`` from each of ``cameras_per_pose[i]`` (``supersample``
    samples per pixel side, averaged)."""
    cams_flat = [c for cams in cameras_per_pose for c in cams]
    size = cams_flat[0].width, cams_flat[0].height
    rgb = np.zeros((len(cams_flat), size[1], size[0], 3), dtype=np.uint8)
    mask = np.zeros((len(cams_flat), size[1], size[0]), dtype=np.uint8)
    pose_index = np.concatenate([np.full(len(c), i) for i, c in enumerate(cameras_per_pose)]).astype(np.int32)
    bar = tqdm(total=len(cams_flat), desc="render", dynamic_ncols=True, disable=not progress)
    with MujocoRenderer(robot, width=size[0], height=size[1], supersample=supersample) as r:
        for m, (i, cam) in enumerate(zip(pose_index, cams_flat)):
            f = r.render(qs[i], cam, depth=False)
            if m == 0:
                check_headlight(r, cam)
            rgb[m] = np.clip(np.rint(f.rgb * 255.0), 0, 255).astype(np.uint8)
            mask[m] = np.clip(np.rint(f.coverage * 255.0), 0, 255).astype(np.uint8)
            bar.update(1)
    bar.close()
    return FitData(
        qs=jnp.asarray(qs, jnp.float32),
        pose_index=jnp.asarray(pose_index),
        cameras=stack_cameras(cams_flat),
        rgb=jnp.asarray(rgb),
        mask=jnp.asarray(mask),
    )


def check_headlight(renderer, camera: Camera) -> bool:
    """Whether the MuJoCo renderer's headlight points along ``camera``'s
    optical axis after a render (warns if not).

    Body-frame view-dependent colour reproduces headlight shading exactly only
    if the light moves with the camera. ``mjv_updateScene`` places the
    headlight from the free camera it was given, so a renderer that sets the
    GL cameras afterwards must move the headlight too.
    """
    scene = getattr(getattr(renderer, "_renderer", None), "scene", None)
    if scene is None:
        return True
    forward = np.asarray(camera.T_cam_world, dtype=np.float64)[2, :3]
    for i in range(scene.nlight):
        light = scene.lights[i]
        if light.headlight and np.dot(np.asarray(light.dir, dtype=np.float64), forward) < 0.999:
            warnings.warn(
                "MuJoCo's headlight does not follow the render camera (it points along "
                f"{np.round(light.dir, 3).tolist()}, the camera along {np.round(forward, 3).tolist()}): "
                "targets are lit from a fixed world direction, which view-dependent colour in the "
                "body frame cannot reproduce exactly; the renderer should set the headlight's pos/dir "
                "to the camera's eye/forward after mjv_updateScene",
                stacklevel=2,
            )
            return False
    return True


def make_dataset(robot: Robot, config: FitConfig, *, progress: bool = False) -> FitData:
    """The fit's training data (deterministic in ``config.seed``)."""
    rng_q = np.random.default_rng((config.seed, STREAM_POSES))
    rng_c = np.random.default_rng((config.seed, STREAM_CAMERAS))
    qs = robot.random_q(rng_q, config.n_poses)
    zoomed = config.zoom is not None and max(config.zoom) > 1.0
    if zoomed:
        drawn = np.unique([m.body for m in mesh_init.visual_meshes(robot)])
    cams = []
    for q in qs:
        aim = forward_kinematics_numpy(robot, q).pos[drawn] if zoomed else None
        cams.append(
            sphere_cameras(
                robot,
                config.views_per_pose,
                rng_c,
                config.image_size,
                elevation_deg=config.elevation_deg,
                distance_scale=config.distance_scale,
                zoom=config.zoom,
                aim_points=aim,
            )
        )
    return render_dataset(robot, qs, cams, progress=progress, supersample=config.supersample)
