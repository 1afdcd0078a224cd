"""Robot Gaussians: 3D Gaussians attached to the links of a robot.

Every Gaussian belongs to one MuJoCo body and lives in that body's frame, so
forward kinematics poses them exactly (rigid links need no skinning). The
pipeline of the visual loss is::

    q [d] --forward_kinematics--> BodyPoses --pose--> Gaussians (world)
          --rasterize--> RenderOutput --mean squared error vs goal--> loss

Colour is view dependent through low-order real spherical harmonics (3DGS's
basis and ``+ 0.5`` offset) evaluated at the viewing direction expressed in
the Gaussian's BODY frame, so shading follows a link as it turns. MuJoCo's
headlight is a directional light along the camera's optical axis (checked on
a probe sphere: the brightest point is where the normal faces the optical
axis, not the camera centre), with no specular term, so MuJoCo's shaded colour
of a surface point is ``rgba * (ambient + diffuse * max(0, -n . f))`` with
``f`` the optical axis: a function of ``R_world_body^T f`` only. The default
``view_dir="axis"`` therefore evaluates the harmonics at the optical axis,
which reproduces that shading exactly; ``view_dir="ray"`` uses the per-Gaussian
ray direction (3DGS's choice, for lights that are not directional). This needs
a renderer whose headlight moves with the camera it is given
(``vrrt_jax.render.fit_setup.check_headlight`` tests one).

``antialiased=True`` models scale opacities by the rasterizer dilation's area
ratio (gsplat's "antialiased" mode), so they stay consistent across image
sizes; without it, a model fitted at one size erodes or fattens at others.

The initial Gaussians come from ``render.mesh_init.init_from_meshes`` (host
side, NumPy, sampled on the visual geoms).

Everything after initialisation is pure JAX: jit-, vmap- and grad-able, no
Python loops over Gaussians.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.camera import Camera
from vrrt_jax.kinematics import BodyPoses, Kinematics, forward_kinematics, quat_mul
from vrrt_jax.render.rasterize import Gaussians, RasterConfig, RenderOutput, quat_to_rotmat, rasterize

VIEW_DIRS = ("axis", "ray")

# Parameters optimised by the fitter (``body`` and the static metadata are not).
PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh")


# ---------------------------------------------------------------------------
# Spherical harmonics (3DGS / gsplat real basis, degree <= 3).

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def num_sh_bases(degree: int) -> int:
    """Number of coefficients per channel, ``(degree + 1)^2``."""
    if degree not in (0, 1, 2, 3):
        raise ValueError(f"sh degree must be 0, 1, 2 or 3, got {degree!r}")
    return (degree + 1) ** 2


def sh_basis(degree: int, dirs: jax.Array) -> jax.Array:
    """Real SH basis [..., (degree+1)^2] at unit directions ``dirs`` [..., 3]."""
    num_sh_bases(degree)
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    out = [jnp.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [
            SH_C2[0] * xy,
            SH_C2[1] * yz,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * xz,
            SH_C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * xy * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]
    return jnp.stack(out, axis=-1)


def eval_sh(degree: int, sh: jax.Array, dirs: jax.Array) -> jax.Array:
    """RGB [..., 3] = max(0, sum_k Y_k(dirs) sh_k + 0.5) for ``sh`` [..., K, 3]."""
    basis = sh_basis(degree, dirs)
    return jnp.maximum(jnp.einsum("...k,...kc->...c", basis, sh) + 0.5, 0.0)


# ---------------------------------------------------------------------------
# Vectors.


def _safe_normalize(v: jax.Array, eps: float = 1e-12) -> jax.Array:
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = n2 > eps
    v_safe = jnp.where(ok, v, jnp.ones_like(v))
    return jnp.where(ok, v_safe * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)



# ---------------------------------------------------------------------------
# The pytree.


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobotGaussians:
    """Gaussians attached to the bodies of a robot (all geometry in body frames).

    Attributes:
      body: [N] int32 MuJoCo body id of each Gaussian (data, not optimised).
      means: [N, 3] centres in the body frame, metres.
      quats: [N, 4] orientations in the body frame (w, x, y, z), unnormalised.
      log_scales: [N, 3] log standard deviations along the local axes (log m).
      opacity_logits: [N] logits of the opacities.
      sh: [N, K, 3] SH colour coefficients, K = (sh_degree + 1)^2, evaluated
        at the viewing direction in the body frame.
      robot_name: name of the robot the Gaussians were built for (static).
      sh_degree: SH degree, 0..3 (static).
      view_dir: ``"axis"`` (camera optical axis; exact for MuJoCo's headlight)
        or ``"ray"`` (camera centre to Gaussian) (static).
      antialiased: scale each opacity by ``sqrt(det(S) / det(S + eps2d I))``
        with S its projected 2D covariance (gsplat's "antialiased" mode,
        Mip-Splatting's 2D filter): the rasterizer's low-pass dilation then
        keeps a Gaussian's total weight, so a model renders consistently at
        other resolutions than it was fitted at (static).
    """

    body: jax.Array
    means: jax.Array
    quats: jax.Array
    log_scales: jax.Array
    opacity_logits: jax.Array
    sh: jax.Array
    robot_name: str = dataclasses.field(default="", metadata=dict(static=True))
    sh_degree: int = dataclasses.field(default=1, metadata=dict(static=True))
    view_dir: str = dataclasses.field(default="axis", metadata=dict(static=True))
    antialiased: bool = dataclasses.field(default=False, metadata=dict(static=True))

    @property
    def num_gaussians(self) -> int:
        return int(self.means.shape[-2])

    @property
    def opacities(self) -> jax.Array:
        """[N] in (0, 1)."""
        return jax.nn.sigmoid(self.opacity_logits)

    @property
    def scales(self) -> jax.Array:
        """[N, 3] standard deviations in metres."""
        return jnp.exp(self.log_scales)

    def params(self) -> dict[str, jax.Array]:
        """The optimised fields as a dict (keys ``PARAM_NAMES``)."""
        return {k: getattr(self, k) for k in PARAM_NAMES}

    def with_params(self, params: dict[str, jax.Array]) -> "RobotGaussians":
        return dataclasses.replace(self, **params)

    def replace(self, **kwargs) -> "RobotGaussians":
        return dataclasses.replace(self, **kwargs)


def validate(rg: RobotGaussians) -> None:
    """Host-side shape and value checks; raises ``ValueError``."""
    n = rg.means.shape[0]
    k = num_sh_bases(rg.sh_degree)
    expected = dict(
        body=(n,), means=(n, 3), quats=(n, 4), log_scales=(n, 3), opacity_logits=(n,), sh=(n, k, 3)
    )
    for name, shape in expected.items():
        got = tuple(np.shape(getattr(rg, name)))
        if got != shape:
            raise ValueError(f"RobotGaussians.{name}: expected shape {shape}, got {got}")
    if rg.view_dir not in VIEW_DIRS:
        raise ValueError(f"RobotGaussians.view_dir must be one of {VIEW_DIRS}, got {rg.view_dir!r}")
    for name in PARAM_NAMES:
        if not np.all(np.isfinite(np.asarray(getattr(rg, name)))):
            raise ValueError(f"RobotGaussians.{name} contains NaN or Inf")


# ---------------------------------------------------------------------------
# Posing and rendering (pure JAX).


def view_dirs_body(rg: RobotGaussians, body_poses: BodyPoses, camera: Camera, means_world: jax.Array) -> jax.Array:
    """Unit viewing directions [N, 3] in each Gaussian's body frame."""
    if rg.view_dir == "axis":
        d_world = jnp.broadcast_to(camera.R_cam_world[2], means_world.shape)  # optical axis
    else:
        d_world = _safe_normalize(means_world - camera.position_world)
    R_world_body = body_poses.rot[rg.body]  # [N, 3, 3]
    return jnp.einsum("nji,nj->ni", R_world_body, d_world)  # R^T d


def antialias_compensation(
    means_world: jax.Array, quats_world: jax.Array, scales: jax.Array, camera: Camera, config: RasterConfig
) -> jax.Array:
    """[N] factor ``sqrt(det(S) / det(S + eps2d I))``, S the 2D covariance of
    each Gaussian under the rasterizer's projection (same Jacobian and clip),
    in [0, 1]; 1 for Gaussians behind the camera."""
    R_cw = camera.R_cam_world
    p = means_world @ R_cw.T + camera.t_cam_world
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    z = jnp.where(z >= config.near, z, 1.0)  # safe before dividing
    rz = 1.0 / z
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    W, H, clip = camera.width, camera.height, config.jacobian_clip
    tan_x, tan_y = 0.5 * W / fx, 0.5 * H / fy
    tx = z * jnp.clip(x * rz, -(cx / fx + clip * tan_x), (W - cx) / fx + clip * tan_x)
    ty = z * jnp.clip(y * rz, -(cy / fy + clip * tan_y), (H - cy) / fy + clip * tan_y)
    M = R_cw @ quat_to_rotmat(quats_world) * scales[:, None, :]  # [N, 3, 3]
    j0 = jnp.stack([fx * rz, jnp.zeros_like(z), -fx * tx * rz * rz], axis=-1)  # [N, 3]
    j1 = jnp.stack([jnp.zeros_like(z), fy * rz, -fy * ty * rz * rz], axis=-1)
    u0 = jnp.einsum("ni,nij->nj", j0, M)  # rows of J M: S = (J M)(J M)^T
    u1 = jnp.einsum("ni,nij->nj", j1, M)
    a, b, c = jnp.sum(u0 * u0, -1), jnp.sum(u0 * u1, -1), jnp.sum(u1 * u1, -1)
    det = jnp.maximum(a * c - b * b, 0.0)
    det_blur = (a + config.eps2d) * (c + config.eps2d) - b * b
    return jnp.sqrt(det / jnp.maximum(det_blur, 1e-12))


def pose(
    rg: RobotGaussians, body_poses: BodyPoses, camera: Camera, config: RasterConfig = RasterConfig()
) -> Gaussians:
    """World-frame Gaussians for bodies at ``body_poses``, coloured for ``camera``.

    Args:
      rg: N body-frame Gaussians.
      body_poses: world poses of all bodies (``forward_kinematics``).
      camera: the viewing camera (for view-dependent colour).
      config: the rasterizer settings the result is drawn with (read only
        by ``rg.antialiased``: the dilation and projection).

    Returns:
      ``Gaussians`` with means [N, 3] (m), quats [N, 4], scales [N, 3] (m),
      opacities [N] and colours [N, 3] (RGB).
    """
    # Full float32 matrix products (GPUs default to TF32: ~1e-3 relative).
    with jax.default_matmul_precision("highest"):
        R_world_body = body_poses.rot[rg.body]
        means_world = jnp.einsum("nij,nj->ni", R_world_body, rg.means) + body_poses.pos[rg.body]
        quats_world = quat_mul(body_poses.quat[rg.body], rg.quats)
        dirs = view_dirs_body(rg, body_poses, camera, means_world)
        colors = eval_sh(rg.sh_degree, rg.sh, dirs)
        scales = jnp.exp(rg.log_scales)
        opacities = jax.nn.sigmoid(rg.opacity_logits)
        if rg.antialiased:
            opacities = opacities * antialias_compensation(means_world, quats_world, scales, camera, config)
    return Gaussians(means=means_world, quats=quats_world, scales=scales, opacities=opacities, colors=colors)


def render_q(
    rg: RobotGaussians,
    kin: Kinematics,
    q: jax.Array,
    camera: Camera,
    background: Any = (1.0, 1.0, 1.0),
    config: RasterConfig = RasterConfig(),
) -> RenderOutput:
    """Render the robot at configuration ``q`` [d] from ``camera``.

    ``background``: [3] or [H, W, 3]. ``config`` is static under jit.
    """
    poses = forward_kinematics(kin, q)
    return rasterize(pose(rg, poses, camera, config), camera, jnp.asarray(background, jnp.float32), config)


def image_loss(
    rg: RobotGaussians,
    kin: Kinematics,
    q: jax.Array,
    camera: Camera,
    goal_rgb: jax.Array,
    background: Any = (1.0, 1.0, 1.0),
    config: RasterConfig = RasterConfig(),
) -> jax.Array:
    """The paper's visual loss: mean squared error over pixels and channels
    between the render at ``q`` [d] and ``goal_rgb`` [H, W, 3] (in [0, 1])."""
    out = render_q(rg, kin, q, camera, background, config)
    return jnp.mean(jnp.square(out.rgb - goal_rgb))


@functools.partial(jax.jit, static_argnames=("config",))
def image_loss_and_grad(
    rg: RobotGaussians,
    kin: Kinematics,
    q: jax.Array,
    camera: Camera,
    goal_rgb: jax.Array,
    background: Any = (1.0, 1.0, 1.0),
    config: RasterConfig = RasterConfig(),
) -> tuple[jax.Array, jax.Array]:
    """(loss [], d loss / d q [d]) of ``image_loss``; jitted, vmap-able over q."""
    return jax.value_and_grad(image_loss, argnums=2)(rg, kin, q, camera, goal_rgb, background, config)


def batched_loss_and_grad(
    rg: RobotGaussians,
    kin: Kinematics,
    qs: jax.Array,
    camera: Camera,
    goal_rgb: jax.Array,
    background: Any = (1.0, 1.0, 1.0),
    config: RasterConfig = RasterConfig(),
) -> tuple[jax.Array, jax.Array]:
    """Loss [B] and gradient [B, d] at configurations ``qs`` [B, d], one goal
    and camera (the planner's batched expansion)."""

    def one(q):
        return jax.value_and_grad(image_loss, argnums=2)(rg, kin, q, camera, goal_rgb, background, config)

    return jax.vmap(one)(qs)
