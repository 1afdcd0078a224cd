"""The persistent compilation cache of the ``vrrt`` command.

A planner compiles for minutes on a small CPU and the programs do not change
between runs of one version, so the command line keeps JAX's persistent
compilation cache on by default: a second ``vrrt demo`` starts warm. Where:

1. ``vrrt --compile-cache DIR`` (or ``off``), else
2. ``$VRRT_COMPILE_CACHE`` (a folder, or ``off``), else
3. ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX reads it itself), else
4. ``$XDG_CACHE_HOME/vrrt_jax/jax`` (``~/.cache/vrrt_jax/jax``).

The Python API never turns it on by itself (importing ``vrrt_jax`` has no
such side effect): call ``enable`` or set JAX's own option. ``enable`` also
keeps the collision checkers' fits in a subfolder (``collision.stored_fit``).
"""

from __future__ import annotations

import os

import jax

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
    # The collision checkers' fitted primitives and structural pairs beside it (seconds per robot on the host).
    stored_fit.set_folder(os.path.join(path, "vrrt_checker"))
    return path
