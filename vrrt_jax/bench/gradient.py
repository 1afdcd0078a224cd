"""Do the visual gradients work for planning? (issue: "gradients that work")

From a pose 0.1 rad away from a goal (per joint, random sign), plain Adam on
the image loss of the Gaussian model against the goal that *MuJoCo* rendered:
does it reach mean absolute joint error < 0.02 rad? Reported as a rate over
trials; the goal poses come from the held-out stream no fit draws from.

Two diagnostics say why a trial fails:

* ``model_prefers_wrong_pose``: the loss at the final pose is below the loss
  at the true goal, so no optimizer could do better with this model at this
  image size (the model's error exceeds the signal);
* ``joint_visibility``: how much MuJoCo's own image changes when one joint
  moves 0.1 rad. A joint whose visibility is orders of magnitude below the
  model's error at the goal cannot be recovered from the image at all (the
  UR5e's last joint turns a round flange).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.planning import descent
from vrrt_jax.render.fit import heldout_poses
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.render.objective import visual_goal
from vrrt_jax.robots import Robot

REACHED = 0.02  # rad, mean absolute joint error


@dataclasses.dataclass(frozen=True)
class GradientTrialSettings:
    """size: image size (square, default camera). offset: rad per joint.
    steps, learning_rate, beta1, beta2, eps: plain Adam on q (clipped to the limits)."""

    size: int = 96
    offset: float = 0.1
    steps: int = 150
    learning_rate: float = 0.005
    beta1: float = 0.9
    beta2: float = 0.99
    eps: float = 1e-8


def gradient_trials(robot: Robot, gaussians, n_trials: int, settings: GradientTrialSettings = GradientTrialSettings(),
                    *, seed: int = 0) -> dict:
    """Run ``n_trials`` descents; returns per-trial errors (rad) and the rate.

    Returns dict(initial_error [n], final_error [n], joint_error [n, d],
    final_loss [n], goal_loss [n], model_prefers_wrong_pose [n] bool,
    reached [n] bool, rate, settings) with absolute joint errors to the true
    goal and the image loss at the final pose and at the true goal.
    """
    kin = make_kinematics(robot)
    cam = robot.camera(settings.size)
    rng = np.random.default_rng(seed)
    goals_q = heldout_poses(robot, n_trials, seed=seed)
    with MujocoRenderer(robot, width=settings.size, height=settings.size) as r:
        goal_images = np.stack([r.render(q, cam, depth=False).rgb for q in goals_q])
    q0s = np.clip(goals_q + settings.offset * rng.choice([-1.0, 1.0], goals_q.shape), robot.lower, robot.upper)
    opt = descent.adam(settings.learning_rate, settings.beta1, settings.beta2, settings.eps)
    lower, upper = jnp.asarray(robot.lower, jnp.float32), jnp.asarray(robot.upper, jnp.float32)

    @jax.jit
    def descend(q0, q_goal, objective):  # objective: a VisualGoal pytree (one compile for all trials)
        run = descent.descend(objective.value_and_grad, opt, q0, lower, upper, settings.steps)
        return run.q, run.loss, objective.value(q_goal)  # the last iterate, not the best: plain Adam

    finals, final_loss, goal_loss = [], [], []
    for q0, q_goal, goal in zip(q0s, goals_q, goal_images):
        objective = visual_goal(gaussians, kin, cam, goal)  # the planner's rasterizer settings for this size
        q, lf, lg = descend(jnp.asarray(q0, jnp.float32), jnp.asarray(q_goal, jnp.float32), objective)
        finals.append(np.asarray(q))
        final_loss.append(float(lf))
        goal_loss.append(float(lg))
    joint_error = np.abs(np.stack(finals) - goals_q)
    final = joint_error.mean(axis=1)
    reached = final < REACHED
    final_loss, goal_loss = np.asarray(final_loss), np.asarray(goal_loss)
    return dict(initial_error=np.abs(q0s - goals_q).mean(axis=1), final_error=final, joint_error=joint_error,
                final_loss=final_loss, goal_loss=goal_loss, model_prefers_wrong_pose=final_loss < goal_loss,
                reached=reached, rate=float(reached.mean()), settings=dataclasses.asdict(settings))


def joint_visibility(robot: Robot, size: int, n_poses: int = 4, delta: float = 0.1, *, seed: int = 0,
                     poses=None) -> np.ndarray:
    """[d] mean squared change of MuJoCo's image (default camera, ``size``²,
    white background) when one joint moves ``delta`` rad, averaged over
    ``poses`` [n, d] (default: ``n_poses`` held-out poses): the signal an image
    loss has for each joint. Compare with a model's loss at the true goal (its
    error floor)."""
    cam = robot.camera(size)
    poses = heldout_poses(robot, n_poses, seed=seed) if poses is None else np.asarray(poses, np.float64)
    n_poses = len(poses)
    out = np.zeros(robot.dof)
    with MujocoRenderer(robot, width=size, height=size) as r:
        for q in poses:
            base = r.render(q, cam, depth=False).rgb
            for j in range(robot.dof):
                moved = q.copy()
                # Move away from the nearer limit so the step is always the full delta.
                moved[j] += delta if q[j] + delta <= robot.upper[j] else -delta
                out[j] += np.mean(np.square(r.render(moved, cam, depth=False).rgb - base))
    return out / n_poses
