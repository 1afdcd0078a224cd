"""Shipped robot Gaussians: ``<robot>.npz`` beside this file.

Fitted by ``benchmarks/fit_shipped.py`` with the project's own fitter; each
checkpoint records the robot, its asset source, the fit settings, where it
was fitted and its held-out PSNR (``vrrt_jax.render.checkpoint.read_meta``).
"""

from __future__ import annotations

import os

from vrrt_jax.render import checkpoint

MODEL_DIR = os.path.dirname(os.path.abspath(__file__))


class NoShippedModel(FileNotFoundError):
    """No shipped Gaussian model for a robot."""


def shipped_path(robot_name: str) -> str:
    path = os.path.join(MODEL_DIR, f"{robot_name}.npz")
    if not os.path.isfile(path):
        available = sorted(f[:-4] for f in os.listdir(MODEL_DIR) if f.endswith(".npz"))
        raise NoShippedModel(
            f"no shipped Gaussian model for {robot_name!r} (shipped: {', '.join(available) or 'none'}); "
            f"fit one with `vrrt fit --robot {robot_name} --out FILE` and pass --model FILE"
        )
    return path


def load_shipped(robot, with_meta: bool = False):
    """The shipped ``RobotGaussians`` of ``robot`` (and its metadata if asked)."""
    rg, meta = checkpoint.load(shipped_path(robot.name), robot)
    return (rg, meta) if with_meta else rg


def load_model(robot, path: str | None = None):
    """The ``RobotGaussians`` of the checkpoint at ``path`` (checked to be ``robot``'s), or the shipped
    model if None."""
    return load_shipped(robot) if path is None else checkpoint.load(path, robot)[0]
