"""Forward kinematics: planning configuration -> body poses.

``q`` [d] holds the planning joints in ``robot.joint_names`` order; every other
joint of the model stays at ``qpos0``. The kinematic tree is walked body by
body from the world, composing each body's offset from its parent with its
joints' motions, exactly as MuJoCo's ``mj_kinematics`` does (hinge, slide,
ball and free joints; mocap bodies sit at their model pose). The tree's
structure is static and its numbers (offsets, joint axes and anchors) are
arrays, so one compiled program serves every value of them and they can be
differentiated too.

Why not ``mjx.kinematics``: it computes the same poses (the tests compare both
with C MuJoCo), but it builds a whole ``mjx.Data`` and a general tree scan, and
a program that renders or checks a batch of configurations traces and
compiles several times slower with it (``benchmarks/BENCHMARKS.md``,
section 11). MJX still does the collision queries.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vrrt_jax.robots import Robot
from vrrt_jax.robots.robot import joint_qpos_addresses

_FREE, _BALL, _SLIDE, _HINGE = (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL),
                                int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


class BodyPoses(NamedTuple):
    """World poses of every body (index 0 is the world).

    pos: [nbody, 3] metres. quat: [nbody, 4] (w, x, y, z). rot: [nbody, 3, 3].
    """

    pos: jax.Array
    quat: jax.Array
    rot: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Kinematics:
    """A model's kinematic tree: what ``forward_kinematics`` needs.

    Attributes (arrays):
      body_pos: [nbody, 3] each body's offset in its parent's frame (m).
      body_quat: [nbody, 4] its orientation there (w, x, y, z).
      joint_axis: [njnt, 3] joint axes in their body's frame.
      joint_pos: [njnt, 3] joint anchors in their body's frame (m).
      qpos0: [nq] the model's reference configuration.
      qpos_adr: [d] qpos addresses of the planning joints.
    Attributes (static):
      parent: [nbody] parent body of each body (-1 for the world).
      body_joints: per body, its joints' (id, type, qpos address), in order.
      mocap: per body, whether it is a mocap body (placed at its model pose).
      body_names: names of the bodies, index-aligned with ``BodyPoses``.
    """

    body_pos: jax.Array
    body_quat: jax.Array
    joint_axis: jax.Array
    joint_pos: jax.Array
    qpos0: jax.Array
    qpos_adr: jax.Array
    parent: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    body_joints: tuple[tuple[tuple[int, int, int], ...], ...] = dataclasses.field(metadata=dict(static=True))
    mocap: tuple[bool, ...] = dataclasses.field(metadata=dict(static=True))
    body_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))

    @property
    def dof(self) -> int:
        return int(self.qpos_adr.shape[0])

    def body_index(self, name: str) -> int:
        return self.body_names.index(name)


def kinematics_of_model(model: mujoco.MjModel, joint_names) -> Kinematics:
    """The kinematic tree of any ``MjModel``, with ``joint_names`` as the planning joints."""
    f32 = lambda x: jnp.asarray(x, dtype=jnp.float32)  # noqa: E731
    body_joints = tuple(
        tuple((j, int(model.jnt_type[j]), int(model.jnt_qposadr[j]))
              for j in range(int(model.body_jntadr[b]), int(model.body_jntadr[b]) + int(model.body_jntnum[b])))
        for b in range(model.nbody)
    )
    return Kinematics(
        body_pos=f32(model.body_pos),
        body_quat=f32(model.body_quat),
        joint_axis=f32(model.jnt_axis.reshape(-1, 3)),
        joint_pos=f32(model.jnt_pos.reshape(-1, 3)),
        qpos0=f32(model.qpos0),
        qpos_adr=jnp.asarray(joint_qpos_addresses(model, joint_names), dtype=jnp.int32),
        parent=tuple(int(p) if b else -1 for b, p in enumerate(model.body_parentid)),
        body_joints=body_joints,
        mocap=tuple(bool(model.body_mocapid[b] >= 0) for b in range(model.nbody)),
        body_names=tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or "world" for i in range(model.nbody)),
    )


def make_kinematics(robot: Robot) -> Kinematics:
    """The robot's kinematic tree (body indices as in ``robot.model``)."""
    return kinematics_of_model(robot.model, robot.joint_names)


def full_qpos(kin: Kinematics, q: jax.Array) -> jax.Array:
    """[nq] MuJoCo qpos for a planning configuration ``q`` [d]."""
    return kin.qpos0.at[kin.qpos_adr].set(q.astype(kin.qpos0.dtype))


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product of quaternions [..., 4] (w, x, y, z)."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_rotate(quat: jax.Array, v: jax.Array) -> jax.Array:
    """``v`` [..., 3] rotated by unit quaternions ``quat`` [..., 4]."""
    w, u = quat[..., :1], quat[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """[..., 3, 3] rotation matrices of unit quaternions [..., 4]."""
    w, x, y, z = jnp.moveaxis(quat, -1, 0)
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _normalize(quat: jax.Array) -> jax.Array:
    return quat * jax.lax.rsqrt(jnp.maximum(jnp.sum(quat * quat, axis=-1, keepdims=True), 1e-30))


def forward_kinematics(kin: Kinematics, q: jax.Array) -> BodyPoses:
    """World poses of all bodies at configuration ``q`` [d] (rad / m).

    ``mj_kinematics``'s recursion, body by body: the parent's pose composed
    with the body's offset, then each joint in order (a slide moves along its
    world axis; a hinge or ball turns about its anchor; a free joint sets the
    pose). Pure and jit/vmap/grad-able; vmap over ``q`` for batches.
    """
    qpos = full_qpos(kin, jnp.asarray(q))
    dtype = qpos.dtype
    pos = [jnp.zeros(3, dtype)]
    quat = [jnp.array([1.0, 0.0, 0.0, 0.0], dtype)]
    for b in range(1, len(kin.parent)):
        if kin.mocap[b]:
            xpos, xquat = kin.body_pos[b], kin.body_quat[b]
        else:
            p = kin.parent[b]
            xpos = pos[p] + quat_rotate(quat[p], kin.body_pos[b])
            xquat = quat_mul(quat[p], kin.body_quat[b])
        for j, jtype, adr in kin.body_joints[b]:
            if jtype == _FREE:
                xpos, xquat = qpos[adr:adr + 3], _normalize(qpos[adr + 3:adr + 7])
                continue
            anchor = xpos + quat_rotate(xquat, kin.joint_pos[j])
            if jtype == _SLIDE:
                xpos = xpos + quat_rotate(xquat, kin.joint_axis[j]) * (qpos[adr] - kin.qpos0[adr])
                continue
            if jtype == _BALL:
                local = _normalize(qpos[adr:adr + 4])
            else:
                half = 0.5 * (qpos[adr] - kin.qpos0[adr])
                local = jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * kin.joint_axis[j]])
            xquat = quat_mul(xquat, local)
            xpos = anchor - quat_rotate(xquat, kin.joint_pos[j])  # turned about the anchor
        quat.append(_normalize(xquat))
        pos.append(xpos)
    quat = jnp.stack(quat)
    return BodyPoses(pos=jnp.stack(pos), quat=quat, rot=quat_to_mat(quat))


def forward_kinematics_numpy(robot: Robot, q) -> BodyPoses:
    """C MuJoCo ``mj_kinematics`` on the robot's own model: the oracle."""
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = robot.qpos(np.asarray(q, dtype=np.float64), model)
    mujoco.mj_kinematics(model, data)
    return BodyPoses(pos=data.xpos.copy(), quat=data.xquat.copy(), rot=data.xmat.reshape(-1, 3, 3).copy())
