"""Validity of configurations for the planner: joint limits plus collision.

``SceneValidity`` bundles a ``CollisionChecker`` with one scene's boxes (as
traced arrays), so ``jax.vmap`` over problems batches scenes too.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from vrrt_jax import collision
from vrrt_jax.scene import Scene


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SceneValidity:
    """checker: ``collision.CollisionChecker``; boxes: (pos [n,3], half [n,3], quat [n,4]);
    lower, upper: [d] limits; clearance: [] metres required between robot and anything."""

    checker: Any
    boxes: tuple
    lower: jax.Array
    upper: jax.Array
    clearance: jax.Array

    def node_free(self, q: jax.Array) -> jax.Array:
        in_limits = jnp.all((q >= self.lower - 1e-6) & (q <= self.upper + 1e-6))
        return in_limits & collision.is_free(self.checker, q, self.boxes, self.clearance)

    def signed_distance(self, q: jax.Array) -> jax.Array:
        return collision.signed_distance(self.checker, q, self.boxes)


def scene_validity(checker, scene, robot, clearance: float = 0.0) -> SceneValidity:
    """Validity for ``scene`` (a ``Scene`` or None for no obstacles)."""
    scene = Scene(robot.name) if scene is None else scene
    boxes = tuple(jnp.asarray(a, jnp.float32) for a in scene.arrays(checker.n_slots))
    return SceneValidity(
        checker=checker,
        boxes=boxes,
        lower=jnp.asarray(robot.lower, jnp.float32),
        upper=jnp.asarray(robot.upper, jnp.float32),
        clearance=jnp.asarray(clearance, jnp.float32),
    )


@jax.jit
def node_is_free(validity: SceneValidity, q: jax.Array) -> jax.Array:
    """``validity.node_free(q)``, jitted: run eagerly the collision check is hundreds of
    dispatches. One program per checker (the scene's boxes are traced), shared by
    the scene generator's acceptance test and ``Planner``'s start check."""
    return validity.node_free(q)


def start_free_test(checker, robot):
    """``accept`` for ``scene.generate_scene``: the start pose is free in the checker."""
    q0 = jnp.asarray(robot.q_start, jnp.float32)

    def accept(scene) -> bool:
        return bool(node_is_free(scene_validity(checker, scene, robot), q0))

    return accept
