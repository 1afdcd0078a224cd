import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.kinematics import forward_kinematics, forward_kinematics_numpy, make_kinematics


def test_fk_matches_mj_kinematics(robot, rng):
    kin = make_kinematics(robot)
    assert kin.body_names == tuple(
        __import__("mujoco").mj_id2name(robot.model, 1, i) or "world" for i in range(robot.model.nbody)
    )
    qs = robot.random_q(rng, 16)
    fk = jax.jit(jax.vmap(lambda q: forward_kinematics(kin, q)))
    out = fk(jnp.asarray(qs, jnp.float32))
    for i, q in enumerate(qs):
        ref = forward_kinematics_numpy(robot, q)
        np.testing.assert_allclose(out.pos[i], ref.pos, atol=2e-5)
        np.testing.assert_allclose(out.rot[i], ref.rot, atol=2e-5)
        # Quaternions up to sign.
        dots = np.abs(np.sum(np.asarray(out.quat[i]) * ref.quat, axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=2e-5)


def test_fk_is_differentiable_and_traces_once(robot, rng):
    kin = make_kinematics(robot)
    traces = []

    @jax.jit
    def tip_height(q):
        traces.append(1)
        return forward_kinematics(kin, q).pos[-1, 2]

    q0 = jnp.asarray(robot.random_q(rng), jnp.float32)
    g = jax.grad(tip_height)(q0)
    # Central finite differences in float64 through C MuJoCo.
    h = 1e-5
    fd = []
    for j in range(robot.dof):
        e = np.zeros(robot.dof)
        e[j] = h
        fd.append(
            (forward_kinematics_numpy(robot, np.asarray(q0, np.float64) + e).pos[-1, 2]
             - forward_kinematics_numpy(robot, np.asarray(q0, np.float64) - e).pos[-1, 2]) / (2 * h)
        )
    np.testing.assert_allclose(g, fd, atol=2e-4)
    tip_height(q0 + 0.1)
    n = len(traces)
    tip_height(q0 - 0.1)
    tip_height(q0 * 0.5)
    assert len(traces) == n  # new values do not retrace


# Every joint type MuJoCo has, anchors off the body origin, a tilted body and a mocap body.
_ALL_JOINTS_XML = """
<mujoco>
  <worldbody>
    <body name="mocap" mocap="true" pos="0.3 -0.2 0.1" quat="0.9 0.1 0.3 0.2"/>
    <body name="floating" pos="0 0 1">
      <freejoint name="free"/>
      <geom size="0.1"/>
      <body name="arm" pos="0.2 0.1 0" quat="0.8 0.2 -0.1 0.3">
        <joint name="hinge" type="hinge" axis="0.3 0.4 0.8" pos="0.05 0 0.02" ref="0.4"/>
        <joint name="slide" type="slide" axis="1 0.5 0" pos="0 0.1 0"/>
        <geom size="0.05"/>
        <body name="wrist" pos="0 0 0.3">
          <joint name="ball" type="ball" pos="0.01 0.02 0.03"/>
          <geom size="0.04"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_fk_of_every_joint_type_matches_mj_kinematics_and_mjx():
    import mujoco
    from mujoco import mjx

    from vrrt_jax.kinematics import kinematics_of_model

    model = mujoco.MjModel.from_xml_string(_ALL_JOINTS_XML)
    rng = np.random.default_rng(0)
    # Only hinges and slides can be planned; the free and ball joints are posed through qpos0.
    free, ball = (model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ("free", "ball"))
    free_quat, ball_quat = rng.normal(size=4), rng.normal(size=4)
    model.qpos0[free:free + 7] = np.concatenate([rng.normal(size=3), free_quat / np.linalg.norm(free_quat)])
    model.qpos0[ball:ball + 4] = ball_quat / np.linalg.norm(ball_quat)
    kin = kinematics_of_model(model, ["hinge", "slide"])
    planned = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ("hinge", "slide")]
    data = mujoco.MjData(model)
    mjx_model = mjx.put_model(model)
    for _ in range(5):
        q = np.array([rng.uniform(-3, 3), rng.uniform(-0.5, 0.5)])
        data.qpos[:] = model.qpos0
        data.qpos[planned] = q
        mujoco.mj_kinematics(model, data)
        out = forward_kinematics(kin, jnp.asarray(q, jnp.float32))
        np.testing.assert_allclose(out.pos, data.xpos, atol=1e-5)
        np.testing.assert_allclose(out.rot, data.xmat.reshape(-1, 3, 3), atol=1e-5)
        by_mjx = mjx.kinematics(mjx_model, mjx.make_data(mjx_model).replace(qpos=jnp.asarray(data.qpos, jnp.float32)))
        np.testing.assert_allclose(out.pos, by_mjx.xpos, atol=1e-5)
    assert np.abs(np.asarray(out.pos[1]) - [0.3, -0.2, 0.1]).max() < 1e-6  # the mocap body at its model pose
