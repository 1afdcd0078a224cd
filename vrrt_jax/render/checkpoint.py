"""Versioned ``.npz`` checkpoints of fitted robot Gaussians.

A checkpoint is a NumPy ``.npz`` (no pickles) holding the ``RobotGaussians``
arrays plus one ``meta`` entry, a JSON string with:

* ``format`` (``FORMAT``) and ``version`` (``VERSION``),
* ``robot`` (name), ``robot_source`` (``robot.source``: asset package and
  version), ``nbody`` (bodies of the model the ids refer to),
* ``sh_degree``, ``view_dir``, ``antialiased`` (how the model is drawn),
  ``n_gaussians``,
* ``vrrt_jax_version``, and whatever the caller passes in ``meta`` (fit
  settings, held-out PSNR, ...).

Files are written atomically (a temporary file in the same folder, then
``os.replace``), so a crash never leaves a truncated checkpoint behind.
``load`` raises ``CheckpointError`` (a ``ValueError``) with a clear message
for: a file that is not a checkpoint or is corrupt, another format version, a
checkpoint of another robot than the one asked for, missing keys, wrong
shapes, and NaN/Inf parameters.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import warnings
import zipfile
from typing import Any

import jax.numpy as jnp
import numpy as np

from vrrt_jax._version import __version__
from vrrt_jax.render.gaussians import PARAM_NAMES, VIEW_DIRS, RobotGaussians, num_sh_bases
from vrrt_jax.robots import Robot

FORMAT = "vrrt_jax.robot_gaussians"
VERSION = 1
ARRAY_KEYS = ("body",) + PARAM_NAMES
_META_KEY = "meta"


class CheckpointError(ValueError):
    """A file is not a usable robot-Gaussians checkpoint."""


def _jsonable(x: Any) -> Any:
    """Best-effort conversion of fit settings and metrics to JSON types."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.ndarray, jnp.ndarray)):
        return np.asarray(x).tolist()
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if hasattr(x, "__dataclass_fields__"):
        return _jsonable(dataclasses.asdict(x))
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return repr(x)


def save(path: str | os.PathLike, rg: RobotGaussians, meta: dict | None = None, *, robot: Robot | None = None) -> str:
    """Write ``rg`` (and ``meta``) to ``path`` atomically; returns the path.

    Args:
      path: destination; ``.npz`` is the conventional suffix (not added).
      rg: the Gaussians (must be finite).
      meta: extra JSON-able metadata (fit config, held-out PSNR, ...). A
        ``robot_source`` entry is filled from ``robot.source`` if ``robot``
        is given and ``meta`` has none.
      robot: the robot (for its asset source and body count).
    """
    path = os.fspath(path)
    arrays = {k: np.asarray(getattr(rg, k)) for k in ARRAY_KEYS}
    for k in PARAM_NAMES:
        if not np.all(np.isfinite(arrays[k])):
            raise CheckpointError(f"refusing to save: {k} contains NaN or Inf")
    if robot is not None and robot.name != rg.robot_name:
        raise CheckpointError(f"the Gaussians are for {rg.robot_name!r}, not {robot.name!r}")
    info = dict(_jsonable(meta or {}))
    info.update(
        format=FORMAT,
        version=VERSION,
        robot=rg.robot_name,
        sh_degree=int(rg.sh_degree),
        view_dir=rg.view_dir,
        antialiased=bool(rg.antialiased),
        n_gaussians=int(rg.num_gaussians),
        vrrt_jax_version=__version__,
    )
    if robot is not None:
        info.setdefault("robot_source", robot.source)
        info["nbody"] = int(robot.model.nbody)
    info.setdefault("robot_source", None)
    arrays[_META_KEY] = np.asarray(json.dumps(info, sort_keys=True))
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_meta(path: str | os.PathLike) -> dict:
    """The metadata of a checkpoint (validated format and version)."""
    return _open(path)[1]


def _open(path) -> tuple[dict, dict]:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if _META_KEY not in files:
                raise CheckpointError(f"{path}: not a {FORMAT} checkpoint (no metadata entry)")
            meta = json.loads(str(z[_META_KEY][()]))
            arrays = {k: z[k] for k in files if k != _META_KEY}
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint or corrupt ({type(e).__name__}: {e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint (format {got!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {meta.get('version')!r}, but this vrrt_jax reads version {VERSION}; "
            "refit or convert it"
        )
    return arrays, meta


def load(path: str | os.PathLike, robot: Robot | str | None = None) -> tuple[RobotGaussians, dict]:
    """Read a checkpoint written by ``save``.

    Args:
      path: the ``.npz`` file.
      robot: if given (a ``Robot`` or a name), the checkpoint must be for this
        robot; with a ``Robot``, body ids are checked against its model and a
        different asset source only warns.

    Returns:
      (``RobotGaussians`` with float32 / int32 arrays, metadata dict).
    """
    if robot is not None and not isinstance(robot, (str, Robot)):
        raise CheckpointError(f"robot: expected a Robot or a robot name, got {type(robot).__name__}")
    arrays, meta = _open(path)
    missing = [k for k in ARRAY_KEYS if k not in arrays]
    for k in ("robot", "sh_degree", "view_dir"):
        if k not in meta:
            missing.append(f"meta.{k}")
    if missing:
        raise CheckpointError(f"{path}: checkpoint is missing {', '.join(missing)}")
    name = robot if isinstance(robot, str) else (robot.name if robot is not None else None)
    if name is not None and meta["robot"] != name:
        raise CheckpointError(f"{path}: checkpoint is for robot {meta['robot']!r}, not {name!r}")
    sh_degree = meta["sh_degree"]
    try:
        k = num_sh_bases(int(sh_degree))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad sh_degree {sh_degree!r}") from e
    if meta["view_dir"] not in VIEW_DIRS:
        raise CheckpointError(f"{path}: bad view_dir {meta['view_dir']!r}")
    n = arrays["means"].shape[0] if arrays["means"].ndim else -1
    shapes = dict(body=(n,), means=(n, 3), quats=(n, 4), log_scales=(n, 3), opacity_logits=(n,), sh=(n, k, 3))
    for key, shape in shapes.items():
        if arrays[key].shape != shape:
            raise CheckpointError(f"{path}: {key} has shape {arrays[key].shape}, expected {shape}")
    for key in PARAM_NAMES:
        if not np.issubdtype(arrays[key].dtype, np.floating):
            raise CheckpointError(f"{path}: {key} has dtype {arrays[key].dtype}, expected floating point")
        if not np.all(np.isfinite(arrays[key])):
            raise CheckpointError(f"{path}: {key} contains NaN or Inf")
    if not np.issubdtype(arrays["body"].dtype, np.integer):
        raise CheckpointError(f"{path}: body has dtype {arrays['body'].dtype}, expected integers")
    body = arrays["body"]
    if isinstance(robot, Robot):
        nbody = int(robot.model.nbody)
        if body.size and (body.min() < 0 or body.max() >= nbody):
            raise CheckpointError(f"{path}: body ids outside [0, {nbody}) of {robot.name}")
        src = meta.get("robot_source")
        if src is not None and src != robot.source:
            warnings.warn(
                f"{path}: fitted on assets {src!r}, loading for {robot.source!r}; the meshes may differ",
                stacklevel=2,
            )
    elif body.size and body.min() < 0:
        raise CheckpointError(f"{path}: negative body ids")
    rg = RobotGaussians(
        body=jnp.asarray(body, jnp.int32),
        means=jnp.asarray(arrays["means"], jnp.float32),
        quats=jnp.asarray(arrays["quats"], jnp.float32),
        log_scales=jnp.asarray(arrays["log_scales"], jnp.float32),
        opacity_logits=jnp.asarray(arrays["opacity_logits"], jnp.float32),
        sh=jnp.asarray(arrays["sh"], jnp.float32),
        robot_name=str(meta["robot"]),
        sh_degree=int(sh_degree),
        view_dir=str(meta["view_dir"]),
        antialiased=bool(meta.get("antialiased", False)),
    )
    return rg, meta
