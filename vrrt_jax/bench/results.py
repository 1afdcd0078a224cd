"""The results of ``vrrt bench run``: the JSONL records file and the settings each record depends on.

A results file holds one JSON line per (task, method, seed) (``SCHEMA``;
``RECORD_FIELDS`` are the fields every line must have). ``ResultsFile`` reads
it, knows what is done (resume keys) and appends by rewriting the file
atomically, so an interrupted run loses at most one batch.

The settings hash covers everything that changes a (task, method, seed)'s
result: the method's resolved settings, the image size, the raster overrides,
the robot's Gaussian model (the SHA-256 of the checkpoint file loaded, shipped
or ``--model``: a moved or copied file is the same model, a refitted one is
not) and whether the MuJoCo check ran. Resuming into a file whose records of a
(method, robot) have another hash is refused, naming what differs when
``<out>.meta.json`` (every hash's resolved settings, and the run stamps) still
describes the old hash.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any, Mapping, Sequence

from vrrt_jax.bench.dataset import Task
from vrrt_jax.bench.methods import Method
from vrrt_jax.bench.spec import RunSpec
from vrrt_jax.io import check_writable, file_sha256, write_text_atomic
from vrrt_jax.models import NoShippedModel, shipped_path
from vrrt_jax.render.objective import planning_raster

SCHEMA = "vrrt-bench-run/1"
# Fields every record must have, with their types (resume keys and what the report reads).
RECORD_FIELDS = {"task_id": str, "robot": str, "kind": str, "bin": (int, float), "method": str, "seed": int,
                 "success": bool}


def read_results(path: str, name: str = "--out") -> list[dict]:
    """Records of a results file (empty if it does not exist); errors start with ``name``."""
    if not os.path.exists(path):
        return []
    try:
        with open(path) as f:
            lines = f.readlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{name}: cannot read {path!r} as a results file ({e.__class__.__name__})") from None
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{name}: {path!r} line {i} is not valid JSON ({e.msg})") from None
        if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
            raise ValueError(f"{name}: {path!r} line {i} is not a {SCHEMA} record")
        bad = [k for k, t in RECORD_FIELDS.items()
               if not isinstance(rec.get(k), t) or (t is not bool and isinstance(rec[k], bool))]
        if bad:
            raise ValueError(f"{name}: {path!r} line {i}: missing or malformed field(s) {', '.join(bad)}")
        out.append(rec)
    return out


def meta_path(out: str) -> str:
    return out[: -len(".jsonl")] + ".meta.json"


class ResultsFile:
    """The JSONL results file: existing records, resume keys, atomic appends."""

    def __init__(self, path: str, writer: bool = True):
        self.path = path
        self.writer = writer
        if writer:
            check_writable(path, name="--out")
        self.records = read_results(path)
        self._lines = [json.dumps(r) + "\n" for r in self.records]
        self.done = {(r["task_id"], r["method"], int(r["seed"])): r for r in self.records}
        self.hashes: dict[tuple[str, str], str] = {}  # (method, robot) -> settings hash of its records
        for r in self.records:
            self.hashes.setdefault((r["method"], r["robot"]), r.get("settings_hash"))

    def check_settings(self, name: str, robot: str, settings_hash: str, entry: Mapping[str, Any] | None = None) -> None:
        """Records of method ``name`` on ``robot`` (if any) have ``settings_hash``. ``entry``: the
        settings it stands for (``settings_entry``), to name what differs from the old hash's
        entry in ``<out>.meta.json``."""
        old = self.hashes.get((name, robot))
        if old is None or old == settings_hash:
            return
        changed = ""
        before = self._meta_methods().get(old)
        if entry is not None and isinstance(before, dict):
            diff = settings_diff(before, entry)
            if diff:
                changed = "; changed: " + "; ".join(diff)
        raise ValueError(
            f"--out: {self.path!r} already holds results of method {name!r} on {robot} with other settings "
            f"(hash {old}, now {settings_hash}{changed}); use another --out, or the same settings to resume"
        )

    def _meta_methods(self) -> dict:
        """The settings entries of ``<out>.meta.json`` by hash ({} if it is missing or unreadable:
        only used to explain a refusal; ``write_meta`` checks the file)."""
        try:
            with open(meta_path(self.path)) as f:
                meta = json.load(f)
        except (OSError, ValueError):
            return {}
        methods = meta.get("methods") if isinstance(meta, dict) else None
        return methods if isinstance(methods, dict) else {}

    def check_tasks(self, tasks: Sequence[Task]) -> None:
        """The records of these task ids are of these tasks (same goal distance), not of another dataset's."""
        by_id = {t.task_id: t for t in tasks}
        for r in self.records:
            t = by_id.get(r["task_id"])
            if t is not None and isinstance(r.get("distance"), (int, float)) and abs(r["distance"] - t.distance) > 1e-9:
                raise ValueError(f"--out: {self.path!r} holds results of another dataset's task {t.task_id} "
                                 f"(goal distance {r['distance']:.6f}, here {t.distance:.6f}); use another --out")

    def append(self, records: Sequence[dict]) -> None:
        for r in records:
            self.records.append(r)
            self.done[(r["task_id"], r["method"], int(r["seed"]))] = r
            self.hashes.setdefault((r["method"], r["robot"]), r.get("settings_hash"))
            self._lines.append(json.dumps(r) + "\n")
        if self.writer:
            write_text_atomic(self.path, "".join(self._lines))



def model_identity(robot: str, path: str | None) -> dict:
    """The Gaussian model a run of ``robot`` loads: ``path`` or the shipped checkpoint.

    Returns {"sha256": of the file's bytes (what results depend on), "path": absolute
    path (informative only), "shipped": whether it is the shipped model's file}.
    """
    shipped = path is None
    if shipped:
        try:
            path = shipped_path(robot)
        except NoShippedModel as e:
            raise ValueError(f"--model: {e}") from None
    try:
        digest = file_sha256(path)
    except OSError as e:
        raise ValueError(f"--model: cannot read checkpoint {path!r} ({e.strerror or e.__class__.__name__})") from None
    return {"sha256": digest, "path": os.path.abspath(path), "shipped": shipped}


def settings_payload(method: Method, spec: RunSpec, size: int, model_sha256: str) -> dict:
    """Everything a result of ``method`` depends on besides its task and seed (hashed by ``settings_hash``)."""
    return {"method": method.settings(), "size": size, "raster": dict(spec.raster),
            "raster_resolved": dataclasses.asdict(planning_raster(size, **spec.raster)), "model_sha256": model_sha256,
            "mujoco_check": bool(spec.mujoco_check)}


def settings_hash(method: Method, spec: RunSpec, size: int, model_sha256: str) -> str:
    payload = settings_payload(method, spec, size, model_sha256)
    return hashlib.sha1(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:12]


def settings_entry(method: Method, spec: RunSpec, robot: str, size: int, model: Mapping[str, Any]) -> dict:
    """The ``<out>.meta.json`` entry of one settings hash (what it stands for, readably)."""
    return {"method": method.name, "robot": robot, "image_size": size, "raster": dict(spec.raster),
            "model": dict(model), "mujoco_check": bool(spec.mujoco_check), "settings": method.settings()}


def _flat(d: Any, prefix: str = "") -> dict:
    if not isinstance(d, dict):
        return {prefix: d}
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _model_sha(model: Any) -> str | None:
    return model.get("sha256") if isinstance(model, dict) and isinstance(model.get("sha256"), str) else None


def _model_words(model: Any) -> str:
    if _model_sha(model) is None:
        return "unrecorded"
    where = "shipped" if model.get("shipped") else os.path.basename(str(model.get("path")))
    return f"{model['sha256'][:12]} ({where})"


def _check_words(on: Any) -> str:
    return ("on" if on else "off") if isinstance(on, bool) else "unrecorded"


def settings_diff(old: Mapping[str, Any], new: Mapping[str, Any], most: int = 4) -> list[str]:
    """What differs between two ``settings_entry`` s, one short phrase each (for one-line errors)."""
    out = []
    o_model, n_model = old.get("model"), new.get("model")
    if _model_sha(o_model) != _model_sha(n_model):
        out.append(f"{new.get('robot')} Gaussian model (--model) sha256 {_model_words(o_model)}, "
                   f"now {_model_words(n_model)}")
    if old.get("mujoco_check") != new.get("mujoco_check"):
        out.append(f"MuJoCo check (--no-mujoco-check) {_check_words(old.get('mujoco_check'))}, "
                   f"now {_check_words(new.get('mujoco_check'))}")
    if old.get("image_size") != new.get("image_size"):
        out.append(f"image size (--size) {old.get('image_size')}, now {new.get('image_size')}")
    if old.get("raster") != new.get("raster"):
        out.append(f"--raster {json.dumps(old.get('raster'))}, now {json.dumps(new.get('raster'))}")
    o_set, n_set = _flat(old.get("settings") or {}), _flat(new.get("settings") or {})
    for k in sorted(k for k in set(o_set) | set(n_set) if o_set.get(k, "unset") != n_set.get(k, "unset")):
        out.append(f"{k} {o_set.get(k, 'unset')}, now {n_set.get(k, 'unset')}")
    if len(out) > most:
        out = out[:most] + [f"{len(out) - most} more"]
    return out


def spec_json(spec: RunSpec) -> dict:
    """The run's spec as JSON (for the run stamps of ``<out>.meta.json``)."""
    d = dataclasses.asdict(spec)
    d["methods"] = [m.name for m in spec.methods]
    return json.loads(json.dumps(d, default=str))


def write_meta(spec: RunSpec, info: dict, sizes: dict, models: dict) -> None:
    """Add this run's stamp ``info`` and its settings hashes to ``<out>.meta.json`` (refused if the file is not one)."""
    path = meta_path(spec.out)
    meta = {"schema": SCHEMA, "methods": {}, "runs": []}
    if os.path.exists(path):
        try:
            with open(path) as f:
                meta = json.load(f)
        except (OSError, ValueError):
            raise ValueError(f"--out: {path!r} exists but is not readable JSON; move it away") from None
        if not (isinstance(meta, dict) and meta.get("schema") == SCHEMA and isinstance(meta.get("methods"), dict)
                and isinstance(meta.get("runs"), list)):
            raise ValueError(f"--out: {path!r} is not the {SCHEMA} settings file of a run; move it away")
    for m in spec.methods:
        for robot, size in sizes.items():
            entry = settings_entry(m, spec, robot, size, models[robot])
            meta["methods"][settings_hash(m, spec, size, models[robot]["sha256"])] = entry
    meta["runs"].append(info)
    write_text_atomic(path, json.dumps(meta, indent=2) + "\n")
