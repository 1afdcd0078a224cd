"""Compiled planner programs kept on disk and found again without tracing.

JAX's persistent compilation cache is keyed by the lowered program, so even
a warm start traces and lowers every program first: about 16 of the 62 s of
a warm Panda ``vrrt demo`` on a 2-core CPU (``benchmarks/BENCHMARKS.md``,
section 11). This store keys a ``Planner`` program by what fixes it before
tracing:

* its name and static arguments (``PlannerConfig``, ``RefineConfig``);
* its arguments' tree structure with every node's static metadata (robot
  kinematics tables, collision pairs, MuJoCo models by their bytes), and each
  leaf's shape, dtype, weak type and placement;
* the source of this package, the JAX and jaxlib versions, the JAX options
  that change tracing, ``XLA_FLAGS``, the backend, its devices and the CPU;

and loads the executable (``jax.experimental.serialize_executable``) in a
second or two. An argument that cannot be described exactly (an object of a
kind ``fingerprint`` does not know) bypasses the store: nothing is ever
loaded under a key that might mean another program.

Only executables compiled in this process are stored: one that JAX loaded
from its own persistent cache serializes without its kernels and fails when
run ("Function ... not found" on XLA:CPU). So ``enable`` refuses while
JAX's persistent cache is on, and the ``vrrt`` command uses one or the
other (``compile_cache``). The folder holds at most ``MAX_BYTES`` (2 GiB) of
programs, the least recently used removed first (``prune``).
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import os
import pickle
import platform
import sys
import tempfile
import threading
import types
from typing import Any

import jax
import numpy as np

FORMAT = 1
MAX_BYTES = 2 << 30  # the store's size bound: the least recently used programs go first
_folder: str | None = None
_lock = threading.Lock()
_source_digest: str | None = None


class Unfingerprintable(TypeError):
    """An object whose content ``fingerprint`` cannot describe exactly."""


# ------------------------------------------------------------------ on / off
def enable(folder: str | None) -> str | None:
    """Keep programs in ``folder`` (None: off). Returns the folder, or None when the store stays off:
    no folder, one that cannot be written, or JAX's persistent cache on in this process."""
    global _folder
    if folder is None or jax.config.jax_compilation_cache_dir:
        _folder = None
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        _folder = None
        return None
    _folder = folder if os.access(folder, os.W_OK) else None
    return _folder


def disable() -> None:
    global _folder
    _folder = None


def folder() -> str | None:
    """The store's folder, or None while it is off."""
    return _folder


# ------------------------------------------------------------------ keys
def _update(h, obj: Any) -> None:
    """Feed ``obj``'s exact content to the hash ``h``; raises ``Unfingerprintable``."""
    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, enum.Enum):
        h.update(f"enum:{type(obj).__module__}.{type(obj).__qualname__}.{obj.name};".encode())
    elif isinstance(obj, (np.ndarray, np.generic)):
        a = np.asarray(obj)
        if a.dtype == object:
            raise Unfingerprintable("a numpy array of Python objects")
        h.update(f"ndarray:{a.dtype.str}:{a.shape};".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    elif isinstance(obj, (tuple, list)):
        h.update(f"{type(obj).__module__}.{type(obj).__qualname__}[{len(obj)}](".encode())
        for x in obj:
            _update(h, x)
        h.update(b")")
    elif isinstance(obj, (dict, types.MappingProxyType)):
        h.update(f"dict[{len(obj)}](".encode())
        for k in sorted(obj, key=repr):
            _update(h, k)
            _update(h, obj[k])
        h.update(b")")
    elif isinstance(obj, (frozenset, set)):
        h.update(f"set[{len(obj)}](".encode())
        for x in sorted(obj, key=repr):
            _update(h, x)
        h.update(b")")
    elif isinstance(obj, type):
        h.update(f"type:{obj.__module__}.{obj.__qualname__};".encode())
    elif isinstance(obj, jax.tree_util.PyTreeDef):
        _update_treedef(h, obj)
    elif dataclasses.is_dataclass(obj):
        h.update(f"dataclass:{type(obj).__module__}.{type(obj).__qualname__}(".encode())
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _update(h, getattr(obj, f.name))
        h.update(b")")
    elif type(obj).__name__ == "MjModel" and type(obj).__module__.startswith("mujoco"):
        import mujoco

        buf = np.zeros(mujoco.mj_sizeModel(obj), np.uint8)
        mujoco.mj_saveModel(obj, None, buf)
        h.update(b"MjModel:")
        h.update(hashlib.sha256(buf.tobytes()).digest())
    elif type(obj).__name__ == "_NumPyArrayHashWrapper":  # MJX's static numpy fields
        _update(h, obj.array)
    else:
        raise Unfingerprintable(f"{type(obj).__module__}.{type(obj).__qualname__}")


def _update_treedef(h, treedef) -> None:
    data = treedef.node_data()
    children = treedef.children()
    if data is None:
        h.update(f"leaf-or-none:{treedef.num_leaves};".encode())
        return
    node_type, aux = data
    h.update(f"node:{node_type.__module__}.{node_type.__qualname__}[{len(children)}](".encode())
    _update(h, aux)
    for child in children:
        _update_treedef(h, child)
    h.update(b")")


def _leaf(h, x) -> None:
    if isinstance(x, jax.ShapeDtypeStruct):
        shape, dtype, weak = x.shape, x.dtype, x.weak_type
    else:
        aval = jax.core.get_aval(x)
        shape, dtype, weak = aval.shape, aval.dtype, aval.weak_type
    sharding = getattr(x, "sharding", None)
    h.update(f"leaf:{tuple(shape)}:{dtype}:{weak}:{type(sharding).__name__}:".encode())
    if sharding is not None:
        h.update(repr(getattr(sharding, "_device_assignment", ())).encode())


def _source() -> str:
    """Digest of this package's Python source (any edit makes new keys), taken when this module is
    imported (with ``api``, before any program is traced): a file edited later, while the process runs,
    does not describe the code it runs."""
    global _source_digest
    if _source_digest is None:
        root = os.path.dirname(os.path.abspath(__file__))
        h = hashlib.sha256()
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames.sort()
            for name in sorted(filenames):
                if name.endswith(".py"):
                    path = os.path.join(dirpath, name)
                    h.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as f:
                        h.update(f.read())
        _source_digest = h.hexdigest()
    return _source_digest


def _environment(h) -> None:
    import jaxlib

    _update(h, (FORMAT, _source(), jax.__version__, jaxlib.__version__, sys.version, platform.machine()))
    for option in ("jax_enable_x64", "jax_default_matmul_precision", "jax_default_prng_impl",
                   "jax_threefry_partitionable", "jax_numpy_rank_promotion", "jax_dynamic_shapes"):
        _update(h, (option, str(getattr(jax.config, option, None))))
    _update(h, os.environ.get("XLA_FLAGS", ""))
    devices = jax.devices()
    _update(h, (jax.default_backend(), [(d.platform, d.device_kind, d.id) for d in devices]))
    if jax.default_backend() == "cpu":  # XLA:CPU compiles for this CPU's instruction set
        try:
            with open("/proc/cpuinfo") as f:
                flags = sorted({line for line in f if line.startswith(("flags", "model name"))})
        except OSError:
            flags = [platform.processor()]
        _update(h, flags)


def fingerprint(name: str, static: tuple, args: tuple) -> str:
    """The store's key for program ``name`` with ``static`` arguments on ``args``; raises
    ``Unfingerprintable`` when an argument's content cannot be described exactly."""
    h = hashlib.sha256()
    _environment(h)
    _update(h, name)
    _update(h, static)
    leaves, treedef = jax.tree.flatten(args)
    _update_treedef(h, treedef)
    for x in leaves:
        _leaf(h, x)
    return h.hexdigest()[:40]


def key(name: str, static: tuple, args: tuple) -> str | None:
    """``fingerprint``, or None while the store is off or the arguments cannot be described."""
    if _folder is None:
        return None
    try:
        return fingerprint(name, static, args)
    except Unfingerprintable:
        return None


# ------------------------------------------------------------------ load / save
def _path(k: str) -> str:
    return os.path.join(_folder, f"{k}.program")


def load(k: str | None, args: tuple):
    """The stored program under key ``k``, callable on arguments shaped like ``args``; None if
    absent or unreadable (an unreadable file is removed)."""
    if k is None or _folder is None:
        return None
    path = _path(k)
    if not os.path.exists(path):
        return None
    from jax.experimental import serialize_executable

    try:
        with open(path, "rb") as f:
            fmt, payload, out_tree = pickle.load(f)
        if fmt != FORMAT:
            raise ValueError(f"format {fmt}")
        # The stored input structure holds objects compared by identity (MJX's numpy wrappers); this
        # call's structure has the same content (it is part of the key).
        compiled = serialize_executable.deserialize_and_load(payload, jax.tree.structure((args, {})), out_tree)
        os.utime(path)  # recently used: kept longest (``prune``)
        return compiled
    except Exception:  # noqa: BLE001 - a stale or damaged file is a miss, not an error
        try:
            os.remove(path)
        except OSError:
            pass
        return None


def save(k: str | None, compiled) -> bool:
    """Store ``compiled`` (compiled in this process, not loaded from JAX's cache) under ``k``."""
    if k is None or _folder is None:
        return False
    from jax.experimental import serialize_executable

    try:
        payload, _, out_tree = serialize_executable.serialize(compiled)
        with _lock:
            fd, tmp = tempfile.mkstemp(dir=_folder, suffix=".tmp")
            try:
                with os.fdopen(fd, "wb") as f:
                    pickle.dump((FORMAT, payload, out_tree), f, protocol=pickle.HIGHEST_PROTOCOL)
                os.replace(tmp, _path(k))
            finally:
                if os.path.exists(tmp):  # a write that failed leaves no partial file behind
                    os.remove(tmp)
            prune(_folder, MAX_BYTES)
        return True
    except Exception:  # noqa: BLE001 - a program that cannot be stored is compiled again next time
        return False


def prune(folder: str, max_bytes: int) -> list[str]:
    """Remove the least recently used programs (by modification time, which ``load`` renews) until
    ``folder``'s programs take at most ``max_bytes``; returns the names removed. Each package version
    and edit of the source makes new keys, so without this the store would only grow."""
    entries = []
    for name in os.listdir(folder):
        if name.endswith(".program"):
            try:
                st = os.stat(os.path.join(folder, name))
            except OSError:
                continue
            entries.append((st.st_mtime, st.st_size, name))
    total = sum(size for _, size, _ in entries)
    removed = []
    for _, size, name in sorted(entries):
        if total <= max_bytes:
            break
        try:
            os.remove(os.path.join(folder, name))
        except OSError:
            continue
        total -= size
        removed.append(name)
    return removed


_source()
