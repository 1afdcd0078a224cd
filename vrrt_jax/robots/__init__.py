"""Named robots and any MJCF file as planning robots."""

from __future__ import annotations

import functools

from vrrt_jax.robots.builtin import fetch, panda, ur5e, ur5e_robotiq
from vrrt_jax.robots.mjcf import from_mjcf
from vrrt_jax.robots.robot import (
    COLLISION_GROUP,
    OBSTACLE_GROUP,
    VISUAL_GROUP,
    Robot,
    RobotError,
)

_REGISTRY = {"panda": panda, "ur5e": ur5e, "fetch": fetch, "ur5e_robotiq": ur5e_robotiq}
ROBOT_NAMES = tuple(_REGISTRY)


@functools.lru_cache(maxsize=None)
def get_robot(name: str) -> Robot:
    """The registered robot ``name`` (one of ``ROBOT_NAMES``), cached."""
    try:
        builder = _REGISTRY[name]
    except (KeyError, TypeError):
        raise RobotError(f"unknown robot {name!r}; known robots: {', '.join(ROBOT_NAMES)}") from None
    return builder()


__all__ = [
    "COLLISION_GROUP",
    "OBSTACLE_GROUP",
    "ROBOT_NAMES",
    "VISUAL_GROUP",
    "Robot",
    "RobotError",
    "fetch",
    "from_mjcf",
    "get_robot",
    "panda",
    "ur5e",
    "ur5e_robotiq",
]
