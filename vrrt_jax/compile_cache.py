"""The persistent compilation cache of the ``vrrt`` command.

A planner compiles for minutes on a small CPU and the programs do not change
between runs of one version, so the command line keeps JAX's persistent
compilation cache on by default: a second ``vrrt demo`` starts warm. Where:

1. ``vrrt --compile-cache DIR`` (or ``off``), else
2. ``$VRRT_COMPILE_CACHE`` (a folder, or ``off``), else
3. ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX reads it itself), else
4. ``$XDG_CACHE_HOME/vrrt_jax/jax`` (``~/.cache/vrrt_jax/jax``).

The Python API never turns it on by itself (importing ``vrrt_jax`` has no
such side effect): call ``enable`` or set JAX's own option.

JAX's cache skips XLA's compilation but not the tracing and lowering before
it, which take a CPU longer than the compilation of a cached program: the
planner's four programs spend about 17 s there on each start. ``enable``
therefore also keeps whole executables (``executable``, in the folder's
``executables/``): a program whose key matches is loaded without being
traced. The key covers everything a program is built from: this package's
source, the versions of jax, jaxlib and MuJoCo, the backend and its devices,
the JAX options that change lowering, the static arguments and the argument
pytree's structure, shapes, dtypes and shardings.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import logging
import os
import pickle
import sys
from importlib import metadata

import jax
import mujoco
import numpy as np
from jax.experimental import serialize_executable

from vrrt_jax.io import write_atomic

log = logging.getLogger(__name__)

OFF = ("off", "none", "0", "false", "no")


def default_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "vrrt_jax", "jax")


def resolve(flag: str | None = None) -> str | None:
    """The cache folder the command uses (None: off)."""
    for value in (flag, os.environ.get("VRRT_COMPILE_CACHE")):
        if value is not None and value != "":
            return None if value.strip().lower() in OFF else os.path.abspath(os.path.expanduser(value))
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.path.abspath(os.environ["JAX_COMPILATION_CACHE_DIR"])
    return default_dir()


def enable(path: str | None) -> str | None:
    """Point JAX's persistent compilation cache at ``path`` (None: leave it off). Returns the folder
    used, or None if it is off or cannot be created (then compiling simply is not cached)."""
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    # Cache every program that took a second or more to compile (JAX's default), of any size.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    global _EXECUTABLES
    _EXECUTABLES = os.path.join(path, "executables")
    return path


# ---------------------------------------------------------------- executables

_EXECUTABLES: str | None = None  # folder of serialized executables (set by ``enable``)
_SOURCE_DIGEST: str | None = None


def executables_dir() -> str | None:
    """Where ``executable`` keeps programs (None: nowhere, every program is traced and compiled)."""
    return _EXECUTABLES


def source_digest() -> str:
    """SHA-256 over this package's Python source (file names and bytes): any code change is a new key."""
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        root = os.path.dirname(os.path.abspath(__file__))
        h = hashlib.sha256()
        for folder, dirs, files in sorted(os.walk(root)):
            dirs.sort()
            for name in sorted(f for f in files if f.endswith(".py")):
                full = os.path.join(folder, name)
                h.update(os.path.relpath(full, root).encode() + b"\0")
                with open(full, "rb") as f:
                    h.update(f.read() + b"\0")
        _SOURCE_DIGEST = h.hexdigest()
    return _SOURCE_DIGEST


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "-"


def _leaf_signature(leaf) -> str:
    aval = jax.typeof(leaf) if not isinstance(leaf, jax.ShapeDtypeStruct) else leaf
    sharding = getattr(leaf, "sharding", None)
    return f"{aval.shape}{aval.dtype}{sharding}"


class UnstableKey(ValueError):
    """A static value has no description that is the same in every process (its repr shows an address)."""


def stable_repr(x) -> str:
    """A description of a static value (pytree node data, static arguments) that is the same in every
    process: arrays and MuJoCo models by the digest of their bytes, containers and dataclasses field by
    field, nested pytree structures node by node. Raises ``UnstableKey`` for anything else whose
    ``repr`` shows an address."""
    if isinstance(x, (str, bytes, int, float, bool, complex, type(None))) or isinstance(x, enum.Enum):
        return repr(x)
    if isinstance(x, type):
        return f"{x.__module__}.{x.__qualname__}"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__}({','.join(map(stable_repr, x))})"
    if isinstance(x, dict):
        return "{" + ",".join(f"{stable_repr(k)}:{stable_repr(v)}" for k, v in sorted(x.items(), key=repr)) + "}"
    if isinstance(x, (np.ndarray, np.generic)):
        a = np.ascontiguousarray(x)
        return f"array{a.shape}{a.dtype}:{hashlib.sha256(a.tobytes()).hexdigest()}"
    if isinstance(x, jax.tree_util.PyTreeDef):
        data = x.node_data()
        children = ",".join(map(stable_repr, x.children()))
        return "*" if data is None else f"{stable_repr(data[0])}[{stable_repr(data[1])}]({children})"
    if isinstance(x, mujoco.MjModel):
        buffer = np.zeros(mujoco.mj_sizeModel(x), np.uint8)
        mujoco.mj_saveModel(x, None, buffer)
        return f"MjModel:{hashlib.sha256(buffer.tobytes()).hexdigest()}"
    if dataclasses.is_dataclass(x):
        fields = ",".join(f"{f.name}={stable_repr(getattr(x, f.name))}" for f in dataclasses.fields(x))
        return f"{stable_repr(type(x))}({fields})"
    slots = [n for c in type(x).__mro__ for n in getattr(c, "__slots__", ())]
    if slots:  # e.g. MJX's hashable wrapper of a static NumPy array
        return f"{stable_repr(type(x))}({','.join(stable_repr(getattr(x, n, None)) for n in slots)})"
    r = repr(x)
    if " at 0x" in r:
        raise UnstableKey(f"no stable description of {type(x).__qualname__}")
    return r


def program_key(name: str, static: tuple, args: tuple) -> str | None:
    """The key of the program ``name`` for these static arguments and (abstract or concrete) arguments;
    None when some static value has no stable description (``stable_repr``): such a program is not kept."""
    try:
        return _program_key(name, static, args)
    except UnstableKey as e:
        log.info("executable cache: %s is not kept (%s)", name, e)
        return None


def _program_key(name: str, static: tuple, args: tuple) -> str:
    leaves, treedef = jax.tree.flatten(args)
    devices = jax.devices()
    parts = [
        name, source_digest(), sys.version, *(f"{d}={_version(d)}" for d in ("jax", "jaxlib", "mujoco", "mujoco-mjx")),
        jax.default_backend(), str(devices[0].client.platform_version), ",".join(d.device_kind for d in devices),
        str(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision),
        str(jax.config.jax_default_prng_impl), os.environ.get("XLA_FLAGS", ""),
        stable_repr(static), stable_repr(treedef), *map(_leaf_signature, leaves),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _path(name: str, static: tuple, args: tuple) -> str | None:
    folder = executables_dir()
    key = None if folder is None else program_key(name, static, args)
    return None if key is None else os.path.join(folder, f"{name}-{key}.pkl")


def load_executable(name: str, static: tuple, args: tuple):
    """The kept ``jax.stages.Compiled`` of program ``name`` for these arguments, or None.

    Call it with ``args`` (the static ones left out). Anything wrong with the
    file (unreadable, written by another jax) counts as not kept.
    """
    path = _path(name, static, args)
    if path is None or not os.path.exists(path):
        return None
    try:
        with open(path, "rb") as f:
            payload, out_tree = pickle.load(f)
        # The arguments' structure is this call's: the key has vouched for it (a structure that holds
        # a MuJoCo model or MJX's static arrays is equal only to itself, so a kept one never would be).
        return serialize_executable.deserialize_and_load(payload, jax.tree.structure((args, {})), out_tree)
    except Exception as e:  # noqa: BLE001  (a stale or foreign file: compile instead)
        log.info("executable cache: cannot load %s (%s); compiling", path, e)
        return None


def compile_to_keep(lowered) -> tuple[object, bool]:
    """``lowered.compile()``, and whether ``keep_executable`` may keep the result.

    An executable that JAX loaded from its own persistent cache serializes
    without its code (jaxlib 0.7: the kept copy fails at run time with
    "Function ... not found"), so while executables are kept a program is
    compiled with JAX's cache off in this thread; the kept copy stands in for
    JAX's entry on the next start.
    """
    if executables_dir() is None:
        return lowered.compile(), False
    try:
        from jax._src.config import enable_compilation_cache
    except ImportError:  # another jax: keep nothing rather than something broken
        return lowered.compile(), False
    with enable_compilation_cache(False):
        return lowered.compile(), True


def keep_executable(name: str, static: tuple, args: tuple, compiled) -> bool:
    """Keep ``compiled`` for ``load_executable``; False when the cache is off or it cannot be kept
    (a program with host callbacks cannot)."""
    path = _path(name, static, args)
    if path is None:
        return False
    try:
        payload, _, out_tree = serialize_executable.serialize(compiled)
        blob = pickle.dumps((payload, out_tree))
        os.makedirs(os.path.dirname(path), exist_ok=True)

        def write(tmp):
            with open(tmp, "wb") as f:
                f.write(blob)

        write_atomic(path, write)
        return True
    except Exception as e:  # noqa: BLE001
        log.info("executable cache: cannot keep %s (%s)", name, e)
        return False
