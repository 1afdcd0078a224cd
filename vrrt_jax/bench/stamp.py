"""Stamp benchmark results with where and how they were produced."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import subprocess

import jax

from vrrt_jax.io import write_text_atomic


def git_commit() -> str:
    """HEAD of this checkout (``+dirty`` with uncommitted changes), or ``$VRRT_COMMIT``
    when set (a copy of the working tree sent to another machine may carry a stale
    repository, or none)."""
    if os.environ.get("VRRT_COMMIT"):
        return os.environ["VRRT_COMMIT"]
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        commit = out.stdout.strip()
        if not commit:  # no repository here (e.g. a copy of the working tree on a GPU machine)
            return os.environ.get("VRRT_COMMIT", "unknown")
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True, timeout=10)
        return commit + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return os.environ.get("VRRT_COMMIT", "unknown")


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def device_info() -> dict:
    dev = jax.devices()[0]
    info = {"platform": dev.platform, "device_kind": dev.device_kind, "n_devices": jax.device_count()}
    if dev.platform == "cpu":
        info["cpu"] = _cpu_model() or platform.processor() or platform.machine()
        info["cores"] = os.cpu_count()
        if hasattr(os, "sched_getaffinity"):  # the cores this process may run on (taskset, containers)
            info["usable_cores"] = len(os.sched_getaffinity(0))
    return info


def _cpu_model() -> str | None:
    """The CPU's model name from ``/proc/cpuinfo`` (Linux), else None."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def device_name(info: dict | None = None) -> str:
    """A short file-name-safe device name: 'cpu', 'nvidia-h100-80gb-hbm3', ...; of ``info`` (a results
    file's ``device`` stamp) if given, else of this process's first device."""
    info = device_info() if info is None else info
    if info["platform"] == "cpu":
        return "cpu"
    return "".join(c if c.isalnum() else "-" for c in info["device_kind"].lower()).strip("-")


def stamp(settings: dict | None = None) -> dict:
    """Metadata for a results file: device, versions, commit, time, settings."""
    return {
        "device": device_info(),
        "versions": {
            d: _version(d) for d in ("vrrt-jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy")
        },
        "python": platform.python_version(),
        "commit": git_commit(),
        "timestamp": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "settings": settings or {},
    }


def write_results(path_stem: str, payload: dict, markdown: str) -> tuple[str, str]:
    """Write ``<stem>.json`` and ``<stem>.md`` atomically; return both paths."""
    os.makedirs(os.path.dirname(os.path.abspath(path_stem)), exist_ok=True)
    json_path, md_path = path_stem + ".json", path_stem + ".md"
    write_text_atomic(json_path, json.dumps(payload, indent=2) + "\n")
    write_text_atomic(md_path, markdown)
    return json_path, md_path


def markdown_table(header: list[str], rows: list[list]) -> str:
    line = lambda cells: "| " + " | ".join(str(c) for c in cells) + " |"  # noqa: E731
    return "\n".join([line(header), line(["---"] * len(header)), *(line(r) for r in rows)]) + "\n"


def markdown_stamp(meta: dict) -> str:
    dev = meta["device"]
    v = meta["versions"]
    host = ""
    if dev.get("platform") == "cpu" and dev.get("cpu"):
        cores = dev.get("usable_cores") or dev.get("cores")
        host = f", {dev['cpu']}" + (f", {cores} cores" if cores else "")
    return (
        f"Device: {dev.get('device_kind')} ({dev.get('platform')}{host}); jax {v.get('jax')}, mujoco {v.get('mujoco')}, "
        f"mujoco-mjx {v.get('mujoco-mjx')}; commit {meta['commit']}; {meta['timestamp']}.\n"
    )
