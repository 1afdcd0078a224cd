"""The per-result metrics, one place: the success rule (paper Sec. 4) and PSNR.

Success: a collision-free path whose final configuration is within
``SUCCESS_JOINT_ERROR`` = 0.05 rad mean absolute joint error of the true goal
(pose-reconstruction tasks have no obstacles: the path counts as free).
``api.Planner`` and the benchmark (``bench.runner``, ``bench.anytime``) use
it; ``bench.metrics`` aggregates records over tasks as the paper's tables do.

PSNR (dB) of images in [0, 1], capped at ``PSNR_CAP`` for identical images so
that means stay finite: ``psnr`` / ``psnr_from_mse`` on the host (float64, the
benchmark's records and the Gaussian fit's held-out evaluation) and
``traced_psnr_from_mse`` inside jitted code (the fit's training metrics).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

SUCCESS_JOINT_ERROR = 0.05  # rad (paper Sec. 4)
PSNR_CAP = 100.0  # dB for identical images (finite, so means stay finite)
_MSE_FLOOR = 10 ** (-PSNR_CAP / 10)  # the MSE of PSNR_CAP for images in [0, 1]


def mean_joint_error(final_q, q_goal) -> float:
    """Mean absolute joint error (rad)."""
    return float(np.mean(np.abs(np.asarray(final_q, np.float64) - np.asarray(q_goal, np.float64))))


def look_alike_joint_errors(final_q, q_goal, periods) -> np.ndarray:
    """[..., d] absolute joint errors (rad), each folded by its joint's look-alike turn ``periods`` [d]
    (``Robot.look_alike_periods``; 0: not folded): a joint off by a whole number of turns is not off."""
    err = np.abs(np.asarray(final_q, np.float64) - np.asarray(q_goal, np.float64))
    periods = np.broadcast_to(np.asarray(periods, np.float64), err.shape)
    safe = np.where(periods > 0, periods, 1.0)
    folded = np.mod(err, safe)
    return np.where(periods > 0, np.minimum(folded, safe - folded), err)


def is_success(path_free: bool, joint_error: float, threshold: float = SUCCESS_JOINT_ERROR) -> bool:
    """The paper's success: the path is collision-free and the mean joint error below ``threshold``."""
    return bool(path_free) and bool(joint_error < threshold)


def psnr(image, reference, max_value: float = 1.0) -> float:
    """PSNR (dB) of ``image`` vs ``reference`` (same shape, values in [0, max_value])."""
    a = np.asarray(image, np.float64)
    b = np.asarray(reference, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"psnr: shapes differ, {a.shape} vs {b.shape}")
    mse = float(np.mean(np.square(a - b)))
    return psnr_from_mse(mse, max_value)


def psnr_from_mse(mse: float, max_value: float = 1.0) -> float:
    """PSNR (dB) of a mean squared error (host, float64); NaN for a non-finite one."""
    if not np.isfinite(mse):
        return float("nan")
    if mse <= max_value**2 * 10 ** (-PSNR_CAP / 10):
        return PSNR_CAP
    return float(10.0 * math.log10(max_value**2 / mse))


def traced_psnr_from_mse(mse: jax.Array) -> jax.Array:
    """PSNR (dB) of a traced mean squared error of images in [0, 1], capped at ``PSNR_CAP``."""
    return -10.0 * jnp.log10(jnp.maximum(mse, _MSE_FLOOR))
