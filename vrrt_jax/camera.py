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
import json
import math
import os
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vrrt_jax.io import write_text_atomic

MAX_SIZE = 4096  # px, the largest image side (as ``vrrt_jax.io`` reads images)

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

    def to_json(self, T_world_base=None) -> dict:
        """The camera as a camera file's JSON object (``CAMERA_FORMAT``).

        The pose is written as ``T_base_cam``: the camera's pose in the
        frame ``T_world_base`` [4, 4] (the robot's base frame; default: the
        world frame), camera axes OpenCV's.
        """
        T_world_cam = np.linalg.inv(np.asarray(self.T_cam_world, dtype=float))
        T_base_world = np.eye(4) if T_world_base is None else np.linalg.inv(np.asarray(T_world_base, dtype=float))
        return dict(
            format=CAMERA_FORMAT,
            version=CAMERA_VERSION,
            width=self.width,
            height=self.height,
            # float32 values: 7 decimals keep all they hold and drop the noise of the conversion
            fx=round(float(self.fx), 7),
            fy=round(float(self.fy), 7),
            cx=round(float(self.cx), 7),
            cy=round(float(self.cy), 7),
            T_base_cam=(np.round(T_base_world @ T_world_cam, 7) + 0.0).tolist(),
        )

    @staticmethod
    def from_json(d: dict, T_world_base=None) -> "Camera":
        """The camera of a camera file's JSON object; ``CameraError`` naming the field for bad input.

        Intrinsics: ``fx, fy, cx, cy`` (pixels) or OpenCV's camera matrix
        ``K`` [3, 3] (no skew), with ``width`` and ``height``; an optional
        ``distortion`` must be all zeros (undistort the image first). Pose,
        in the frame ``T_world_base`` (default: the world), one of:
        ``T_base_cam`` (the camera's pose, 4x4), ``T_cam_base`` (its
        inverse, OpenCV's extrinsics), or ``eye``, ``target`` (and ``up``,
        default +z) in metres. ``format`` and ``version``, if given, must be
        this module's. Unknown fields are refused.
        """
        if not isinstance(d, dict):
            raise CameraError(f"camera JSON: expected an object, got {type(d).__name__}")
        unknown = sorted(set(d) - _CAMERA_FIELDS)
        if unknown:
            raise CameraError(f"camera JSON: unknown field {unknown[0]!r} (known: {', '.join(sorted(_CAMERA_FIELDS))})")
        if d.get("format", CAMERA_FORMAT) != CAMERA_FORMAT:
            raise CameraError(f"camera JSON: format {d['format']!r} is not {CAMERA_FORMAT!r}")
        if d.get("version", CAMERA_VERSION) != CAMERA_VERSION:
            raise CameraError(f"camera JSON: version {d['version']!r} is not supported (expected {CAMERA_VERSION})")
        for k in ("width", "height"):
            if k not in d:
                raise CameraError(f"camera JSON: missing {k!r}")
        width = _check_size("width", _integral(d["width"]), CameraError)
        height = _check_size("height", _integral(d["height"]), CameraError)
        fx, fy, cx, cy = _intrinsics(d)
        if "distortion" in d:
            dist = _numbers("distortion", d["distortion"])
            if dist.ndim != 1 or np.any(dist != 0):
                raise CameraError("distortion: lens distortion is not modelled; undistort the image (OpenCV's "
                                  "cv2.undistort) and give zeros or leave the field out")
        T_cam_base = _pose(d)
        T_base_world = np.eye(4) if T_world_base is None else np.linalg.inv(np.asarray(T_world_base, dtype=float))
        return Camera(
            fx=jnp.float32(fx),
            fy=jnp.float32(fy),
            cx=jnp.float32(cx),
            cy=jnp.float32(cy),
            T_cam_world=jnp.asarray(T_cam_base @ T_base_world, dtype=jnp.float32),
            width=width,
            height=height,
        )

    def save(self, path, T_world_base=None) -> None:
        """Write a camera file (JSON, atomically); ``T_world_base`` as in ``to_json``."""
        text = json.dumps(self.to_json(T_world_base), indent=2)
        # one matrix row a line
        text = re.sub(r"\[\s+([^\[\]]+?)\s+\]", lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]",
                      text)
        write_text_atomic(os.fspath(path), text + "\n")

    @staticmethod
    def load(path, T_world_base=None) -> "Camera":
        """Read a camera file; ``CameraError`` (naming the file) if it cannot be read or is invalid."""
        path = os.fspath(path)
        try:
            with open(path) as f:
                d = json.load(f)
        except OSError as e:
            raise CameraError(f"cannot read camera file {path!r}: {e.strerror}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CameraError(f"camera file {path!r} is not valid JSON: {e}") from None
        try:
            return Camera.from_json(d, T_world_base)
        except CameraError as e:
            raise CameraError(f"camera file {path!r}: {e}") from None


CAMERA_FORMAT = "vrrt-camera"
CAMERA_VERSION = 1
_CAMERA_FIELDS = frozenset({"format", "version", "width", "height", "fx", "fy", "cx", "cy", "K", "distortion",
                            "T_base_cam", "T_cam_base", "eye", "target", "up"})
ROTATION_TOLERANCE = 1e-3  # max |R^T R - I| of a pose's rotation (files store rounded numbers)


class CameraError(ValueError):
    """A camera file or camera value is invalid."""


def _numbers(name: str, v) -> np.ndarray:
    """``v`` as a float array; ``CameraError`` if it is not all finite numbers."""
    ok = not isinstance(v, (str, bytes, bool, dict))
    try:
        a = np.asarray(v, dtype=float) if ok else None
    except (TypeError, ValueError):
        a = None
    if a is None or a.size == 0 or not np.all(np.isfinite(a)):
        raise CameraError(f"{name}: expected finite numbers, got {v!r}")
    return a


def _intrinsics(d: dict) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy from ``fx, fy, cx, cy`` or ``K``; both or neither refused."""
    named = [k for k in ("fx", "fy", "cx", "cy") if k in d]
    if "K" in d and named:
        raise CameraError(f"camera JSON: give either K or fx, fy, cx, cy, not both (got K and {', '.join(named)})")
    if "K" in d:
        K = _numbers("K", d["K"])
        if K.shape != (3, 3):
            raise CameraError(f"K: expected a 3x3 camera matrix, got shape {K.shape}")
        if K[0, 1] != 0 or K[1, 0] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)):
            raise CameraError(f"K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {K.tolist()}")
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        for name, v in (("K[0][0] (fx)", fx), ("K[1][1] (fy)", fy)):
            if not v > 0:
                raise CameraError(f"{name}: expected a focal length > 0 (pixels), got {v!r}; the matrix is singular"
                                  if v == 0 else f"{name}: expected a focal length > 0 (pixels), got {v!r}")
        return float(fx), float(fy), float(cx), float(cy)
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in d]
    if missing:
        raise CameraError(f"camera JSON: missing {missing[0]!r} (give fx, fy, cx, cy or K)")
    fx = _finite("fx", d["fx"], positive=True, error=CameraError)
    fy = _finite("fy", d["fy"], positive=True, error=CameraError)
    return fx, fy, _finite("cx", d["cx"], error=CameraError), _finite("cy", d["cy"], error=CameraError)


def _rigid(name: str, v) -> np.ndarray:
    """A 4x4 rigid transform, its rotation made exactly orthonormal; ``CameraError`` otherwise."""
    T = _numbers(name, v)
    if T.shape != (4, 4):
        raise CameraError(f"{name}: expected a 4x4 matrix of finite numbers, got shape {T.shape}")
    if np.max(np.abs(T[3] - (0.0, 0.0, 0.0, 1.0))) > 1e-9:
        raise CameraError(f"{name}: the last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if np.max(np.abs(R.T @ R - np.eye(3))) > ROTATION_TOLERANCE or np.linalg.det(R) <= 0:
        raise CameraError(f"{name}: the upper-left 3x3 block is not a rotation (orthonormal, determinant +1)")
    U, _, Vt = np.linalg.svd(R)
    out = T.copy()
    out[:3, :3] = U @ Vt
    return out


def _pose(d: dict) -> np.ndarray:
    """T_cam_base [4, 4] from exactly one of the pose forms."""
    forms = [k for k in ("T_base_cam", "T_cam_base") if k in d] + (["eye/target"] if "eye" in d or "target" in d else [])
    if len(forms) != 1:
        raise CameraError("camera JSON: give the pose once, as T_base_cam (the camera's pose in the robot's base "
                          "frame), T_cam_base, or eye and target" + (f" (got {', '.join(forms)})" if forms else ""))
    if "up" in d and forms[0] != "eye/target":
        raise CameraError("camera JSON: up goes with eye and target")
    if forms[0] == "T_base_cam":
        return np.linalg.inv(_rigid("T_base_cam", d["T_base_cam"]))
    if forms[0] == "T_cam_base":
        return _rigid("T_cam_base", d["T_cam_base"])
    for k in ("eye", "target"):
        if k not in d:
            raise CameraError(f"camera JSON: missing {k!r} (eye and target go together)")
    try:
        return look_at_T(d["eye"], d["target"], d.get("up", (0.0, 0.0, 1.0)))
    except ValueError as e:
        raise CameraError(str(e)) from None


def _integral(v):
    """JSON writers may store 480 as 480.0."""
    return int(v) if isinstance(v, float) and v.is_integer() else v


def _check_size(name: str, v, error=ValueError) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise error(f"{name}: expected an integer >= 1 (pixels), got {v!r}")
    if v > MAX_SIZE:
        raise error(f"{name}: {v} pixels is larger than {MAX_SIZE}")
    return int(v)


def _three(name: str, v) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = np.full(0, np.nan)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {v!r}")
    return a


def _finite(name: str, v, *, positive: bool = False, error=ValueError) -> float:
    try:
        x = float(v) if not isinstance(v, (str, bool)) else float("nan")
    except (TypeError, ValueError):
        x = float("nan")
    if not math.isfinite(x) or (positive and x <= 0):
        raise error(f"{name}: expected a finite number{' > 0' if positive else ''}, got {v!r}")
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
    T = look_at_T(eye, target, up)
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


def look_at_T(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_cam_world [4, 4] (OpenCV axes) of a camera at ``eye`` looking at ``target``, ``up`` upward in the image."""
    eye, target, up = _three("eye", eye), _three("target", target), _three("up", up)
    forward = target - eye
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError(f"look_at: eye {eye} and target {target} must differ and be finite")
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up)  # right = forward x up (y points down)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"look_at: up {up} is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_cam_world = np.stack([x, y, z], axis=1).T
    return _T_from_R_t(R_cam_world, -R_cam_world @ eye)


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
