"""A folder of fitted primitives and structural pairs, so a new process skips refitting them.

``make_checker`` spends a few seconds per robot on the host (fitting the
primitives, then the structural-pair pass over 1,000 random configurations),
in every process. Both are pure functions of the robot's model, its start and
limits, the checker's arguments and this package's collision code; the file
name is a digest of all of them, so a changed asset or code version simply
misses. Nothing is stored unless a folder is set (``set_folder``): the
``vrrt`` command sets one beside its compilation cache
(``compile_cache.enable``), the Python API leaves it off.

Files are JSON (floats round-trip exactly); one that cannot be read is
ignored and refitted.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile

import mujoco
import numpy as np

from vrrt_jax.collision.fitting import Capsule, PlaneSet, Primitives, Sphere

_FOLDER: str | None = None
_CODE = ("checker.py", "distances.py", "fitting.py", "geometry.py", "pairs.py", "queries.py", "spec.py", "stored_fit.py")
SCHEMA = 1


def set_folder(folder: str | None) -> None:
    """Store and look up fits in ``folder`` (created on the first store); None turns it off."""
    global _FOLDER
    _FOLDER = folder


def folder() -> str | None:
    return _FOLDER


@functools.cache
def _code_digest() -> str:
    """Digest of the collision code a fit depends on (read once per process)."""
    h = hashlib.sha256()
    here = os.path.dirname(__file__)
    for name in _CODE:
        with open(os.path.join(here, name), "rb") as f:
            h.update(f.read())
    return h.hexdigest()


def fit_key(robot, arguments: dict) -> str:
    """Digest of everything a fit and its structural pairs depend on."""
    model = np.zeros(mujoco.mj_sizeModel(robot.model), np.uint8)
    mujoco.mj_saveModel(robot.model, None, model)
    h = hashlib.sha256()
    h.update(_code_digest().encode())
    h.update(mujoco.__version__.encode())
    h.update(model.tobytes())
    for a in (robot.q_start, robot.lower, robot.upper):
        h.update(np.asarray(a, np.float64).tobytes())
    h.update(json.dumps({"schema": SCHEMA, "robot": robot.name, "joints": list(robot.joint_names), **arguments},
                        sort_keys=True, default=repr).encode())
    return h.hexdigest()[:24]


def primitives_to_json(prims: Primitives) -> dict:
    return dataclasses.asdict(prims)


def primitives_from_json(d: dict) -> Primitives:
    vec = lambda v: tuple(float(x) for x in v)  # noqa: E731
    return Primitives(
        robot=d["robot"], padding=float(d["padding"]), self_padding=float(d["self_padding"]),
        capsules=tuple(Capsule(int(c["body"]), vec(c["p0"]), vec(c["p1"]), float(c["radius"])) for c in d["capsules"]),
        spheres=tuple(Sphere(int(s["body"]), vec(s["center"]), float(s["radius"])) for s in d["spheres"]),
        planes=tuple(PlaneSet(int(p["body"]), int(p["geom"]), tuple(vec(n) for n in p["normals"]), vec(p["offsets"]))
                     for p in d["planes"]),
        geom_hulls=tuple((int(b), int(g), tuple(vec(v) for v in verts)) for b, g, verts in d["geom_hulls"]),
        body_names=tuple(d["body_names"]), static_bodies=tuple(int(b) for b in d["static_bodies"]),
        moving_bodies=tuple(int(b) for b in d["moving_bodies"]),
    )


def load(key: str):
    """(primitives, structural pairs) stored under ``key``, or None."""
    if _FOLDER is None:
        return None
    try:
        with open(os.path.join(_FOLDER, f"{key}.json")) as f:
            d = json.load(f)
        structural = [(int(b1), int(b2), str(reason), float(frac)) for b1, b2, reason, frac in d["structural"]]
        return primitives_from_json(d["primitives"]), structural
    except (OSError, ValueError, KeyError, TypeError):
        return None


def store(key: str, prims: Primitives, structural) -> None:
    """Write atomically (a reader never sees half a file); a folder that cannot be written is skipped."""
    if _FOLDER is None:
        return
    try:
        os.makedirs(_FOLDER, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=_FOLDER, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            json.dump({"schema": SCHEMA, "primitives": primitives_to_json(prims),
                       "structural": [list(s) for s in structural]}, f)
        os.replace(tmp, os.path.join(_FOLDER, f"{key}.json"))
    except OSError:
        pass
