"""Pinhole cameras as pytrees.

Conventions (shared by the Gaussian rasterizer and the MuJoCo renderer):

* Camera axes are OpenCV's: x right, y down, z forward (into the scene).
* ``T_cam_world`` [4, 4] maps homogeneous world points into the camera frame.
* Image coordinates are continuous: pixel (row v, column u) covers
  ``[u, u + 1) x [v, v + 1)`` and its centre is at ``(u + 0.5, v + 0.5)``.
  A point at camera-frame ``(x, y, z)`` lands at ``u = fx * x / z + cx``,
  ``v = fy * y / z + cy``. With ``cx = width / 2`` the optical axis hits the
  image centre, as in OpenGL (and so MuJoCo).

``width`` and ``height`` change array shapes and are static; the intrinsics and
the pose are traced, so a sweep over camera poses does not recompile.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

# MuJoCo cameras look along -z with y up; OpenCV looks along +z with y down.
_R_MJCAM_CVCAM = np.diag([1.0, -1.0, -1.0])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
      fx, fy: focal lengths in pixels, scalars.
      cx, cy: principal point in continuous pixel coordinates, scalars.
      T_cam_world: [4, 4] world-to-camera rigid transform (OpenCV axes).
      width, height: image size in pixels (static).
    """

    fx: jax.Array
    fy: jax.Array
    cx: jax.Array
    cy: jax.Array
    T_cam_world: jax.Array
    width: int = dataclasses.field(metadata=dict(static=True))
    height: int = dataclasses.field(metadata=dict(static=True))

    @property
    def R_cam_world(self) -> jax.Array:
        """[3, 3] rotation part of ``T_cam_world``."""
        return self.T_cam_world[..., :3, :3]

    @property
    def t_cam_world(self) -> jax.Array:
        """[3] translation part of ``T_cam_world``."""
        return self.T_cam_world[..., :3, 3]

    @property
    def position_world(self) -> jax.Array:
        """[3] camera centre in world coordinates."""
        R = self.R_cam_world
        return -jnp.swapaxes(R, -1, -2) @ self.t_cam_world

    @property
    def fovy(self) -> float:
        """Vertical field of view in degrees (host-side, for MuJoCo)."""
        return float(np.degrees(2.0 * np.arctan(0.5 * self.height / float(self.fy))))

    def intrinsics(self) -> jax.Array:
        """[3, 3] matrix K."""
        z = jnp.zeros_like(jnp.asarray(self.fx, dtype=jnp.float32))
        o = jnp.ones_like(z)
        return jnp.stack(
            [
                jnp.stack([self.fx * o, z, self.cx * o]),
                jnp.stack([z, self.fy * o, self.cy * o]),
                jnp.stack([z, z, o]),
            ]
        )

    def resized(self, width: int, height: int | None = None) -> "Camera":
        """The same camera with the image scaled to ``width`` x ``height``.

        Scaling keeps the field of view, so a point lands at the same relative
        image position at any resolution.
        """
        height = width if height is None else height
        width, height = _check_size("width", width), _check_size("height", height)
        sx, sy = width / self.width, height / self.height
        return Camera(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=self.cx * sx,
            cy=self.cy * sy,
            T_cam_world=self.T_cam_world,
            width=int(width),
            height=int(height),
        )

    def to_json(self) -> dict:
        return dict(
            fx=float(self.fx),
            fy=float(self.fy),
            cx=float(self.cx),
            cy=float(self.cy),
            T_cam_world=np.asarray(self.T_cam_world, dtype=float).tolist(),
            width=self.width,
            height=self.height,
        )

    @staticmethod
    def from_json(d: dict) -> "Camera":
        """The camera ``to_json`` wrote; ``ValueError`` naming the field for bad input."""
        if not isinstance(d, dict):
            raise ValueError(f"camera JSON: expected an object, got {type(d).__name__}")
        for k in ("fx", "fy", "cx", "cy", "T_cam_world", "width", "height"):
            if k not in d:
                raise ValueError(f"camera JSON: missing {k!r}")
        fx, fy = _positive("fx", d["fx"]), _positive("fy", d["fy"])
        cx, cy = _finite("cx", d["cx"]), _finite("cy", d["cy"])
        try:
            T = np.asarray(d["T_cam_world"], dtype=float)
        except (TypeError, ValueError):
            T = np.zeros(0)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_cam_world: expected a 4x4 matrix of finite numbers, got shape {T.shape}")
        return Camera(
            fx=jnp.float32(fx),
            fy=jnp.float32(fy),
            cx=jnp.float32(cx),
            cy=jnp.float32(cy),
            T_cam_world=jnp.asarray(T, dtype=jnp.float32),
            width=_check_size("width", _integral(d["width"])),
            height=_check_size("height", _integral(d["height"])),
        )


def _integral(v):
    """JSON writers may store 480 as 480.0."""
    return int(v) if isinstance(v, float) and v.is_integer() else v


def _check_size(name: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{name}: expected an integer >= 1 (pixels), got {v!r}")
    return int(v)


def _three(name: str, v) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = np.full(0, np.nan)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {v!r}")
    return a


def _finite(name: str, v, *, positive: bool = False) -> float:
    try:
        x = float(v) if not isinstance(v, (str, bool)) else float("nan")
    except (TypeError, ValueError):
        x = float("nan")
    if not math.isfinite(x) or (positive and x <= 0):
        raise ValueError(f"{name}: expected a finite number{' > 0' if positive else ''}, got {v!r}")
    return x


def _positive(name: str, v) -> float:
    return _finite(name, v, positive=True)


def _centred_intrinsics(fovy_deg: float, width: int, height: int):
    fy = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return fy, fy, 0.5 * width, 0.5 * height


def _T_from_R_t(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def look_at(
    eye,
    target,
    up=(0.0, 0.0, 1.0),
    *,
    fovy_deg: float = 45.0,
    width: int = 480,
    height: int = 480,
) -> Camera:
    """A camera at ``eye`` [3] looking at ``target`` [3] (metres, world frame).

    ``up`` [3] is the world direction that appears upward in the image; square
    pixels, principal point at the image centre, vertical FOV in degrees.
    """
    eye, target, up = _three("eye", eye), _three("target", target), _three("up", up)
    width, height = _check_size("width", width), _check_size("height", height)
    try:
        fovy_ok = 0.0 < float(fovy_deg) < 180.0
    except (TypeError, ValueError):
        fovy_ok = False
    if not fovy_ok:
        raise ValueError(f"fovy_deg: expected a number in (0, 180) degrees, got {fovy_deg!r}")
    forward = target - eye
    if not np.all(np.isfinite(forward)) or np.linalg.norm(forward) < 1e-9:
        raise ValueError(f"look_at: eye {eye} and target {target} must differ and be finite")
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up)  # right = forward x up (y points down)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"look_at: up {up} is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_world_cam = np.stack([x, y, z], axis=1)
    R_cam_world = R_world_cam.T
    T = _T_from_R_t(R_cam_world, -R_cam_world @ eye)
    fx, fy, cx, cy = _centred_intrinsics(fovy_deg, width, height)
    return Camera(
        fx=jnp.float32(fx),
        fy=jnp.float32(fy),
        cx=jnp.float32(cx),
        cy=jnp.float32(cy),
        T_cam_world=jnp.asarray(T, dtype=jnp.float32),
        width=int(width),
        height=int(height),
    )


def scale_camera(camera: Camera, factor: float) -> Camera:
    """The same view at ``factor`` times the resolution (``width * factor`` must be whole).

    With continuous pixel coordinates (pixel i spans [i, i + 1]) scaling the
    intrinsics maps every ray to the same place in the image.
    """
    width, height = camera.width * factor, camera.height * factor
    if not (factor > 0 and float(width).is_integer() and float(height).is_integer()):
        raise ValueError(f"scale_camera: {camera.width}x{camera.height} times {factor} is not a whole image size")
    return dataclasses.replace(camera, fx=camera.fx * factor, fy=camera.fy * factor, cx=camera.cx * factor,
                               cy=camera.cy * factor, width=int(width), height=int(height))


def from_mujoco(model, data, camera: int | str, width: int = 480, height: int = 480) -> Camera:
    """The camera ``camera`` (id or name) of a MuJoCo ``model`` posed in ``data``.

    ``mj_forward`` (or ``mj_kinematics`` then ``mj_camlight``) must have run so
    ``data.cam_xpos`` and ``data.cam_xmat`` are current.
    """
    import mujoco

    cam_id = camera if isinstance(camera, int) else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam_id < 0 or cam_id >= model.ncam:
        raise ValueError(f"from_mujoco: no camera {camera!r} in the model")
    R_world_mjcam = data.cam_xmat[cam_id].reshape(3, 3)
    R_world_cam = R_world_mjcam @ _R_MJCAM_CVCAM
    R_cam_world = R_world_cam.T
    eye = data.cam_xpos[cam_id]
    T = _T_from_R_t(R_cam_world, -R_cam_world @ eye)
    fx, fy, cx, cy = _centred_intrinsics(float(model.cam_fovy[cam_id]), width, height)
    return Camera(
        fx=jnp.float32(fx),
        fy=jnp.float32(fy),
        cx=jnp.float32(cx),
        cy=jnp.float32(cy),
        T_cam_world=jnp.asarray(T, dtype=jnp.float32),
        width=int(width),
        height=int(height),
    )


def mujoco_pose(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Position [3] and quaternion [4] (w, x, y, z) of a MuJoCo camera body
    that sees what ``camera`` sees (MuJoCo's camera looks along its -z)."""
    T = np.asarray(camera.T_cam_world, dtype=float)
    R_world_cam = T[:3, :3].T
    eye = -R_world_cam @ T[:3, 3]
    R_world_mjcam = R_world_cam @ _R_MJCAM_CVCAM
    import mujoco

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R_world_mjcam.reshape(-1))
    return eye, quat


def transform_points(T: jax.Array, points: jax.Array) -> jax.Array:
    """Apply a [4, 4] rigid transform to points [..., 3]."""
    return points @ T[:3, :3].T + T[:3, 3]


def project(camera: Camera, points_world: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Project world points [..., 3] to pixel coordinates.

    Returns:
      uv: [..., 2] continuous pixel coordinates (u = column, v = row).
      depth: [...] camera-frame z in metres (positive in front of the camera).
    """
    p_cam = transform_points(camera.T_cam_world, points_world)
    z = p_cam[..., 2]
    safe_z = jnp.where(jnp.abs(z) > 1e-9, z, 1e-9)
    u = camera.fx * p_cam[..., 0] / safe_z + camera.cx
    v = camera.fy * p_cam[..., 1] / safe_z + camera.cy
    return jnp.stack([u, v], axis=-1), z
