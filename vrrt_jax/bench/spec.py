"""What ``vrrt bench run`` plans: the ``RunSpec`` and the dataset tasks it selects.

``RunSpec.check`` and ``select_tasks`` refuse a bad run (unknown filters,
missing goal images or scenes, a bad method setting, raster override or
checkpoint) before anything is compiled or written.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Mapping, Sequence

from vrrt_jax.bench.dataset import MOTION, POSE, Task, load_tasks
from vrrt_jax.bench.methods import Method
from vrrt_jax.render import checkpoint
from vrrt_jax.render.objective import planning_raster
from vrrt_jax.robots import get_robot
from vrrt_jax.scene import Scene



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
            if m.source is not None and m.source in names and names.index(m.source) > names.index(m.name):
                raise ValueError(f"--methods: {m.name} needs {m.source}'s results; list {m.source} first")
        try:
            planning_raster(self.size or 480, **self.raster)
        except (TypeError, ValueError) as e:
            raise ValueError(f"--raster: {e}") from None
        for robot, path in self.models.items():
            try:
                checkpoint.load(path, robot)
            except ValueError as e:
                raise ValueError(f"--model: {e}") from None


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
