"""The Python API: plan toward a goal image with host-side checks and timings.

``Planner`` compiles once per (robot, image size, views, capacity, batch,
settings that change shapes) and then plans any number of problems::

    planner = Planner(get_robot("panda"), size=128)
    out = planner.plan(goal_rgb, scene=scene, seed=0)
    out.path, out.final_q, out.success   # success only when the true goal is known

Everything checked here raises ``ValueError`` subclasses with a message that
names the argument: a start outside the limits or in collision, goal images
of the wrong size or channel count, non-finite values, a checkpoint of
another robot.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax import program_store
from vrrt_jax.camera import Camera, scale_camera
from vrrt_jax.collision import make_checker, path_is_free
from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.models import load_shipped
from vrrt_jax.planning.progress import PlanBar
from vrrt_jax.metrics import SUCCESS_JOINT_ERROR, is_success  # noqa: F401  (api.SUCCESS_JOINT_ERROR kept)
from vrrt_jax.planning.refine import RefineConfig, refine_plan
from vrrt_jax.planning.validity import node_is_free, scene_validity
from vrrt_jax.planning.vrrt import (STOP_REASONS, PlannerConfig, PlannerParams, PlanResult, Problem, SearchState,
                                    advance_search, conclude_search, finish, make_problem, start_search)
from vrrt_jax.render.objective import downsample, planning_raster, visual_goal
from vrrt_jax.render.rasterize import RasterConfig
from vrrt_jax.robots import Robot
from vrrt_jax.scene import Scene


class PlanningError(ValueError):
    """A planning request is invalid (bad start, goal, scene...)."""


def _check_seed(seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise PlanningError(f"seed: expected an integer >= 0, got {seed!r}")


def _check_restarts(restarts) -> int:
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 0:
        raise PlanningError(f"restarts: expected an integer >= 0, got {restarts!r}")
    return int(restarts)


def _attempt_key(seed: int, attempt: int) -> jax.Array:
    """The search key of tree ``attempt`` (0: the plan's own, ``key(seed)``) of a plan with restarts."""
    key = jax.random.key(seed)
    return key if attempt == 0 else jax.random.fold_in(jax.random.fold_in(key, 0x7265), attempt)


def _final_path_free(checker, path, boxes, n_valid) -> jax.Array:
    """The host-side check of a finished path [C, d] (first ``n_valid`` points): every edge at 1 cm resolution."""
    return path_is_free(checker, path, boxes, 0.01, 0.0, n_valid)


def _conclude_and_finish(config: PlannerConfig, params: PlannerParams, state: SearchState, validity) -> PlanResult:
    return finish(config, params, conclude_search(config, params, state), validity)


def _refine_plan(config: PlannerConfig, refine: RefineConfig, params, result, objective, validity, key, periods):
    return refine_plan(config, params, refine, result, objective, validity, key, periods)


# The programs a plan runs, in order (a polish adds "refine"); the static arguments come first.
_PROGRAMS = {
    "start": jax.jit(start_search, static_argnums=0),
    "advance": jax.jit(advance_search, static_argnums=0),
    "finish": jax.jit(_conclude_and_finish, static_argnums=0),
    "path_free": jax.jit(_final_path_free),
    "refine": jax.jit(_refine_plan, static_argnums=(0, 1)),
}


@dataclasses.dataclass
class PlanOutput:
    """Host-side result of one plan.

    path: [T, d] shortcut path; raw_path: [T', d] tree path before shortcutting.
    final_q: [d]; final_loss: visual loss at final_q; path_length: rad.
    iterations, n_nodes, stop_reason: planner statistics.
    seconds: wall time of the call (compile_seconds: of the first call's compilation).
    mean_joint_error, success: set when ``true_goal`` is given.
    refinement: with ``Planner(refine_size=...)``: the tree node polished
      (``node``; the lowest full-size loss among the search's best nodes) and
      the search's own best (``search_best_node``, its full-size loss
      ``search_best_loss``), whether the polish at the
      goal's size was accepted, the full-size loss before and after, the
      largest joint change (rad), the sweep's largest joint move
      (``swept_move``, rad), the Adam runs (``descents``: 2 when the
      swept pose was polished too) and their loss evaluations
      (``evaluations``), whether it started from the node's look-alike
      turn nearest the start (``turned``; ``Robot.look_alike_turns``), its seconds (a re-extracted path's
      compilation included when ``node`` differs); its pose is then the
      path's last point and ``final_q``.
    result: the full ``PlanResult`` (tree and history, on the host).
    attempts: with restarts, one entry per tree grown (``Planner.plan``): its
      iterations, stop reason, loss (at the goal's size when polishing),
      final pose, and error and success when ``true_goal`` is given; the
      output is the entry marked ``chosen``. ``seconds`` counts them all.
    """

    path: np.ndarray
    raw_path: np.ndarray
    final_q: np.ndarray
    final_loss: float
    path_length: float
    iterations: int
    n_nodes: int
    stop_reason: str
    seconds: float
    compile_seconds: float
    path_collision_free: bool
    mean_joint_error: float | None = None
    success: bool | None = None
    refinement: dict | None = None
    result: Any = None
    attempts: list | None = None

    def summary(self) -> dict:
        keys = ("final_loss", "path_length", "iterations", "n_nodes", "stop_reason", "seconds", "compile_seconds",
                "path_collision_free", "mean_joint_error", "success", "refinement", "attempts")
        out = {k: getattr(self, k) for k in keys}
        out["final_q"] = [float(x) for x in self.final_q]
        out["path"] = [[float(x) for x in row] for row in self.path]
        return out


class Planner:
    """vRRT for one robot, image size and set of cameras, compiled once.

    Args:
      robot: the robot.
      gaussians: fitted ``RobotGaussians``; default: the shipped model.
      size: goal image size (square) when ``cameras`` is not given.
      cameras: the view(s) the goal images were taken from (default camera).
      config: static planner settings; params: default traced tunables.
      raster: rasterizer settings.
      n_slots: obstacle box slots of the collision model.
      refine_size: if given, goal images come at this size (a whole multiple of
        ``size``): the tree searches on their area-averaged ``size`` version
        and the best node is then polished on the full-size images
        (``vrrt_jax.planning.refine``; ``refine`` sets its steps).
      progress_every: with ``plan(..., progress=True)``, iterations between
        progress reports (default: 1 on the CPU, 10 on accelerators, where
        each report is a device-to-host sync). The search then runs in
        chunks of this many iterations (``advance_search``), the same
        program as without progress, and Ctrl-C stops it between two chunks.
      restarts: how many fresh trees ``plan`` may grow after one that the stop
        rule ended early (see ``plan``); 0, the default, is the paper's single tree.

    The programs (search start, search chunk, path, path check, polish) are
    compiled on first use (``compile``, or the first ``plan``); the polish's
    on a background thread while the search runs.
    """

    def __init__(self, robot: Robot, gaussians=None, *, size: int = 480, cameras: Camera | Sequence[Camera] | None = None,
                 config: PlannerConfig = PlannerConfig(), params: PlannerParams = PlannerParams(),
                 raster: RasterConfig | None = None, n_slots: int = 10, checker=None,
                 refine_size: int | None = None, refine: RefineConfig = RefineConfig(),
                 progress_every: int | None = None, restarts: int = 0):
        self.robot = robot
        self.restarts = _check_restarts(restarts)
        self.gaussians = load_shipped(robot) if gaussians is None else gaussians
        fitted_for = getattr(self.gaussians, "robot_name", None)
        if fitted_for and fitted_for != robot.name:
            raise PlanningError(f"gaussians: fitted for {fitted_for!r}, not {robot.name!r}")
        if cameras is None:
            cameras = [robot.camera(size)]
        self.cameras = [cameras] if isinstance(cameras, Camera) else list(cameras)
        self.size = (self.cameras[0].height, self.cameras[0].width)
        self.config = config
        self.params = params
        self.raster = raster or planning_raster(max(self.size))
        self.kinematics = make_kinematics(robot)
        self.checker = make_checker(robot, n_slots=n_slots) if checker is None else checker
        # Compiled programs by (name, static arguments, argument structure, shapes and dtypes), and the
        # programs being built in the background (the polish's, while the search runs), by the same keys.
        self._programs: dict[tuple, Any] = {}
        self._pending: dict[tuple, concurrent.futures.Future] = {}
        self._background: concurrent.futures.ThreadPoolExecutor | None = None
        if progress_every is None:
            progress_every = 1 if jax.default_backend() == "cpu" else 10
        if int(progress_every) < 1:
            raise ValueError(f"progress_every must be >= 1, got {progress_every}")
        self.progress_every = int(progress_every)
        self.refine_factor = None
        if refine_size is not None:
            factor = refine_size / max(self.size)
            if not (factor >= 1 and factor.is_integer()):
                raise PlanningError(f"refine_size: expected a whole multiple of the image size {max(self.size)}, "
                                    f"got {refine_size}")
            self.refine_factor = int(factor)
            self.refine_cameras = [scale_camera(c, self.refine_factor) for c in self.cameras]
            self.refine = refine
            # The polish starts from the look-alike of the best node nearest the start (``refine_plan``).
            self.look_alike_periods = (jnp.asarray(robot.look_alike_periods, jnp.float32)
                                       if robot.look_alike_turns else None)

    # ------------------------------------------------------------- checks
    def check_start(self, q_start, scene: Scene | None) -> np.ndarray:
        q = self.robot.check_q(self.robot.q_start if q_start is None else q_start, "start")
        validity = scene_validity(self.checker, scene, self.robot)
        if not bool(node_is_free(validity, jnp.asarray(q, jnp.float32))):
            raise PlanningError("start: the start configuration is in collision (with the scene or itself)")
        return q

    def problem(self, goal_rgb, *, q_start=None, scene: Scene | None = None, background=(1.0, 1.0, 1.0), mask=None,
                hint=None) -> Problem:
        """Build and validate a ``Problem`` (host side)."""
        if scene is not None and scene.robot != self.robot.name:
            raise PlanningError(f"scene: it is for {scene.robot!r}, not {self.robot.name!r}")
        q = self.check_start(q_start, scene)
        objective = visual_goal(self.gaussians, self.kinematics, self.cameras, goal_rgb, background=background, mask=mask,
                                raster=self.raster)
        if hint is not None:
            hint = self.robot.check_q(hint, "hint", within_limits=False)
        return make_problem(q, self.robot.lower, self.robot.upper, objective,
                            scene_validity(self.checker, scene, self.robot), hint)

    # ------------------------------------------------------------- plan
    def run(self, problem: Problem, *, seed: int = 0, params: PlannerParams | None = None,
            progress: bool = False, fine=None, attempt: int = 0) -> tuple[PlanResult, float, float]:
        """Plan a prepared problem: (device result, seconds, compile seconds).

        progress: show a live bar (stderr) over the iterations, with the best
        loss, the tree size and an ETA (see ``vrrt_jax.planning.progress``).
        fine: the full-size ``VisualGoal`` that ``refine_result`` will polish
          on; its programs are then compiled together with the plan's.
        attempt: which tree of a plan with restarts (its key; 0 is the plan's own).
        """
        _check_seed(seed)
        if fine is not None and self.refine_factor is None:
            raise PlanningError("fine: this Planner polishes nothing (no refine_size)")
        params = (self.params if params is None else params).as_arrays()
        key = _attempt_key(seed, attempt)
        limit = int(np.max(np.asarray(params.max_iterations)))
        bar = PlanBar(limit) if progress else contextlib.nullcontext()
        with bar:
            if progress and not self._programs:
                bar.compiling()
            programs, compile_s = self._compile(params, problem, key, fine)
            if progress:
                bar.started()
            t0 = time.perf_counter()
            state = programs["start"](params, problem, key)
            every = self.progress_every if progress else limit
            done = 0
            while done < limit:
                done = min(done + every, limit)
                state = programs["advance"](params, problem, state, jnp.asarray(done, jnp.int32))
                iterations = int(state.iteration)
                if progress:
                    bar.update(iterations, float(state.best_loss), int(state.tree.count))
                if iterations < done:  # a stop rule ended the chunk early
                    break
            result = jax.block_until_ready(programs["finish"](params, state, problem.validity))
            seconds = time.perf_counter() - t0
            if progress:
                bar.finish(int(result.iterations), float(result.final_loss), int(result.tree.count))
        return result, seconds, compile_s

    def static_args(self, name: str) -> tuple:
        """The static arguments of program ``name`` of ``_PROGRAMS`` (they come before the others)."""
        return (self.config, self.refine) if name == "refine" else () if name == "path_free" else (self.config,)

    def _program_key(self, name: str, args: tuple) -> tuple:
        leaves, treedef = jax.tree.flatten(args)
        return name, self.static_args(name), treedef, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves)

    def _program(self, name: str, args: tuple, pool=None, jobs=None):
        """Program ``name`` for ``args``, and its output shapes: from this Planner (waiting for it if it
        is being built in the background), else from the program store (``program_store``, when on),
        else traced here and compiled (on ``pool`` when given, the job appended to ``jobs``; the
        program is in ``self._programs`` once it is done) and stored.

        Returns (program key, the program or None while compiling, output shapes, whether it was new).
        """
        program_key = self._program_key(name, args)
        compiled = self._programs.get(program_key)
        if compiled is None and program_key in self._pending:
            self._pending.pop(program_key).result()  # (re-raises what went wrong there)
            compiled = self._programs[program_key]
            return program_key, compiled, compiled.out_info, True
        if compiled is not None:
            return program_key, compiled, compiled.out_info, False
        return self._build(program_key, name, args, pool, jobs)

    def _build(self, program_key: tuple, name: str, args: tuple, pool=None, jobs=None):
        """``_program``'s second half: the program from the store, else traced and compiled."""
        static = program_key[1]
        stored = program_store.key(name, static, args)  # None while the store is off
        compiled = program_store.load(stored, args)
        if compiled is not None:
            self._programs[program_key] = compiled
            return program_key, compiled, compiled.out_info, True
        lowered = _PROGRAMS[name].lower(*static, *args)

        def compile_program():
            self._programs[program_key] = c = lowered.compile()
            program_store.save(stored, c)
            return c

        if pool is None:
            return program_key, compile_program(), lowered.out_info, True
        jobs.append(pool.submit(compile_program))
        return program_key, None, lowered.out_info, True

    def _compile(self, params: PlannerParams, problem: Problem, key, fine=None) -> tuple[dict, float]:
        """The plan's programs, compiled if new, and the wall seconds; given ``fine``, the polish's program
        is built on a background thread (``refine_result`` waits for it).

        Programs not yet in this Planner are traced here in turn and compiled
        on worker threads as the next one is traced (XLA compiles a program on
        one thread, while tracing holds the GIL; see benchmarks/BENCHMARKS.md,
        compile cost).
        """
        t0 = time.perf_counter()
        # The programs' outputs live where the problem does; a shape without that sharding would be
        # lowered again when the call brings the real arrays.
        where = problem.q_start.sharding
        placed = lambda shapes: jax.tree.map(  # noqa: E731
            lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=where), shapes)
        keys, jobs, new = {}, [], False

        def get(name: str, *args):
            nonlocal new
            keys[name], _, out, fresh = self._program(name, args, pool, jobs)
            new |= fresh
            return placed(out)

        with concurrent.futures.ThreadPoolExecutor(max_workers=4, thread_name_prefix="vrrt-compile") as pool:
            state = get("start", params, problem, key)
            state = get("advance", params, problem, state, jax.ShapeDtypeStruct((), jnp.int32, sharding=where))
            out = get("finish", params, state, problem.validity)
            get("path_free", self.checker, out.path, problem.validity.boxes,
                jax.ShapeDtypeStruct((), jnp.int32, sharding=where))
            for job in jobs:
                job.result()
        if fine is not None:
            # The polish runs after the search: it is traced and compiled on a background thread while the
            # search runs (on the CPU the search keeps about one of two cores busy), and ``refine_result``
            # waits for it.
            args = (params, out, fine, problem.validity, key, self.look_alike_periods)
            k = self._program_key("refine", args)
            if k not in self._programs and k not in self._pending:
                if self._background is None:
                    self._background = concurrent.futures.ThreadPoolExecutor(
                        max_workers=1, thread_name_prefix="vrrt-background-compile")
                self._pending[k] = self._background.submit(self._build, k, "refine", args)
        return {name: self._programs[k] for name, k in keys.items()}, (time.perf_counter() - t0 if new else 0.0)

    def plan(self, goal_rgb, *, q_start=None, scene: Scene | None = None, seed: int = 0, background=(1.0, 1.0, 1.0),
             mask=None, hint=None, true_goal=None, params: PlannerParams | None = None,
             progress: bool = False, restarts: int | None = None) -> PlanOutput:
        """Plan from ``q_start`` (default: the robot's start) to the pose in ``goal_rgb``.

        goal_rgb: [H, W, 3] (one camera) or [V, H, W, 3] (several), in [0, 1].
        true_goal: the goal configuration if known, to report success.
        progress: a live progress bar on stderr (see ``run``).
        restarts: default the Planner's. When the stop rule ends a tree while at
          least ``2 * patience`` of ``max_iterations`` are left, a fresh tree
          (another key) searches with what is left, up to ``restarts`` times;
          the answer of lowest loss (at the goal's size when polishing) wins.
          A tree that stalls early sits in a basin that more iterations do not
          leave (BENCHMARKS.md, section 7); the budget is never exceeded.
        """
        _check_seed(seed)
        restarts = self.restarts if restarts is None else _check_restarts(restarts)
        params = self.params if params is None else params
        problem, fine = self._goal_problem(goal_rgb, q_start, scene, background, mask, hint)
        left, min_left = int(np.max(np.asarray(params.max_iterations))), 2 * int(np.max(np.asarray(params.patience)))
        outputs, seconds, compile_s = [], 0.0, 0.0
        for attempt in range(restarts + 1):
            tree_params = params if attempt == 0 else dataclasses.replace(params, max_iterations=left)
            result, s, c = self.run(problem, seed=seed, params=tree_params, progress=progress, fine=fine,
                                    attempt=attempt)
            refinement = None
            if fine is not None:
                refinement, result, c_r = self.refine_result(result, fine, problem, seed=seed, params=tree_params,
                                                             attempt=attempt)
                c, s = c + c_r, s + refinement["seconds"]
            seconds, compile_s = seconds + s, compile_s + c
            outputs.append(self.output(result, problem, s, c, true_goal, refinement))
            left -= outputs[-1].iterations
            if outputs[-1].stop_reason != "converged" or left < min_left:
                break
        if restarts == 0:
            return outputs[0]
        loss = [o.refinement["loss"] if o.refinement is not None else o.final_loss for o in outputs]
        chosen = int(np.argmin(loss))
        attempts = [dict(attempt=i, iterations=o.iterations, stop_reason=o.stop_reason, loss=loss[i],
                         final_q=[float(x) for x in o.final_q], seconds=o.seconds,
                         mean_joint_error=o.mean_joint_error, success=o.success, chosen=i == chosen)
                    for i, o in enumerate(outputs)]
        return dataclasses.replace(outputs[chosen], seconds=seconds, compile_seconds=compile_s, attempts=attempts)

    def _goal_problem(self, goal_rgb, q_start, scene, background, mask, hint) -> tuple[Problem, Any]:
        """The search's ``Problem`` and, with ``refine_size``, the full-size ``VisualGoal`` (else None)."""
        fine = None
        if self.refine_factor is not None:
            # Validate at the goal's size, then search on the area-averaged images.
            fine = visual_goal(self.gaussians, self.kinematics, self.refine_cameras, goal_rgb, background=background,
                               mask=mask)
            k = self.refine_factor
            goal_rgb, background = downsample(fine.goal_rgb, k), downsample(fine.background, k)
            mask = None if mask is None else downsample(fine.weight, k, channels=False)
        problem = self.problem(goal_rgb, q_start=q_start, scene=scene, background=background, mask=mask, hint=hint)
        return problem, fine

    def compile(self, *, params: PlannerParams | None = None, background: bool = False) -> float:
        """Compile what ``plan`` runs, on placeholder inputs of this Planner's shapes; returns the seconds.

        background: return once the search's programs are built and leave the polish's compiling on a
        background thread (``plan`` waits for it after the search, which it then overlaps).

        The compilation can then overlap other work (``vrrt demo`` builds its
        scene and goal image meanwhile, on another thread), and a later
        ``plan`` with ``params`` of the same shapes, with or without
        progress, starts searching at once. A goal ``mask`` (another
        objective structure) still compiles on first use.
        """
        cams = self.refine_cameras if self.refine_factor is not None else self.cameras
        shape = (cams[0].height, cams[0].width, 3)
        goal = np.ones(shape if len(cams) == 1 else (len(cams), *shape), np.float32)
        problem, fine = self._goal_problem(goal, None, None, (1.0, 1.0, 1.0), None, None)
        params = self.params if params is None else params
        t0 = time.perf_counter()
        _, seconds = self._compile(params.as_arrays(), problem, jax.random.key(0), fine)
        if not background and self._pending:
            for job in list(self._pending.values()):
                job.result()
            self._pending.clear()
            seconds = time.perf_counter() - t0
        return seconds

    def refine_result(self, result: PlanResult, fine, problem: Problem, *, seed: int = 0,
                      params: PlannerParams | None = None, attempt: int = 0) -> tuple[dict, PlanResult, float]:
        """Polish ``result`` on the full-size goal ``fine`` (a ``VisualGoal``): ``refine.refine_plan``.

        Returns the refinement's report, the refined result and compile seconds.
        """
        params = (self.params if params is None else params).as_arrays()
        key = jax.random.fold_in(_attempt_key(seed, attempt), 2)
        t0 = time.perf_counter()
        args = (params, result, fine, problem.validity, key, self.look_alike_periods)
        _, refine, _, new = self._program("refine", args)
        compile_s = time.perf_counter() - t0 if new else 0.0  # (``plan`` compiles it with the plan's programs)
        t0 = time.perf_counter()
        result, ref = jax.block_until_ready(refine(*args))
        seconds = time.perf_counter() - t0
        ref = jax.device_get(ref)
        report = dict(accepted=bool(ref.accepted), size=self.refine_cameras[0].height, node=int(ref.node),
                      search_best_node=int(ref.search_best_node), search_best_loss=float(ref.search_best_loss),
                      loss_before=float(ref.loss_before), loss=float(ref.loss), moved=float(ref.moved),
                      swept_move=float(ref.swept_move), descents=int(ref.descents),
                      evaluations=int(ref.evaluations), turned=bool(ref.turned), seconds=seconds)
        return report, result, compile_s

    def output(self, result: PlanResult, problem: Problem, seconds: float, compile_s: float, true_goal=None,
               refinement: dict | None = None) -> PlanOutput:
        r = jax.device_get(result)
        n = int(r.path_points)
        path = np.asarray(r.path[:n], np.float64)
        _, path_free, _, _ = self._program("path_free", (self.checker, result.path, problem.validity.boxes,
                                                         result.path_points))
        free = bool(path_free(self.checker, result.path, problem.validity.boxes, result.path_points))
        final_q = np.asarray(r.final_q, np.float64)
        if not np.all(np.isfinite(final_q)) or not np.isfinite(r.final_loss):
            raise RuntimeError("planner returned a non-finite result; please report this as a bug")
        out = PlanOutput(
            path=path,
            raw_path=np.asarray(r.raw_path[: int(r.raw_points)], np.float64),
            final_q=final_q,
            final_loss=float(r.final_loss),
            path_length=float(r.path_length),
            iterations=int(r.iterations),
            n_nodes=int(r.tree.count),
            stop_reason=STOP_REASONS[int(r.stop_reason)],
            seconds=seconds,
            compile_seconds=compile_s,
            path_collision_free=free,
            refinement=refinement,
            result=r,
        )
        if true_goal is not None:
            err = float(np.mean(np.abs(final_q - np.asarray(true_goal, np.float64))))
            out.mean_joint_error = err
            out.success = is_success(free, err)
        return out
