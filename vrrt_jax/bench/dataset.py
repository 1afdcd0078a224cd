"""The benchmark dataset (paper supplement, "Dataset Construction").

Per robot: ``n_scenes`` scenes of ten boxes (``scene.generate_scene``), goals
made by perturbing every joint from the canonical start within the limits at
a C-space distance inside one of the bins 0.5, 1.0, 1.5, 2.0, 2.5 rad
(+- ``bin_halfwidth``), kept only if explicit-goal RRT reaches them
collision-free within a budget and the path, re-checked densely with C MuJoCo
on the original meshes, touches nothing. Goal images are rendered by MuJoCo.
The pose-reconstruction set uses the same sampling with no obstacles.

Layout of a dataset folder::

    <out>/<robot>/scenes/scene_<k>.json
    <out>/<robot>/images/<task_id>.png
    <out>/<robot>/tasks.jsonl          one task per line (see ``Task``)
    <out>/manifest.json                format and version, settings, package versions, counts

Everything is seeded and deterministic for a given device and settings.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import zlib
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from tqdm.auto import tqdm

from vrrt_jax.bench.stamp import stamp
from vrrt_jax.collision import contact_along_path, make_checker
from vrrt_jax.io import write_atomic, write_image, write_text_atomic
from vrrt_jax.planning.baselines import explicit_goal_problem, rrt_star_params
from vrrt_jax.planning.validity import scene_validity, start_free_test
from vrrt_jax.planning.vrrt import GOAL_REACHED, PlannerConfig, make_problem, plan
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.robots import Robot, get_robot
from vrrt_jax.scene import Scene, compile_scene, generate_scene

BINS = (0.5, 1.0, 1.5, 2.0, 2.5)
MOTION, POSE = "motion", "pose"
DATASET_FORMAT, DATASET_VERSION = "vrrt-bench-dataset", 1  # of manifest.json: the layout above


class DatasetError(ValueError):
    """The dataset cannot be made with these settings (e.g. too few feasible goals)."""


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """Settings of ``make_dataset``.

    tasks_per_bin: tasks per distance bin per robot (and per task kind).
    n_scenes: scenes per robot (tasks are spread round-robin over them).
    image_size: goal image width = height (px).
    rrt_iterations, rrt_capacity: the feasibility planner's budget.
    candidates_per_round: goals verified at once (one vmapped RRT call).
    """

    robots: tuple[str, ...] = ("panda", "ur5e", "fetch")
    bins: tuple[float, ...] = BINS
    bin_halfwidth: float = 0.25
    tasks_per_bin: int = 20
    n_scenes: int = 6
    image_size: int = 480
    seed: int = 0
    rrt_iterations: int = 400
    rrt_capacity: int = 8192
    candidates_per_round: int = 16
    kinds: tuple[str, ...] = (MOTION, POSE)
    max_rounds: int = 400


@dataclasses.dataclass(frozen=True)
class Task:
    """One benchmark problem."""

    task_id: str
    robot: str
    kind: str  # "motion" (scene with boxes) or "pose" (no obstacles)
    scene: str | None  # scene file relative to the robot folder, None for pose tasks
    bin: float
    distance: float
    q_start: tuple[float, ...]
    q_goal: tuple[float, ...]
    image: str  # relative to the robot folder
    image_size: int
    rrt_path_length: float

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @staticmethod
    def from_json(line: str) -> "Task":
        """The task of one ``tasks.jsonl`` line; ``DatasetError`` says what is wrong with it."""
        try:
            d = json.loads(line)
        except json.JSONDecodeError as e:
            raise DatasetError(f"not valid JSON ({e.msg})") from None
        if not isinstance(d, dict):
            raise DatasetError("expected a JSON object (one task)")
        missing, unknown = [k for k in _TASK_FIELDS if k not in d], sorted(set(d) - set(_TASK_FIELDS))
        if missing or unknown:
            raise DatasetError(f"missing field(s) {missing}" if missing else f"unknown field(s) {unknown}")
        for k, (ok, expected) in _TASK_FIELDS.items():
            if not ok(d[k]):
                raise DatasetError(f"{k}: expected {expected}, got {d[k]!r}")
        if len(d["q_start"]) != len(d["q_goal"]):
            raise DatasetError(f"q_start has {len(d['q_start'])} joints but q_goal {len(d['q_goal'])}")
        return Task(**{**d, "q_start": tuple(d["q_start"]), "q_goal": tuple(d["q_goal"])})


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


_TASK_FIELDS = {  # field: (test, what is expected), in Task's order
    "task_id": (lambda v: isinstance(v, str) and v != "", "a non-empty string"),
    "robot": (lambda v: isinstance(v, str) and v != "", "a robot name"),
    "kind": (lambda v: v in (MOTION, POSE), f"{MOTION!r} or {POSE!r}"),
    "scene": (lambda v: v is None or isinstance(v, str), "a scene file or null"),
    "bin": (_number, "a finite number"),
    "distance": (_number, "a finite number"),
    "q_start": (lambda v: isinstance(v, list) and len(v) > 0 and all(map(_number, v)), "a list of finite numbers"),
    "q_goal": (lambda v: isinstance(v, list) and len(v) > 0 and all(map(_number, v)), "a list of finite numbers"),
    "image": (lambda v: isinstance(v, str) and v != "", "an image file"),
    "image_size": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1"),
    "rrt_path_length": (_number, "a finite number"),
}
assert tuple(_TASK_FIELDS) == tuple(f.name for f in dataclasses.fields(Task))


def sample_goal_candidates(robot: Robot, rng: np.random.Generator, center: float, halfwidth: float, n: int) -> np.ndarray:
    """[m <= n, d] goals within the limits at distance in [center ± halfwidth] from the start.

    Directions are uniform on the sphere; all joints move.
    """
    d = robot.dof
    out = []
    for _ in range(200):
        direction = rng.normal(size=(4 * n, d))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        dist = rng.uniform(center - halfwidth, center + halfwidth, size=(4 * n, 1))
        q = robot.q_start[None] + direction * dist
        ok = np.all((q >= robot.lower) & (q <= robot.upper), axis=1)
        out.extend(q[ok])
        if len(out) >= n:
            break
    return np.asarray(out[:n]).reshape(-1, d)


def mujoco_path_collides(robot: Robot, scene: Scene | None, path: np.ndarray, resolution: float = 0.005) -> bool:
    """C MuJoCo on the original meshes, densely along ``path`` [T, d] (``collision.contact_along_path``)."""
    model = compile_scene(robot, scene)
    return contact_along_path(robot, model, mujoco.MjData(model), path, resolution)


class FeasibilityPlanner:
    """Explicit-goal RRT for many (goal, scene) candidates at once (jit + vmap).

    Plain RRT as in the paper's supplement: random steering with goal bias,
    collision-checked edges, no rewiring; the budget is ``rrt_iterations``
    iterations of 32 expansions (deterministic, unlike the paper's 30 s).
    """

    def __init__(self, robot: Robot, checker, config: DatasetConfig):
        self.robot, self.checker = robot, checker
        self.config = PlannerConfig(capacity=config.rrt_capacity, batch_size=32, frontier_size=64,
                                    rewire_neighbours=0, history_length=8, shortcut_attempts=50)
        self.params = rrt_star_params(max_iterations=config.rrt_iterations)

        def solve(validity, boxes, q_goal, key):
            validity = dataclasses.replace(validity, boxes=boxes)
            problem = make_problem(robot.q_start, validity.lower, validity.upper, None, validity)
            r = plan(self.config, self.params, explicit_goal_problem(problem, q_goal), key)
            return r.stop_reason, r.path, r.path_points, r.path_length, r.final_loss

        self._solve = jax.jit(jax.vmap(solve, in_axes=(None, 0, 0, 0)))
        self._free = jax.jit(jax.vmap(jax.vmap(lambda v, b, q: dataclasses.replace(v, boxes=b).node_free(q),
                                               in_axes=(None, None, 0)), in_axes=(None, 0, None)))

    def node_free(self, validity, boxes, goals: np.ndarray) -> np.ndarray:
        """[S, m] bool: goal j free in scene k (boxes stacked [S, ...])."""
        return np.asarray(self._free(validity, boxes, jnp.asarray(goals, jnp.float32)))

    def __call__(self, validity, boxes, goals: np.ndarray, key) -> list[tuple[bool, np.ndarray, float]]:
        """Plan to ``goals`` [m, d], goal j in the scene with boxes ``boxes[j]``."""
        keys = jax.random.split(key, len(goals))
        stop, path, points, length, loss = jax.device_get(
            self._solve(validity, boxes, jnp.asarray(goals, jnp.float32), keys))
        return [(bool(s == GOAL_REACHED), p[: int(n)], float(L)) for s, p, n, L in zip(stop, path, points, length)]


def scene_quotas(n_tasks: int, n_scenes: int) -> list[int]:
    """Tasks per scene: as equal as possible, the first scenes take the remainder."""
    return [n_tasks // n_scenes + (k < n_tasks % n_scenes) for k in range(n_scenes)]


def make_robot_tasks(robot: Robot, config: DatasetConfig, out_dir: str, kind: str, progress=None, *, checker=None,
                     planner: FeasibilityPlanner | None = None) -> list[Task]:
    """Generate, verify, render and save one robot's tasks of one kind.

    Per bin, every round draws goal candidates, gives each of
    ``candidates_per_round`` slots (round robin over the scenes still short of
    their quota) the next candidate free in that scene, verifies all slots in
    one vmapped RRT call and keeps every verified goal whose scene still needs
    one and whose path C MuJoCo finds free; so the scenes get equal shares.
    """
    rng = np.random.default_rng([config.seed, zlib.crc32(robot.name.encode()), 0 if kind == MOTION else 1])
    checker = make_checker(robot, n_slots=10) if checker is None else checker
    robot_dir = os.path.join(out_dir, robot.name)
    os.makedirs(os.path.join(robot_dir, "scenes"), exist_ok=True)
    os.makedirs(os.path.join(robot_dir, "images"), exist_ok=True)
    if kind == MOTION:
        accept = start_free_test(checker, robot)
        scenes = [generate_scene(robot, config.seed * 1000 + k, accept=accept) for k in range(config.n_scenes)]
        scene_files = []
        for k, s in enumerate(scenes):
            rel = os.path.join("scenes", f"scene_{k}.json")
            s.save(os.path.join(robot_dir, rel))
            scene_files.append(rel)
    else:
        scenes, scene_files = [None], [None]
    validity = scene_validity(checker, None, robot)
    scene_boxes = [tuple(np.asarray(a, np.float32) for a in (s or Scene(robot.name)).arrays(checker.n_slots))
                   for s in scenes]
    all_boxes = tuple(np.stack(x) for x in zip(*scene_boxes))  # [S, n, ...]
    planner = FeasibilityPlanner(robot, checker, config) if planner is None else planner
    P = config.candidates_per_round
    key = jax.random.key(config.seed)
    tasks: list[Task] = []
    renderers = {}
    try:
        for b in config.bins:
            quota = scene_quotas(config.tasks_per_bin, len(scenes))
            made = [0] * len(scenes)
            for round_ in range(config.max_rounds):
                need = [k for k in range(len(scenes)) if made[k] < quota[k]]
                if not need:
                    break
                pool = sample_goal_candidates(robot, rng, b, config.bin_halfwidth, 4 * P)
                if len(pool) == 0:
                    continue
                free = planner.node_free(validity, all_boxes, pool)  # [S, pool]
                used = np.zeros(len(pool), bool)
                slots: list[tuple[int, np.ndarray]] = []
                for j in range(P):
                    k = need[j % len(need)]
                    idx = np.flatnonzero(free[k] & ~used)
                    if len(idx):
                        used[idx[0]] = True
                        slots.append((k, pool[idx[0]]))
                if not slots:
                    continue
                n_real = len(slots)
                slots += [slots[-1]] * (P - n_real)  # padding: same shapes every round (one compilation)
                goals = np.stack([g for _, g in slots])
                boxes = tuple(np.stack([scene_boxes[k][i] for k, _ in slots]) for i in range(3))
                key, sub = jax.random.split(key)
                for (k_scene, q_goal), (ok, path, length) in zip(slots[:n_real], planner(validity, boxes, goals, sub)):
                    if not ok or made[k_scene] >= quota[k_scene]:
                        continue
                    scene = scenes[k_scene]
                    if mujoco_path_collides(robot, scene, path):
                        continue
                    task_id = f"{robot.name}-{kind}-b{b:.1f}-{sum(made):04d}"
                    if k_scene not in renderers:
                        renderers[k_scene] = MujocoRenderer(robot, scene, width=config.image_size, height=config.image_size)
                    frame = renderers[k_scene].render(q_goal, robot.camera(config.image_size), depth=False)
                    rel = os.path.join("images", f"{task_id}.png")
                    write_image(os.path.join(robot_dir, rel), frame.rgb)
                    tasks.append(Task(task_id, robot.name, kind, scene_files[k_scene], float(b),
                                      float(np.linalg.norm(q_goal - robot.q_start)), tuple(map(float, robot.q_start)),
                                      tuple(map(float, q_goal)), rel, config.image_size, length))
                    made[k_scene] += 1
                    if progress is not None:
                        progress.update(1)
            if sum(made) < config.tasks_per_bin:
                raise DatasetError(f"{robot.name} {kind} bin {b}: only {sum(made)} of {config.tasks_per_bin} feasible "
                                   f"goals in {config.max_rounds} rounds (raise --max-rounds or --rrt-iterations)")
    finally:
        for r in renderers.values():
            r.close()
    return tasks


def make_dataset(config: DatasetConfig, out_dir: str, *, progress: bool = True) -> dict:
    """Build the whole dataset in ``out_dir`` (a new or empty folder); returns the manifest.

    The dataset is made in a temporary folder renamed to ``out_dir`` once
    complete: a failed or interrupted run leaves nothing behind.
    """
    t0 = time.perf_counter()
    manifest = {"format": DATASET_FORMAT, "version": DATASET_VERSION}

    def build(tmp: str) -> None:
        os.makedirs(tmp)
        total = len(config.robots) * len(config.kinds) * len(config.bins) * config.tasks_per_bin
        bar = None
        if progress:
            bar = tqdm(total=total, desc="dataset", unit="task")
        counts = {}
        try:
            for name in config.robots:
                robot = get_robot(name)
                checker = make_checker(robot, n_slots=10)
                planner = FeasibilityPlanner(robot, checker, config)  # compiled once for both kinds
                lines = []
                for kind in config.kinds:
                    tasks = make_robot_tasks(robot, config, tmp, kind, bar, checker=checker, planner=planner)
                    lines += [t.to_json() for t in tasks]
                    counts[f"{name}/{kind}"] = len(tasks)
                write_text_atomic(os.path.join(tmp, name, "tasks.jsonl"), "\n".join(lines) + "\n")
        finally:
            if bar is not None:
                bar.close()
        manifest.update(stamp(dataclasses.asdict(config)), counts=counts, seconds=time.perf_counter() - t0)
        write_text_atomic(os.path.join(tmp, "manifest.json"), json.dumps(manifest, indent=2) + "\n")

    write_atomic(out_dir, build, folder=True)
    return manifest


def check_manifest(dataset_dir: str) -> None:
    """A dataset's ``manifest.json``, if it has one, is of this layout (``DatasetError`` if not)."""
    path = os.path.join(dataset_dir, "manifest.json")
    if not os.path.exists(path):
        return  # hand-made datasets (e.g. tests') have none
    try:
        with open(path) as f:
            m = json.load(f)
    except (OSError, ValueError) as e:
        raise DatasetError(f"--dataset: {path!r} is not readable JSON ({e.__class__.__name__})") from None
    # Manifests written before 'format' have the settings and counts of version 1.
    old = isinstance(m, dict) and "format" not in m and {"settings", "counts"} <= set(m)
    if not isinstance(m, dict) or m.get("format", DATASET_FORMAT if old else None) != DATASET_FORMAT:
        raise DatasetError(f"--dataset: {path!r} is not a {DATASET_FORMAT} manifest")
    if m.get("version", 1) != DATASET_VERSION:
        raise DatasetError(f"--dataset: {path!r} is version {m.get('version')!r} of the dataset layout; this "
                           f"vrrt_jax reads version {DATASET_VERSION} (make the dataset again)")


def load_tasks(dataset_dir: str, robots: Sequence[str] | None = None) -> list[Task]:
    """All tasks of a dataset folder (optionally only some robots); ``DatasetError``
    names the file and line of anything malformed."""
    if not os.path.isdir(dataset_dir):
        if os.path.exists(dataset_dir):
            raise DatasetError(f"--dataset: {dataset_dir!r} is a file, not a dataset folder")
        raise DatasetError(f"--dataset: folder {dataset_dir!r} does not exist")
    check_manifest(dataset_dir)
    tasks: list[Task] = []
    for name in sorted(os.listdir(dataset_dir)):
        path = os.path.join(dataset_dir, name, "tasks.jsonl")
        if (robots is None or name in robots) and os.path.isfile(path):
            try:
                with open(path) as f:
                    lines = f.readlines()
            except (OSError, UnicodeDecodeError) as e:
                raise DatasetError(f"--dataset: cannot read {path!r} ({e.__class__.__name__})") from None
            for i, line in enumerate(lines, 1):
                if not line.strip():
                    continue
                try:
                    t = Task.from_json(line)
                    if t.robot != name:
                        raise DatasetError(f"a task of robot {t.robot!r} in the folder of {name!r}")
                except DatasetError as e:
                    raise DatasetError(f"--dataset: {path!r} line {i}: {e}") from None
                tasks.append(t)
    if not tasks:
        raise DatasetError(f"--dataset: no tasks found in dataset folder {dataset_dir!r}")
    seen: set[str] = set()
    for t in tasks:
        if t.task_id in seen:
            raise DatasetError(f"--dataset: task id {t.task_id!r} appears twice in {dataset_dir!r}")
        seen.add(t.task_id)
    return tasks
