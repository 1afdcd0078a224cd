"""The benchmark runner (``vrrt bench run``): plan dataset tasks, one JSON line each.

Tasks of one (robot, method) are planned in batches of ``problems_per_batch``
problems with ``jax.vmap`` over problems: the goal image, the scene's boxes,
the hint and the PRNG key are batched, the robot Gaussians, kinematics and
collision checker are shared. A batch is compiled once per (robot, planner
kind, static ``PlannerConfig``, image size, batch size, devices); methods that
differ only in traced ``PlannerParams`` (every r, eta, kappa, beta, hint
ablation) reuse the compilation. With several devices the batch is split over
them with ``jax.shard_map`` on a 1-D mesh along the problem axis (each device
runs its own ``while_loop`` over its share), across processes too when
``jax.distributed`` is initialised; results do not depend on the split (every
problem's key is derived from its task id and seed, and a vmapped while_loop
freezes each finished problem).

Timing: ``batch_seconds`` is the wall time of one batched planning call (after
compilation, measured separately as ``compile_seconds``); ``seconds``, the
per-task planning time, is ``batch_seconds / problems in the batch``, the
amortised cost (every problem of a batch waits for the slowest). Run with
``problems_per_batch=1`` for single-problem latencies.

Each record (one JSON line, see ``SCHEMA``) holds: task id, robot, kind, bin,
scene, method, seed, success, mean_joint_error, path_length, seconds, psnr
(robot Gaussians at the final configuration vs the goal image), psnr_mujoco
(MuJoCo render at the final configuration vs the goal image), stop_reason,
iterations, n_nodes, final_loss, path_free (the planner's checker, every
0.01 rad), path_free_mujoco (C MuJoCo on the original meshes, every 0.01 rad),
final_q, the method's overrides and the hash of its resolved settings (all
resolved settings in ``<out>.meta.json``, with the run stamps).

The settings hash covers everything that changes a (task, method, seed)'s
result: the method's resolved settings, the image size, the raster overrides,
the robot's Gaussian model (the SHA-256 of the checkpoint file loaded, shipped
or ``--model``: a moved or copied file is the same model, a refitted one is
not) and whether the MuJoCo check ran. Resuming into a file whose records of a
(method, robot) have another hash is refused, naming what differs when
``<out>.meta.json`` still describes the old hash.

Results are appended by rewriting the file atomically after every batch, so
an interrupted run loses at most one batch and a rerun skips every
(task, method, seed) already in the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import zlib
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.bench.dataset import MOTION, POSE, Task, load_tasks
from vrrt_jax.bench.methods import Method
from vrrt_jax.bench.metrics import SUCCESS_JOINT_ERROR, is_success, mean_joint_error, psnr, psnr_from_mse
from vrrt_jax.io import _check_writable, write_text_atomic

SCHEMA = "vrrt-bench-run/1"
# Fields every record must have, with their types (resume keys and what the report reads).
RECORD_FIELDS = {"task_id": str, "robot": str, "kind": str, "bin": (int, float), "method": str, "seed": int,
                 "success": bool}
PATH_RESOLUTION = 0.01  # rad between checked configurations of a result path


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What ``run`` plans and how.

    dataset: folder written by ``make_dataset``.
    out: results file (.jsonl); appended to, and read to skip finished tasks.
    methods: the ``Method`` s to run (``rrt_star_to`` ones after their source).
    kind: "motion" (scenes with boxes, Tab. 1) or "pose" (no obstacles, Tab. 2).
    robots, bins, scenes, task_ids: optional filters (scene = index k of
      ``scenes/scene_<k>.json``).
    per_bin: keep only the first N tasks of each (robot, bin) (by task id).
    seeds: planner seeds; each (task, method, seed) is one record.
    problems_per_batch: problems planned by one vmapped call.
    size: plan at this image size (goal images are resized); None: the dataset's.
    models: robot -> Gaussian checkpoint path (default: the shipped model);
      results are tied to the file's content (``model_identity``), not its path.
    raster: overrides of the planner's ``RasterConfig`` (``objective.planning_raster`` of the image size).
    devices: "1", "all" or a number of local devices to shard problems over.
    mujoco_check: also check paths with C MuJoCo on the meshes and compute
      the MuJoCo PSNR.
    time_limit: start no new batch after this many seconds (resume later).
    progress: show a tqdm bar.
    """

    dataset: str
    out: str
    methods: tuple[Method, ...]
    kind: str = MOTION
    robots: tuple[str, ...] | None = None
    bins: tuple[float, ...] | None = None
    scenes: tuple[int, ...] | None = None
    task_ids: tuple[str, ...] | None = None
    per_bin: int | None = None
    seeds: tuple[int, ...] = (0,)
    problems_per_batch: int = 8
    size: int | None = None
    models: Mapping[str, str] = dataclasses.field(default_factory=dict)
    raster: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    devices: str = "1"
    mujoco_check: bool = True
    time_limit: float | None = None
    progress: bool = True

    def check(self) -> None:
        if self.kind not in (MOTION, POSE):
            raise ValueError(f"--kind: expected {MOTION!r} or {POSE!r}, got {self.kind!r}")
        if self.problems_per_batch < 1:
            raise ValueError(f"--problems-per-batch must be at least 1, got {self.problems_per_batch}")
        if self.per_bin is not None and self.per_bin < 1:
            raise ValueError(f"--per-bin must be at least 1, got {self.per_bin}")
        if self.size is not None and not 8 <= self.size <= 4096:
            raise ValueError(f"--size must be in [8, 4096], got {self.size}")
        if not self.methods:
            raise ValueError("--methods: no method given")
        if not self.seeds:
            raise ValueError("--seeds: no seed given")
        if min(self.seeds) < 0 or len(set(self.seeds)) < len(self.seeds):
            raise ValueError(f"--seeds: expected distinct integers >= 0, got {','.join(map(str, self.seeds))}")
        if not str(self.out).endswith(".jsonl"):
            raise ValueError(f"--out: results files are .jsonl, got {self.out!r}")
        if self.time_limit is not None and not self.time_limit > 0:  # (NaN too)
            raise ValueError(f"--time-limit must be positive, got {self.time_limit}")
        names = [m.name for m in self.methods]
        for m in self.methods:
            m.planner_config()  # raises ValueError naming a bad static setting
            if m.kind == "rrt_star_to" and m.source in names and names.index(m.source) > names.index(m.name):
                raise ValueError(f"--methods: {m.name} needs {m.source}'s results; list {m.source} first")
        from vrrt_jax.render.objective import planning_raster

        try:
            planning_raster(self.size or 480, **self.raster)
        except (TypeError, ValueError) as e:
            raise ValueError(f"--raster: {e}") from None
        from vrrt_jax.render import checkpoint

        for robot, path in self.models.items():
            try:
                checkpoint.load(path, robot)
            except ValueError as e:
                raise ValueError(f"--model: {e}") from None


# ----------------------------------------------------------------- tasks


def scene_index(task: Task) -> int | None:
    if task.scene is None:
        return None
    stem = os.path.splitext(os.path.basename(task.scene))[0]
    try:
        return int(stem.rsplit("_", 1)[-1])
    except ValueError:
        return None


def select_tasks(spec: RunSpec) -> list[Task]:
    """The dataset's tasks that pass the spec's filters, sorted by robot, bin, id
    (their robots, goal images and scenes checked)."""
    tasks = load_tasks(spec.dataset)
    if spec.robots is not None:
        known = {t.robot for t in tasks}
        missing = [r for r in spec.robots if r not in known]
        if missing:
            raise ValueError(f"--robots: no tasks for {', '.join(missing)} in {spec.dataset!r} (has {', '.join(sorted(known))})")
        tasks = [t for t in tasks if t.robot in spec.robots]
    tasks = [t for t in tasks if t.kind == spec.kind]
    if spec.bins is not None:
        have = sorted({t.bin for t in tasks})
        missing = [b for b in spec.bins if not any(abs(h - b) < 1e-6 for h in have)]
        if missing:
            raise ValueError(f"--bins: no {spec.kind} tasks in bin(s) {', '.join(map(str, missing))} "
                             f"(the dataset's: {', '.join(map(str, have)) or 'none'})")
        tasks = [t for t in tasks if any(abs(t.bin - b) < 1e-6 for b in spec.bins)]
    if spec.scenes is not None:
        have = sorted({scene_index(t) for t in tasks} - {None})
        missing = [k for k in spec.scenes if k not in have]
        if missing:
            raise ValueError(f"--scenes: no {spec.kind} tasks in scene(s) {', '.join(map(str, missing))} "
                             f"(the dataset's: {', '.join(map(str, have)) or 'none'})")
        tasks = [t for t in tasks if scene_index(t) in spec.scenes]
    if spec.task_ids is not None:
        known = {t.task_id for t in tasks}
        missing = [i for i in spec.task_ids if i not in known]
        if missing:
            raise ValueError(f"--tasks: unknown or filtered-out task id(s) {', '.join(missing[:5])}")
        wanted = set(spec.task_ids)
        tasks = [t for t in tasks if t.task_id in wanted]
    tasks.sort(key=lambda t: (t.robot, t.bin, t.task_id))
    if spec.per_bin is not None:
        kept, count = [], {}
        for t in tasks:
            k = (t.robot, t.bin)
            if count.get(k, 0) < spec.per_bin:
                kept.append(t)
                count[k] = count.get(k, 0) + 1
        tasks = kept
    if not tasks:
        raise ValueError(f"no {spec.kind} tasks in {spec.dataset!r} match the filters (--robots/--bins/--scenes/--tasks)")
    check_task_files(spec.dataset, tasks)
    return tasks


def check_task_files(dataset: str, tasks: Sequence[Task]) -> None:
    """The tasks' robots, joint counts, goal images and scenes are usable (checked
    before anything is compiled or written)."""
    from vrrt_jax.robots import get_robot
    from vrrt_jax.scene import Scene

    scenes = {}
    for t in tasks:
        try:
            dof = get_robot(t.robot).dof
            if len(t.q_goal) != dof:
                raise ValueError(f"q_goal has {len(t.q_goal)} joints, {t.robot} has {dof}")
            for what, rel in (("goal image", t.image), ("scene", t.scene)):
                if rel is not None and not os.path.isfile(os.path.join(dataset, t.robot, rel)):
                    raise ValueError(f"{what} {os.path.join(t.robot, rel)!r} does not exist")
            if t.scene is not None and (t.robot, t.scene) not in scenes:
                scenes[t.robot, t.scene] = scene = Scene.load(os.path.join(dataset, t.robot, t.scene))
                if scene.robot != t.robot:
                    raise ValueError(f"scene {t.scene!r} is for {scene.robot!r}, not {t.robot!r}")
        except ValueError as e:
            raise ValueError(f"--dataset: task {t.task_id}: {e}") from None


def task_key(task_id: str, seed: int) -> np.ndarray:
    """[2] uint32 PRNG key data of one (task, seed): independent of batching and devices."""
    key = jax.random.fold_in(jax.random.key(seed), zlib.crc32(task_id.encode()) & 0x7FFFFFFF)
    return np.asarray(jax.random.key_data(key), np.uint32)


def hint_for(task: Task, seed: int, sigma: float) -> np.ndarray:
    """The noisy goal hint q_goal + sigma * z, z ~ N(0, I) fixed per (task, seed)
    (the same z for every sigma: the noise levels differ only in scale)."""
    z = np.random.default_rng([seed, zlib.crc32(task.task_id.encode())]).standard_normal(len(task.q_goal))
    return np.asarray(task.q_goal) + sigma * z


# --------------------------------------------------------------- results file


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
            _check_writable(path, name="--out")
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
        only used to explain a refusal; ``_write_meta`` checks the file)."""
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


# ---------------------------------------------------------------- batched solve


class Item(NamedTuple):
    """One problem's batched inputs (leading problem axis when batched)."""

    goal_rgb: Any  # [V, H, W, 3]
    goal_fine: Any  # [V, kH, kW, 3] the goal at the polish's size (refine_factor k), else [V, 1, 1, 3] zeros
    boxes: Any  # (pos [n,3], half [n,3], quat [n,4])
    hint: Any  # [d]
    has_hint: Any  # []
    target: Any  # [d] explicit goal of the RRT* kinds
    key: Any  # [2] uint32 key data


class Out(NamedTuple):
    """One problem's outputs."""

    final_q: Any
    path: Any
    path_points: Any
    path_length: Any
    final_loss: Any
    iterations: Any
    stop_reason: Any
    n_nodes: Any
    goal_reached: Any  # RRT* kinds: the explicit goal was reached
    stage_q: Any  # dr_robot_rrt_star: Dr.Robot's estimate; else zeros
    trace_q: Any  # [L, d] the method's answer after iteration t (0: the start): vRRT's best node, the descent iterate
    trace_loss: Any  # [L] its visual loss
    trace_points: Any  # [] valid rows of the trace (0 for the RRT* kinds, which have none)
    refinement: Any  # planning.refine.Refinement of a polished vRRT method, else None


class Shared(NamedTuple):
    """Arrays shared by every problem of a robot."""

    objective: Any  # VisualGoal template (its goal_rgb is replaced per problem)
    validity: Any  # SceneValidity template (its boxes are replaced per problem)
    fine: Any  # {refine_factor: VisualGoal template at that multiple of the size} of the methods that polish
    q_start: Any
    lower: Any
    upper: Any


def make_solve(method: Method) -> Callable:
    """``solve(shared, item, params) -> Out`` for one problem of ``method``'s kind."""
    from vrrt_jax.planning import baselines
    from vrrt_jax.planning.vrrt import GOAL_REACHED, Problem, plan

    from vrrt_jax.planning.refine import refine_plan

    kind = method.kind
    config = method.planner_config()
    refine = method.refine_config()
    max_steps = int(method.descent_params().max_iterations)
    trace_length = config.history_length + 1 if kind == "vrrt" else max_steps + 1
    if kind == "vrrt" and int(method.planner_params().max_iterations) > config.history_length:
        raise ValueError(f"method {method.name!r}: max_iterations ({int(method.planner_params().max_iterations)}) "
                         f"exceeds history_length ({config.history_length}); the anytime record needs every "
                         "iteration: raise config.history_length")

    def solve(shared: Shared, item: Item, params) -> Out:
        objective = dataclasses.replace(shared.objective, goal_rgb=item.goal_rgb)
        validity = dataclasses.replace(shared.validity, boxes=item.boxes)
        problem = Problem(shared.q_start, shared.lower, shared.upper, objective, validity, item.hint, item.has_hint)
        key = jax.random.wrap_key_data(item.key)
        d = shared.q_start.shape[-1]
        zeros = jnp.zeros((d,), jnp.float32)
        false = jnp.asarray(False)
        no_trace = (jnp.zeros((trace_length, d), jnp.float32), jnp.zeros((trace_length,), jnp.float32), jnp.int32(0))
        if kind == "vrrt":
            r = plan(config, params["vrrt"], problem, key)
            # Row t: the best node after iteration t; row 0 the root (its loss is the tree's node 0).
            nodes = jnp.concatenate([jnp.zeros((1,), jnp.int32), r.history.best_node])
            losses = jnp.concatenate([r.tree.loss[:1], r.history.best_loss])
            trace = (r.tree.q[nodes], losses, jnp.minimum(r.iterations + 1, trace_length))
            ref = None
            if refine is not None:  # our extension: the polish on the larger goal image
                fine = dataclasses.replace(shared.fine[method.refine_factor], goal_rgb=item.goal_fine)
                r, ref = refine_plan(config, params["vrrt"], refine, r, fine, validity, jax.random.fold_in(key, 2))
            return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, r.iterations, r.stop_reason,
                       r.tree.count, false, zeros, *trace, ref)
        if kind in ("dr_robot", "prof_robot"):
            fn = baselines.dr_robot if kind == "dr_robot" else baselines.prof_robot
            extra = {} if kind == "dr_robot" else {"key": key}
            r = fn(problem, params["descent"], max_steps, **extra)
            return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, r.iterations, r.stop_reason,
                       r.path_points, false, zeros, r.iterates, r.losses, r.iterations + 1, None)
        if kind == "dr_robot_rrt_star":
            est = baselines.dr_robot(problem, params["descent"], max_steps)
            r = baselines.rrt_star(config, problem, est.final_q, key, params["rrt"])
            return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, est.iterations + r.iterations,
                       r.stop_reason, r.tree.count, r.stop_reason == GOAL_REACHED, est.final_q, *no_trace, None)
        if kind in ("rrt_star", "rrt_star_to"):
            r = baselines.rrt_star(config, problem, item.target, key, params["rrt"])
            return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, r.iterations, r.stop_reason,
                       r.tree.count, r.stop_reason == GOAL_REACHED, zeros, *no_trace, None)
        raise ValueError(f"unknown method kind {kind!r}")

    return solve


def method_params(method: Method) -> dict:
    """The traced parameters of ``method`` (as arrays, so they never recompile)."""
    out = {}
    if method.kind == "vrrt":
        out["vrrt"] = method.planner_params().as_arrays()
    if method.kind in ("dr_robot", "prof_robot", "dr_robot_rrt_star"):
        p = method.descent_params()
        ints = ("patience", "max_iterations")
        out["descent"] = dataclasses.replace(p, **{
            f.name: jnp.asarray(getattr(p, f.name), jnp.int32 if f.name in ints else jnp.float32)
            for f in dataclasses.fields(p)})
    if method.kind in ("dr_robot_rrt_star", "rrt_star", "rrt_star_to"):
        out["rrt"] = method.rrt_params().as_arrays()
    return out


def compile_key(method: Method) -> tuple:
    """What forces a new compilation of a method's batched planner."""
    kind = method.kind
    config = method.planner_config() if "config" in method.groups() else None
    steps = int(method.descent_params().max_iterations) if kind in ("dr_robot", "prof_robot", "dr_robot_rrt_star") else None
    return (kind, config, steps, method.refine_factor, method.refine_config())


# ---------------------------------------------------------------- devices


class Executor:
    """Places batches on devices and runs compiled batched solves.

    One device: ``jit(vmap(solve))``. Several (or several processes): the
    problem axis is split over a 1-D mesh ``("problems",)`` with
    ``shard_map``; shared arrays are replicated. ``batch`` must be a multiple
    of ``n_devices`` (``RunSpec.problems_per_batch`` is rounded up).
    """

    AXIS = "problems"

    def __init__(self, devices: str = "1"):
        self.multiprocess = jax.process_count() > 1
        local = jax.local_devices()
        if self.multiprocess:
            if devices not in ("all", str(len(local))):
                raise ValueError("--devices: with jax.distributed every process shards over all its local devices; "
                                 "use --devices all")
            self.devices = jax.devices()
        else:
            self.devices = local[: parse_devices(devices, len(local))]
        self.n_devices = len(self.devices)
        self.mesh = None
        if self.n_devices > 1 or self.multiprocess:
            from jax.sharding import Mesh

            self.mesh = Mesh(np.asarray(self.devices), (self.AXIS,))

    def batch_size(self, requested: int) -> int:
        n = self.n_devices
        return -(-requested // n) * n

    def wrap(self, solve: Callable) -> Callable:
        batched = jax.vmap(solve, in_axes=(None, 0, None))
        if self.mesh is None:
            return jax.jit(batched)
        from jax.sharding import PartitionSpec as P

        # No collectives inside: every device plans its rows alone (its own while_loop). check_vma=False:
        # the planners' loop carries mix replicated and per-device values, which the checker rejects.
        return jax.jit(jax.shard_map(batched, mesh=self.mesh, in_specs=(P(), P(self.AXIS), P()), out_specs=P(self.AXIS),
                                     check_vma=False))

    def replicate(self, tree):
        if self.mesh is None:
            return tree
        from jax.sharding import NamedSharding, PartitionSpec as P

        sharding = NamedSharding(self.mesh, P())
        if not self.multiprocess:
            return jax.device_put(tree, sharding)

        def put(x):
            x = np.asarray(x)
            return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

        return jax.tree.map(put, tree)

    def local_rows(self, batch: int) -> tuple[int, int]:
        """The rows [start, stop) of a batch this process provides."""
        if not self.multiprocess:
            return 0, batch
        per = batch // self.n_devices
        mine = [i for i, d in enumerate(self.devices) if d.process_index == jax.process_index()]
        return min(mine) * per, (max(mine) + 1) * per

    def shard(self, items, batch: int):
        """Host arrays [rows, ...] (this process's rows) -> device arrays of the batch."""
        if self.mesh is None:
            return jax.tree.map(jnp.asarray, items)
        from jax.sharding import NamedSharding, PartitionSpec as P

        sharding = NamedSharding(self.mesh, P(self.AXIS))
        if not self.multiprocess:
            return jax.device_put(items, sharding)
        return jax.tree.map(
            lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x), (batch,) + np.shape(x)[1:]), items)

    def fetch(self, out):
        if self.multiprocess:
            from vrrt_jax.bench.distributed import gather

            return gather(out, "batch planned")
        return jax.tree.map(np.asarray, jax.device_get(out))


def parse_devices(text: str, available: int) -> int:
    if str(text) == "all":
        return available
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"--devices: expected 'all' or a number, got {text!r}") from None
    if n < 1:
        raise ValueError(f"--devices: expected 'all' or a number >= 1, got {text!r}")
    if n > available:
        raise ValueError(f"--devices: asked for {n} device(s) but {available} local device(s) exist")
    return n


# ----------------------------------------------------------------- robots


class RobotContext:
    """Everything shared by a robot's problems, built once."""

    def __init__(self, name: str, size: int, model_path: str | None, raster: Mapping[str, Any], executor: Executor):
        from vrrt_jax.collision import make_checker, path_is_free
        from vrrt_jax.kinematics import make_kinematics
        from vrrt_jax.planning.validity import scene_validity
        from vrrt_jax.render import checkpoint
        from vrrt_jax.render.objective import planning_raster, visual_goal
        from vrrt_jax.robots import get_robot

        self.robot = robot = get_robot(name)
        self.size = size
        # The identity of the file loaded (hashed just before loading it): records' settings hashes use it.
        self.model = model_identity(name, model_path)
        gaussians, _ = checkpoint.load(self.model["path"], robot)
        self.camera = robot.camera(size)
        self.checker = make_checker(robot, n_slots=10)
        objective = visual_goal(gaussians, make_kinematics(robot), self.camera, np.ones((size, size, 3), np.float32),
                                raster=planning_raster(size, **raster))
        validity = scene_validity(self.checker, None, robot)
        # Polishing methods' goals at a multiple of the size (``Method.refine_factor``; the benchmark's: 2).
        fine = {k: visual_goal(gaussians, make_kinematics(robot), robot.camera(k * size),
                               np.ones((k * size, k * size, 3), np.float32), raster=planning_raster(k * size, **raster))
                for k in (2,)}
        self.shared = Shared(objective, validity, fine, jnp.asarray(robot.q_start, jnp.float32),
                             jnp.asarray(robot.lower, jnp.float32), jnp.asarray(robot.upper, jnp.float32))
        self.shared_on_devices = executor.replicate(self.shared)
        self._scenes: dict[str | None, Any] = {}
        self._mj: dict[str | None, Any] = {}
        self._renderer = None
        checker = self.checker

        self.path_free = jax.jit(jax.vmap(lambda path, n, boxes: path_is_free(checker, path, boxes, PATH_RESOLUTION, 0.0, n)))

        def render_mse(obj, q, goal):
            return jnp.mean(jnp.square(obj.render(q) - goal))

        self.render_mse = jax.jit(jax.vmap(render_mse, in_axes=(None, 0, 0)))

    def scene(self, dataset: str, rel: str | None):
        from vrrt_jax.scene import Scene

        key = (os.path.abspath(dataset), rel)
        if key not in self._scenes:
            self._scenes[key] = None if rel is None else Scene.load(os.path.join(dataset, self.robot.name, rel))
        return self._scenes[key]

    def boxes(self, scene) -> tuple:
        from vrrt_jax.scene import Scene

        s = Scene(self.robot.name) if scene is None else scene
        return tuple(np.asarray(a, np.float32) for a in s.arrays(self.checker.n_slots))

    def goal_image(self, dataset: str, task: Task, factor: int = 1) -> np.ndarray:
        """The task's goal image at ``factor`` times the run's size."""
        from vrrt_jax.io import read_image

        size = factor * self.size
        img = read_image(os.path.join(dataset, self.robot.name, task.image), name=f"goal image of {task.task_id}")
        if img.shape[:2] != (size, size):
            img = resize_image(img, size)
        return img

    def goal_images(self, dataset: str, task: Task, refine_factor: int | None) -> tuple[np.ndarray, np.ndarray]:
        """(search goal [H, W, 3], polish goal [kH, kW, 3] or [1, 1, 3] zeros), each resized from the dataset's
        image: a polishing method searches on the same image as the method without the polish, so the two
        grow the same tree and differ by the polish alone."""
        search = self.goal_image(dataset, task)
        if refine_factor is None:
            return search, np.zeros((1, 1, 3), np.float32)
        return search, self.goal_image(dataset, task, refine_factor)

    # -------------------------------------------------- MuJoCo (host) checks
    def mujoco_path_collides(self, scene_key, scene, path: np.ndarray) -> bool:
        """C MuJoCo on the original meshes along ``path`` [T, d], every 0.01 rad per joint."""
        import mujoco

        from vrrt_jax.scene import compile_scene

        if scene_key not in self._mj:
            model = compile_scene(self.robot, scene)
            self._mj[scene_key] = (model, mujoco.MjData(model))
        model, data = self._mj[scene_key]
        robot = self.robot
        pts = [path[0]]
        for a, b in zip(path[:-1], path[1:]):
            n = max(int(np.ceil(np.max(np.abs(b - a)) / PATH_RESOLUTION)), 1)
            pts.extend(a + t * (b - a) for t in np.linspace(0.0, 1.0, n + 1)[1:])
        for q in pts:
            data.qpos[:] = robot.qpos(q, model)
            mujoco.mj_forward(model, data)
            if data.ncon > 0:
                return True
        return False

    def mujoco_psnr(self, q: np.ndarray, goal: np.ndarray) -> float:
        from vrrt_jax.render.mujoco import MujocoRenderer

        if self._renderer is None:
            self._renderer = MujocoRenderer(self.robot, None, width=self.size, height=self.size)
        rgb = self._renderer.render(q, self.camera, depth=False).rgb
        return psnr(np.asarray(rgb, np.float32), goal)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


_CONTEXTS: dict[tuple, RobotContext] = {}


def robot_context(name: str, size: int, model_path: str | None, raster: Mapping[str, Any], executor: Executor) -> RobotContext:
    """A cached ``RobotContext`` (its jitted checks compile once per process), one per model
    content: a checkpoint refitted in place gets a new context."""
    key = (name, size, model_identity(name, model_path)["sha256"], tuple(sorted(raster.items())),
           tuple(d.id for d in executor.devices), jax.process_count())
    if key not in _CONTEXTS:
        _CONTEXTS[key] = RobotContext(name, size, model_path, raster, executor)
    return _CONTEXTS[key]


def resize_image(img: np.ndarray, size: int) -> np.ndarray:
    """[H, W, 3] float in [0, 1] -> [size, size, 3] (area-averaging when shrinking)."""
    from PIL import Image

    u8 = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    out = Image.fromarray(u8).resize((size, size), Image.Resampling.BOX if size < img.shape[0] else Image.Resampling.BICUBIC)
    return np.asarray(out, np.float32) / 255.0


# ------------------------------------------------------------------- run


@dataclasses.dataclass
class Job:
    task: Task
    method: Method
    seed: int
    target: np.ndarray | None = None  # explicit goal (RRT* kinds)


def plan_jobs(spec: RunSpec, tasks: Sequence[Task], results: ResultsFile) -> tuple[list[list[Job]], dict]:
    """Jobs not in ``results`` grouped per (robot, method), in run order; skipped counts."""
    skipped = {"done": 0, "no_source": 0}
    groups: list[list[Job]] = []
    by_robot: dict[str, list[Task]] = {}
    for t in tasks:
        by_robot.setdefault(t.robot, []).append(t)
    for method in spec.methods:
        for robot, rtasks in by_robot.items():
            jobs = []
            for seed in spec.seeds:
                for t in rtasks:
                    if (t.task_id, method.name, seed) in results.done:
                        skipped["done"] += 1
                        continue
                    target = None
                    if method.kind == "rrt_star":
                        target = np.asarray(t.q_goal, np.float32)
                    elif method.kind == "rrt_star_to":
                        src = results.done.get((t.task_id, method.source, seed))
                        if src is None:
                            skipped["no_source"] += 1
                            continue
                        target = np.asarray(src["final_q"], np.float32)
                    jobs.append(Job(t, method, seed, target))
            if jobs:
                groups.append(jobs)
    return groups, skipped


def _items(ctx: RobotContext, spec: RunSpec, jobs: Sequence[Job]) -> Item:
    d = ctx.robot.dof
    rows = []
    for j in jobs:
        scene = ctx.scene(spec.dataset, j.task.scene)
        hint = np.zeros(d, np.float32) if j.method.hint_noise is None else hint_for(j.task, j.seed, j.method.hint_noise)
        goal, goal_fine = ctx.goal_images(spec.dataset, j.task, j.method.refine_factor)
        rows.append(Item(
            goal_rgb=goal[None],
            goal_fine=goal_fine[None],
            boxes=ctx.boxes(scene),
            hint=np.asarray(hint, np.float32),
            has_hint=np.asarray(j.method.hint_noise is not None),
            target=np.zeros(d, np.float32) if j.target is None else j.target,
            key=task_key(j.task.task_id, j.seed),
        ))
    return jax.tree.map(lambda *xs: np.stack(xs), *rows)


def _record(ctx: RobotContext, spec: RunSpec, job: Job, out: Out, path_free: bool, final_mse: float, goal_mse: float,
            goal: np.ndarray, seconds: float, batch_seconds: float, n_batch: int, compile_s: float,
            seconds_per_iteration: float, stamp_short: dict) -> dict:
    from vrrt_jax.bench import anytime
    from vrrt_jax.planning.vrrt import STOP_REASONS

    t, m = job.task, job.method
    n = int(out.path_points)
    path = np.asarray(out.path[:n], np.float64)
    final_q = np.asarray(out.final_q, np.float64)
    err = mean_joint_error(final_q, t.q_goal)
    success = is_success(path_free, err) if t.kind == MOTION else bool(err < SUCCESS_JOINT_ERROR)
    rec = {
        "schema": SCHEMA,
        "task_id": t.task_id,
        "robot": t.robot,
        "kind": t.kind,
        "bin": t.bin,
        "distance": t.distance,
        "scene": t.scene,
        "method": m.name,
        "seed": job.seed,
        "success": success,
        "failure": anytime.failure_class(success, path_free or t.kind != MOTION, final_mse, goal_mse),
        "mean_joint_error": err,
        "path_length": float(out.path_length),
        "seconds": seconds,
        "psnr": psnr_from_mse(final_mse),
        "final_mse": final_mse,
        "goal_mse": goal_mse,
        "stop_reason": STOP_REASONS[int(out.stop_reason)],
        "iterations": int(out.iterations),
        "n_nodes": int(out.n_nodes),
        "final_loss": float(out.final_loss),
        "path_free": bool(path_free),
        "path_points": n,
        "final_q": [float(x) for x in final_q],
        "batch_seconds": batch_seconds,
        "batch_problems": n_batch,
        "seconds_per_iteration": seconds_per_iteration,
        "compile_seconds": compile_s,
        "image_size": ctx.size,
        "settings": {g: dict(getattr(m, g)) for g in ("config", "params", "descent", "rrt") if getattr(m, g)},
        "settings_hash": settings_hash(m, spec, ctx.size, ctx.model["sha256"]),
        **stamp_short,
    }
    points = int(out.trace_points)
    if points:
        rec["anytime"] = anytime.anytime_entries(out.trace_q, out.trace_loss, points, int(out.iterations), t.q_goal,
                                                 seconds_per_iteration)
    if out.refinement is not None:
        ref = out.refinement
        rec["refinement"] = {"factor": int(m.refine_factor), "accepted": bool(ref.accepted), "node": int(ref.node),
                             "search_best_node": int(ref.search_best_node),
                             "search_best_loss": float(ref.search_best_loss), "loss_before": float(ref.loss_before),
                             "loss": float(ref.loss), "moved": float(ref.moved)}
        # The anytime record is the search's; the polish changes only the final answer.
        rec["search_mean_joint_error"] = mean_joint_error(np.asarray(out.trace_q)[min(int(out.iterations), points - 1)],
                                                          t.q_goal)
    if m.kind == "vrrt":
        rec["changes"] = anytime.change_points(out.trace_q, out.trace_loss, points, t.q_goal)
    elif points and float(m.descent_params().stop_tolerance) < 0:  # stop rule off: keep every iterate for replays
        rec["trace"] = anytime.full_trace(out.trace_q, out.trace_loss, points, t.q_goal)
    if m.hint_noise is not None:
        rec["hint_noise"] = m.hint_noise
    if m.kind in ("dr_robot_rrt_star", "rrt_star", "rrt_star_to"):
        rec["goal_reached"] = bool(out.goal_reached)
        rec["explicit_goal"] = [float(x) for x in (out.stage_q if m.kind == "dr_robot_rrt_star" else job.target)]
    if m.kind == "dr_robot_rrt_star":
        rec["stage1_mean_joint_error"] = mean_joint_error(out.stage_q, t.q_goal)
    if m.kind == "rrt_star_to":
        rec["source"] = m.source
    if spec.mujoco_check:
        scene = ctx.scene(spec.dataset, t.scene)
        rec["path_free_mujoco"] = not ctx.mujoco_path_collides((os.path.abspath(spec.dataset), t.scene), scene, path)
        rec["psnr_mujoco"] = ctx.mujoco_psnr(final_q, goal)
    return rec


def model_identity(robot: str, path: str | None) -> dict:
    """The Gaussian model a run of ``robot`` loads: ``path`` or the shipped checkpoint.

    Returns {"sha256": of the file's bytes (what results depend on), "path": absolute
    path (informative only), "shipped": whether it is the shipped model's file}.
    """
    from vrrt_jax.io import file_sha256

    shipped = path is None
    if shipped:
        from vrrt_jax.models import NoShippedModel, shipped_path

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
    from vrrt_jax.render.objective import planning_raster

    return {"method": method.settings(), "size": size, "raster": dict(spec.raster),
            "raster_resolved": dataclasses.asdict(planning_raster(size, **spec.raster)), "model_sha256": model_sha256,
            "mujoco_check": bool(spec.mujoco_check)}


def settings_hash(method: Method, spec: RunSpec, size: int, model_sha256: str) -> str:
    import hashlib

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


# Compiled batched planners, kept for later ``run`` calls of this process (notebooks, tests).
_COMPILED: dict[tuple, tuple[Callable, float]] = {}


def run(spec: RunSpec, *, log: Callable[[str], None] | None = None) -> dict:
    """Run ``spec``; returns a summary (counts per method, output path).

    Writes records to ``spec.out`` as they finish and run stamps with all
    resolved settings to ``<out>.meta.json``.
    """
    from vrrt_jax.bench.stamp import stamp

    spec.check()
    executor = Executor(spec.devices)
    is_writer = jax.process_index() == 0
    results = ResultsFile(spec.out, writer=is_writer)
    tasks = select_tasks(spec)
    results.check_tasks(tasks)
    sizes = {t.robot: (spec.size or t.image_size) for t in tasks}
    models = {robot: model_identity(robot, spec.models.get(robot)) for robot in sizes}
    for m in spec.methods:
        for robot, size in sizes.items():
            sha = models[robot]["sha256"]
            results.check_settings(m.name, robot, settings_hash(m, spec, size, sha),
                                   settings_entry(m, spec, robot, size, models[robot]))
    groups, skipped = plan_jobs(spec, tasks, results)
    if executor.multiprocess:
        groups, skipped = _broadcast_jobs(groups, skipped, tasks, spec.methods)
    total = sum(len(g) for g in groups)
    batch = executor.batch_size(spec.problems_per_batch)

    info = stamp({"spec": _spec_json(spec), "models": models, "batch": batch, "n_devices": executor.n_devices,
                  "n_processes": jax.process_count()})
    stamp_short = {"device": info["device"]["device_kind"], "n_devices": executor.n_devices,
                   "commit": info["commit"], "jax": info["versions"]["jax"]}
    if is_writer:
        _write_meta(spec, info, sizes, models)

    bar = None
    if spec.progress and is_writer and total:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc="bench", unit="task", dynamic_ncols=True)
    compiled = _COMPILED
    contexts: dict[str, RobotContext] = {}
    counts: dict[str, dict] = {}
    t_start = time.perf_counter()
    stopped_early = False
    planned = 0
    try:
        for jobs in groups:
            robot = jobs[0].task.robot
            method = jobs[0].method
            if robot not in contexts:
                contexts[robot] = robot_context(robot, sizes[robot], spec.models.get(robot), spec.raster, executor)
            ctx = contexts[robot]
            if ctx.model["sha256"] != models[robot]["sha256"]:
                raise ValueError(f"--model: {models[robot]['path']!r} changed while the run started (refitted?); "
                                 f"run again")
            params = executor.replicate(method_params(method))
            ckey = (robot, ctx.size, tuple(sorted(spec.raster.items())), ctx.model["sha256"]) + compile_key(method) + (
                batch, tuple(d.id for d in executor.devices), jax.process_count())
            for start in range(0, len(jobs), batch):
                late = spec.time_limit is not None and time.perf_counter() - t_start > spec.time_limit
                if executor.multiprocess:  # every process must take the same decision
                    from vrrt_jax.bench.distributed import broadcast_from_first

                    late = bool(broadcast_from_first(np.asarray(late), "time limit"))
                if late:
                    stopped_early = True
                    break
                chunk = jobs[start: start + batch]
                padded = list(chunk) + [chunk[-1]] * (batch - len(chunk))
                lo, hi = executor.local_rows(batch)
                items = executor.shard(_items(ctx, spec, padded[lo:hi]), batch)
                compile_s = 0.0
                if ckey not in compiled:
                    t0 = time.perf_counter()
                    fn = executor.wrap(make_solve(method)).lower(ctx.shared_on_devices, items, params).compile()
                    compiled[ckey] = (fn, time.perf_counter() - t0)
                    compile_s = compiled[ckey][1]
                fn = compiled[ckey][0]
                t0 = time.perf_counter()
                out = jax.block_until_ready(fn(ctx.shared_on_devices, items, params))
                batch_s = time.perf_counter() - t0
                out = executor.fetch(out)
                planned += len(chunk)
                if not is_writer:
                    continue
                records = _finish_batch(ctx, spec, chunk, out, batch_s, compile_s, stamp_short)
                results.append(records)
                c = counts.setdefault(method.name, {"n": 0, "success": 0})
                c["n"] += len(records)
                c["success"] += sum(r["success"] for r in records)
                if bar is not None:
                    bar.update(len(records))
                    bar.set_postfix_str(f"{method.name} {robot} SR {100 * c['success'] / max(c['n'], 1):.0f}%")
            if stopped_early:
                break
    finally:
        if bar is not None:
            bar.close()
        for ctx in contexts.values():
            ctx.close()
    if executor.multiprocess:
        # Process 0 checks and writes each batch after the others are done with it; wait for it here so
        # that no process reaches jax.distributed's shutdown barrier long before the others.
        from vrrt_jax.bench.distributed import barrier

        barrier("results written")
    summary = {
        "out": spec.out,
        "ran": planned,  # jobs planned (on every process; process 0 writes their records)
        "skipped_done": skipped["done"],
        "skipped_no_source": skipped["no_source"],
        "remaining": total - planned,
        "stopped_by_time_limit": stopped_early,
        "batch": batch,
        "n_devices": executor.n_devices,
        "seconds": time.perf_counter() - t_start,
        "methods": {k: {**v, "sr": 100.0 * v["success"] / v["n"] if v["n"] else None} for k, v in counts.items()},
    }
    if log is not None and skipped["no_source"]:
        log(f"{skipped['no_source']} rrt_star_to job(s) skipped: their source method has no result for the task yet")
    return summary


def _broadcast_jobs(groups: list[list[Job]], skipped: dict, tasks: Sequence[Task], methods: Sequence[Method]):
    """Process 0's job list on every process (its results file decides what is left to do)."""
    from vrrt_jax.bench.distributed import broadcast_from_first

    payload = json.dumps({
        "groups": [[[j.task.task_id, j.method.name, j.seed, None if j.target is None else [float(x) for x in j.target]]
                    for j in g] for g in groups],
        "skipped": skipped,
    }).encode()
    n = int(broadcast_from_first(np.asarray(len(payload), np.int64), "job list size"))
    buf = np.zeros(n, np.uint8)
    if jax.process_index() == 0:
        buf[:] = np.frombuffer(payload, np.uint8)
    data = json.loads(bytes(np.asarray(broadcast_from_first(buf, "job list"), np.uint8)).decode())
    by_id = {t.task_id: t for t in tasks}
    by_name = {m.name: m for m in methods}
    out = [[Job(by_id[tid], by_name[name], int(seed), None if tgt is None else np.asarray(tgt, np.float32))
            for tid, name, seed, tgt in g] for g in data["groups"]]
    return out, data["skipped"]


def _finish_batch(ctx: RobotContext, spec: RunSpec, chunk: Sequence[Job], out: Out, batch_s: float, compile_s: float,
                  stamp_short: dict) -> list[dict]:
    n = len(chunk)
    rows = jax.tree.map(lambda x: x[:n], out)
    boxes = jax.tree.map(lambda *xs: np.stack(xs), *[ctx.boxes(ctx.scene(spec.dataset, j.task.scene)) for j in chunk])
    free = np.asarray(ctx.path_free(jnp.asarray(rows.path), jnp.asarray(rows.path_points), boxes))
    goals = np.stack([ctx.goal_image(spec.dataset, j.task)[None] for j in chunk])
    # The final configurations and the true goals, rendered in one call: PSNR and the failure class.
    q_goal = np.stack([np.asarray(j.task.q_goal, np.float32) for j in chunk])
    mse = np.asarray(ctx.render_mse(ctx.shared.objective, jnp.concatenate([jnp.asarray(rows.final_q), q_goal]),
                                    jnp.asarray(np.concatenate([goals, goals]))))
    # The batch's loop ran as many trips as its longest problem (plus the root's): spread its time evenly.
    trips = int(np.max(np.asarray(out.iterations))) + 1
    per_iteration = batch_s / trips / n
    records = []
    for i, job in enumerate(chunk):
        row = jax.tree.map(lambda x: x[i], rows)
        records.append(_record(ctx, spec, job, row, bool(free[i]), float(mse[i]), float(mse[n + i]), goals[i][0],
                               batch_s / n, batch_s, n, compile_s, per_iteration, stamp_short))
    return records


def _spec_json(spec: RunSpec) -> dict:
    d = dataclasses.asdict(spec)
    d["methods"] = [m.name for m in spec.methods]
    return json.loads(json.dumps(d, default=str))


def _write_meta(spec: RunSpec, info: dict, sizes: dict, models: dict) -> None:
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
