"""The ``Robot`` description: a MuJoCo model plus the planning joints.

A robot is everything the planner needs to know about an arm that does not
change between problems: how to build its MuJoCo model, which joints are
planned (in the order of the configuration vector ``q``), their limits, the
canonical start pose and a default camera.

Geom groups are normalised by every builder so that the rest of the library
can rely on them:

* group 2 (``VISUAL_GROUP``): geoms that are drawn (visual meshes),
* group 3 (``COLLISION_GROUP``): geoms used only for collision,
* group 1 (``OBSTACLE_GROUP``): box obstacles added by a scene.

A geom may be both drawn and collide (Fetch ships one mesh per link): such a
geom sits in group 2 with a non-zero ``contype``/``conaffinity``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import mujoco
import numpy as np

from vrrt_jax.camera import Camera, look_at

VISUAL_GROUP = 2
COLLISION_GROUP = 3
OBSTACLE_GROUP = 1


class RobotError(ValueError):
    """A robot could not be built or a configuration does not fit it."""


@dataclasses.dataclass(frozen=True)
class Robot:
    """A planning robot.

    Attributes:
      name: registry name (``"panda"``) or the MJCF file's stem.
      joint_names: planning joints, in the order of ``q``.
      lower, upper: [d] joint limits (rad for hinges, m for slides).
      q_start: [d] canonical start configuration.
      camera_eye, camera_target: default camera pose (world frame, metres).
      camera_fovy: default vertical field of view (degrees).
      source: where the assets come from (package and version, or a path).
      build_spec: returns a fresh ``mujoco.MjSpec`` of the robot alone, with
        groups normalised, margins zero and all non-planning joints removed
        or kept at their ``qpos0``.
      look_alike_turns: (joint name, angle in rad) pairs: turning that joint
        by the angle leaves the robot looking the same from every camera (a
        gripper's half-turn symmetry), so no image can tell the two apart
        (``metrics.look_alike_joint_errors``).
    """

    name: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    q_start: np.ndarray
    camera_eye: tuple[float, float, float]
    camera_target: tuple[float, float, float]
    camera_fovy: float
    source: str
    build_spec: Callable[[], mujoco.MjSpec] = dataclasses.field(repr=False, compare=False)
    look_alike_turns: tuple[tuple[str, float], ...] = ()

    @property
    def look_alike_periods(self) -> np.ndarray:
        """[d] each joint's look-alike turn (rad), 0 for none (``look_alike_turns``)."""
        periods = np.zeros(self.dof)
        for name, angle in self.look_alike_turns:
            periods[self.joint_names.index(name)] = angle
        return periods

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def spec(self) -> mujoco.MjSpec:
        """A fresh, editable ``MjSpec`` of the robot alone."""
        return self.build_spec()

    @functools.cached_property
    def model(self) -> mujoco.MjModel:
        """The compiled robot alone (no obstacles), cached."""
        return compile_spec(self.spec(), self.name)

    @functools.cached_property
    def T_world_base(self) -> np.ndarray:
        """[4, 4] pose of the robot's base frame in MuJoCo's world frame.

        The base frame is the frame of the model's first body when that body
        is welded to the world (Panda ``link0``, Fetch ``base_link``, UR5e
        ``base``, which the Menagerie file turns by pi about z: the UR
        controller's base frame), else the world frame. Camera files give
        poses in it.
        """
        m = self.model
        T = np.eye(4)
        if m.nbody > 1 and m.body_parentid[1] == 0 and m.body_jntnum[1] == 0:
            data = mujoco.MjData(m)
            mujoco.mj_kinematics(m, data)
            T[:3, :3] = data.xmat[1].reshape(3, 3)
            T[:3, 3] = data.xpos[1]
        return T

    def camera(self, width: int = 480, height: int | None = None) -> Camera:
        """The default camera, framing the whole reachable arm."""
        height = width if height is None else height
        return look_at(
            self.camera_eye,
            self.camera_target,
            fovy_deg=self.camera_fovy,
            width=width,
            height=height,
        )

    def check_q(self, q, name: str = "q", *, within_limits: bool = True) -> np.ndarray:
        """Validate a configuration [d] (or a batch [..., d]); return it as float64.

        Raises ``RobotError`` naming ``name`` for a wrong length, NaN/Inf or
        (if ``within_limits``) a value outside the joint limits by more than a
        float32 rounding; values within that rounding are clipped to the limit.
        """
        try:
            q = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise RobotError(f"{name}: expected {self.dof} numbers for {self.name}, got {q!r}") from e
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise RobotError(
                f"{name}: {self.name} has {self.dof} planning joints "
                f"({', '.join(self.joint_names)}), got shape {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise RobotError(f"{name}: contains NaN or Inf: {q}")
        if within_limits:
            # A configuration computed in float32 (on a GPU, say) and clipped to a limit there
            # lands up to one float32 rounding beyond the float64 limit: accept and clip that.
            tol = 4 * np.finfo(np.float32).eps * np.maximum(1.0, np.maximum(np.abs(self.lower), np.abs(self.upper)))
            bad = (q < self.lower - tol) | (q > self.upper + tol)
            if np.any(bad):
                j = int(np.argwhere(bad)[0][-1])
                raise RobotError(
                    f"{name}: joint {self.joint_names[j]} = {q[..., j].ravel()[0]:.4f} is outside "
                    f"its limits [{self.lower[j]:.4f}, {self.upper[j]:.4f}]"
                )
            q = np.clip(q, self.lower, self.upper)
        return q

    def random_q(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """Configurations uniform within the limits: [d] or [n, d]."""
        shape = (self.dof,) if n is None else (n, self.dof)
        return rng.uniform(self.lower, self.upper, size=shape)

    def qpos(self, q, model: mujoco.MjModel | None = None) -> np.ndarray:
        """Full MuJoCo ``qpos`` [nq] for a planning configuration ``q`` [d]."""
        model = self.model if model is None else model
        qpos = model.qpos0.copy()
        qpos[joint_qpos_addresses(model, self.joint_names)] = q
        return qpos


def compile_spec(spec: mujoco.MjSpec, name: str) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as e:  # MuJoCo raises ValueError with its own message
        raise RobotError(f"{name}: MuJoCo could not compile the model: {e}") from e


def joint_qpos_addresses(model: mujoco.MjModel, joint_names) -> np.ndarray:
    """[d] ``qpos`` addresses of the named hinge or slide joints."""
    adr = []
    for j in joint_names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if jid < 0:
            raise RobotError(f"no joint named {j!r} in the model")
        if int(model.jnt_type[jid]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise RobotError(f"joint {j!r} is not a hinge or slide joint; only those can be planned")
        adr.append(model.jnt_qposadr[jid])
    return np.asarray(adr, dtype=np.int64)


def canonical_start(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Dr.Robot's start convention: zero, or the nearest limit where 0 is excluded."""
    return np.clip(np.zeros_like(lower), lower, upper)


def default_view(
    base: np.ndarray, reach: float, *, azimuth_deg: float = 35.0, elevation_deg: float = 25.0, fovy: float = 45.0
) -> tuple[tuple[float, ...], tuple[float, ...], float]:
    """A camera that sees a sphere of radius ``reach`` around ``base`` whole.

    Returns (eye, target, fovy). The camera sits on a sphere around the target
    at the distance where the reach sphere just fits the vertical FOV.
    """
    target = np.asarray(base, dtype=float)
    dist = reach / np.sin(np.radians(fovy) / 2.0)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    eye = target + dist * direction
    return tuple(float(x) for x in eye), tuple(float(x) for x in target), float(fovy)


def frame_points(
    points: np.ndarray, *, azimuth_deg: float = 35.0, elevation_deg: float = 25.0, fovy: float = 45.0,
    margin: float = 0.0,
) -> tuple[tuple[float, ...], tuple[float, ...], float]:
    """The closest camera on a view direction whose square image holds ``points``.

    ``points`` [n, 3] (m) are grown by ``margin`` (m) sideways. The camera
    looks along the direction given by azimuth/elevation (from the target
    toward the eye); the target is moved so that the points' angular extent
    is centred, and the distance is the smallest at which every point lies
    inside the vertical and horizontal FOV. Returns (eye, target, fovy).
    """
    points = np.asarray(points, dtype=float)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    back = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # target -> eye
    forward = -back
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_half = np.tan(np.radians(fovy) / 2.0)
    target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    for _ in range(4):  # alternate: distance for this target, then centre the angular extent
        rel = points - target
        x, y, z = rel @ right, rel @ up, rel @ forward
        dist = float(np.max((np.maximum(np.abs(x), np.abs(y)) + margin) / tan_half - z))
        depth = z + dist
        ax, ay = (x + np.sign(x) * margin) / depth, (y + np.sign(y) * margin) / depth
        target = target + right * 0.5 * (ax.max() + ax.min()) * dist + up * 0.5 * (ay.max() + ay.min()) * dist
    rel = points - target
    x, y, z = rel @ right, rel @ up, rel @ forward
    dist = float(np.max((np.maximum(np.abs(x), np.abs(y)) + margin) / tan_half - z))
    eye = target + dist * back
    return tuple(float(v) for v in eye), tuple(float(v) for v in target), float(fovy)


def frame_reachable(
    robot: Robot,
    *,
    azimuth_deg: float = 35.0,
    elevation_deg: float = 25.0,
    fovy: float = 45.0,
    margin: float = 0.08,
    n_samples: int = 2000,
) -> Robot:
    """``robot`` with a default camera that sees every reachable pose.

    Body origins over ``n_samples`` seeded random configurations (plus the
    start), grown sideways by ``margin`` metres for the link surfaces beyond
    the origins, all fit the image of the closest camera on the view
    direction (``frame_points``): tighter than framing their bounding sphere,
    which left the arm small in the image.
    """
    model = robot.model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    points = []
    for q in np.concatenate([robot.q_start[None], robot.random_q(rng, n_samples)]):
        data.qpos[:] = robot.qpos(q, model)
        mujoco.mj_kinematics(model, data)
        points.append(data.xpos[1:].copy())
    points = np.concatenate(points)
    eye, target, fovy = frame_points(points, azimuth_deg=azimuth_deg, elevation_deg=elevation_deg, fovy=fovy,
                                     margin=margin)
    return dataclasses.replace(robot, camera_eye=eye, camera_target=target, camera_fovy=fovy)


# --------------------------------------------------------------------------
# Spec surgery shared by the builders.


def zero_margins(spec: mujoco.MjSpec) -> None:
    """MJX rejects non-zero geom margins; the planner's checker uses its own."""
    for g in spec.geoms:
        g.margin = 0.0
        g.gap = 0.0


def remove_lights(spec: mujoco.MjSpec) -> None:
    """Only MuJoCo's headlight lights the robot.

    With a light that moves with the camera, shading depends only on the
    surface normal relative to the view direction, so view-dependent colours
    stored in each body's frame can reproduce it exactly as links turn.
    """
    for light in list(spec.lights):
        spec.delete(light)


def set_headlight(spec: mujoco.MjSpec) -> None:
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.65, 0.65, 0.65]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.visual.headlight.active = 1


def freeze_joint(spec: mujoco.MjSpec, joint_name: str, value: float = 0.0) -> None:
    """Remove a joint, leaving its body fixed at ``value`` (rad or m).

    For a slide joint the body is moved by ``value`` along the axis; for a hinge
    it is turned by ``value - ref`` about the axis through the joint's position.
    """
    joint = spec.joint(joint_name)
    if joint is None:
        raise RobotError(f"freeze_joint: no joint {joint_name!r}")
    body = joint.parent
    axis = np.asarray(joint.axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(body.quat, dtype=float))
        body.pos = np.asarray(body.pos, dtype=float) + R.reshape(3, 3) @ axis * value
    elif joint.type == mujoco.mjtJoint.mjJNT_HINGE:
        angle = value - float(joint.ref)
        if abs(angle) > 0:
            if np.linalg.norm(np.asarray(joint.pos)) > 0:
                raise RobotError(f"freeze_joint: hinge {joint_name!r} with an offset pivot is not supported")
            dq = np.zeros(4)
            mujoco.mju_axisAngle2Quat(dq, axis, angle)
            q = np.zeros(4)
            mujoco.mju_mulQuat(q, np.asarray(body.quat, dtype=float), dq)
            body.quat = q
    else:
        raise RobotError(f"freeze_joint: {joint_name!r} is neither hinge nor slide")
    spec.delete(joint)
