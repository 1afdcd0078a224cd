"""The persistent compilation cache of the ``vrrt`` command.

A planner compiles for minutes on a small CPU and the programs do not change
between runs of one version, so the command line keeps JAX's persistent
compilation cache on by default: a second ``vrrt demo`` starts warm. Where:

1. ``vrrt --compile-cache DIR`` (or ``off``), else
2. ``$VRRT_COMPILE_CACHE`` (a folder, or ``off``), else
3. ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX reads it itself), else
4. ``$XDG_CACHE_HOME/vrrt_jax/jax`` (``~/.cache/vrrt_jax/jax``).

The commands that plan (``vrrt plan``, ``vrrt demo``) keep the planner's
programs in the ``programs`` subfolder instead (``program_store``: found
again without tracing, about 16 s of a warm Panda demo on a 2-core CPU) and
leave JAX's cache off, since an executable JAX loaded from its cache cannot
be stored again; with ``$JAX_COMPILATION_CACHE_DIR`` set, JAX's cache is on
from the start and they use it instead.

The Python API never turns either on by itself (importing ``vrrt_jax`` has
no such side effect): call ``enable``, ``program_store.enable`` or set JAX's
own option. ``enable`` also keeps the collision checkers' fits in a
subfolder (``collision.stored_fit``).
"""

from __future__ import annotations

import os

import jax

from vrrt_jax import program_store
from vrrt_jax.collision import stored_fit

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


def enable(path: str | None, *, planner_programs: bool = False) -> str | None:
    """Point JAX's persistent compilation cache at ``path`` (None: leave it off). Returns the folder
    used, or None if it is off or cannot be created (then compiling simply is not cached).

    planner_programs: keep ``Planner``'s programs in ``path/programs`` (``program_store``) and leave
      JAX's cache off, unless JAX's cache is on already (``$JAX_COMPILATION_CACHE_DIR``).
    """
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    stored_fit.set_folder(os.path.join(path, "vrrt_checker"))
    if planner_programs and program_store.enable(os.path.join(path, "programs")) is not None:
        return path
    jax.config.update("jax_compilation_cache_dir", path)
    # Cache every program that took a second or more to compile (JAX's default), of any size, unless
    # $JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS says otherwise (JAX's own variable for it).
    if not os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"):
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
