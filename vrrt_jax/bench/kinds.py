"""The benchmark's method kinds, a registry: what one batched problem of each kind plans.

A ``Method`` (``bench.methods``) is a kind plus settings. Everything that
depends on the kind is a field of its ``Kind`` in ``KINDS``: the setting
groups it reads, its per-iteration answer (what the anytime record keeps),
its explicit goal, and ``build``, which turns a method into the one-problem
``step`` that ``make_solve`` wraps (jit- and vmap-able; ``bench.executor``
batches and shards it). No other module dispatches on a kind's name.

Kinds:

* ``vrrt``: Visual-RRT (``planning.vrrt.plan``) on the visual objective,
  optionally polished on the goal at a larger size (``refine_plan``).
* ``dr_robot``: Adam on q from the start; the iterates are the path.
* ``prof_robot``: ``dr_robot`` plus the MJX signed-distance penalty and
  collision-checked smoothing.
* ``dr_robot_rrt_star``: Dr.Robot's final q as the explicit goal of RRT* on
  the vRRT tree machinery (``rrt_star_params``).
* ``rrt_star``: explicit-goal RRT* to the task's true goal.
* ``rrt_star_to``: explicit-goal RRT* to the final configuration another
  method (``Method.source``) recovered on the same task (paper Tab. S3).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from vrrt_jax.planning import baselines
from vrrt_jax.planning.refine import refine_plan
from vrrt_jax.planning.vrrt import GOAL_REACHED, Problem, make_problem, plan

if TYPE_CHECKING:  # (methods imports this module)
    from vrrt_jax.bench.methods import Method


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
    look_alike_periods: Any = None  # [d] the robot's look-alike turns for the polish (``refine_plan``); None: none


# step(problem, key, shared, item, params) -> Out, for one problem.
Step = Callable[[Problem, jax.Array, Shared, Item, Mapping[str, Any]], Out]


@dataclasses.dataclass(frozen=True)
class Kind:
    """One method kind.

    name: as in ``Method.kind``.
    groups: the setting groups it reads: "config" (``PlannerConfig``), "params"
      (vRRT's ``PlannerParams``), "descent" (``DescentParams``), "rrt" (its
      RRT* stage's ``PlannerParams``).
    trace: its answer after every iteration: "tree" (vRRT's best node; a
      record keeps the iterations where it changed), "iterates" (the descent
      iterate; kept whole when the stop rule is off) or None (RRT* has no
      answer before it reaches its goal).
    target: the explicit goal of its RRT* stage: "task" (the task's true
      goal), "source" (another method's answer, ``Method.source``), "stage"
      (its own first stage, Dr.Robot's estimate) or None (no explicit goal).
    descent_defaults: ``DescentParams`` fields it sets under the method's overrides.
    polish: whether its methods may polish their result (``Method.refine_factor``).
    build: ``build(method) -> Step``; raises ValueError for settings it cannot plan.
    """

    name: str
    groups: tuple[str, ...]
    trace: str | None
    target: str | None
    build: Callable[["Method"], Step]
    descent_defaults: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    polish: bool = False


def _zeros(problem: Problem) -> jax.Array:
    return jnp.zeros(problem.q_start.shape[-1:], jnp.float32)


def _no_trace(problem: Problem, length: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    d = problem.q_start.shape[-1]
    return jnp.zeros((length, d), jnp.float32), jnp.zeros((length,), jnp.float32), jnp.int32(0)


def _build_vrrt(method: "Method") -> Step:
    config = method.planner_config()
    refine = method.refine_config()
    trace_length = config.history_length + 1
    if int(method.planner_params().max_iterations) > config.history_length:
        raise ValueError(f"method {method.name!r}: max_iterations ({int(method.planner_params().max_iterations)}) "
                         f"exceeds history_length ({config.history_length}); the anytime record needs every "
                         "iteration: raise config.history_length")

    def step(problem, key, shared, item, params):
        r = plan(config, params["vrrt"], problem, key)
        # Row t: the best node after iteration t; row 0 the root (its loss is the tree's node 0).
        nodes = jnp.concatenate([jnp.zeros((1,), jnp.int32), r.history.best_node])
        losses = jnp.concatenate([r.tree.loss[:1], r.history.best_loss])
        trace = (r.tree.q[nodes], losses, jnp.minimum(r.iterations + 1, trace_length))
        ref = None
        if refine is not None:  # our extension: the polish on the larger goal image
            fine = dataclasses.replace(shared.fine[method.refine_factor], goal_rgb=item.goal_fine)
            r, ref = refine_plan(config, params["vrrt"], refine, r, fine, problem.validity, jax.random.fold_in(key, 2),
                                 shared.look_alike_periods)
        return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, r.iterations, r.stop_reason,
                   r.tree.count, jnp.asarray(False), _zeros(problem), *trace, ref)

    return step


def _descent(penalised: bool) -> Callable[["Method"], Step]:
    """The builder of Dr.Robot (``penalised`` False) or Prof.Robot (True: collision penalty and smoothing)."""

    def build(method: "Method") -> Step:
        max_steps = int(method.descent_params().max_iterations)

        def step(problem, key, shared, item, params):
            if penalised:
                r = baselines.prof_robot(problem, params["descent"], max_steps, key=key)
            else:
                r = baselines.dr_robot(problem, params["descent"], max_steps)
            return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, r.iterations, r.stop_reason,
                       r.path_points, jnp.asarray(False), _zeros(problem), r.iterates, r.losses, r.iterations + 1,
                       None)

        return step

    return build


def _build_dr_robot_rrt_star(method: "Method") -> Step:
    config = method.planner_config()
    max_steps = int(method.descent_params().max_iterations)

    def step(problem, key, shared, item, params):
        est = baselines.dr_robot(problem, params["descent"], max_steps)
        r = baselines.rrt_star(config, problem, est.final_q, key, params["rrt"])
        return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, est.iterations + r.iterations,
                   r.stop_reason, r.tree.count, r.stop_reason == GOAL_REACHED, est.final_q,
                   *_no_trace(problem, max_steps + 1), None)

    return step


def _build_rrt_star(method: "Method") -> Step:
    config = method.planner_config()
    trace_length = int(method.descent_params().max_iterations) + 1  # (a placeholder: RRT* records no trace)

    def step(problem, key, shared, item, params):
        r = baselines.rrt_star(config, problem, item.target, key, params["rrt"])
        return Out(r.final_q, r.path, r.path_points, r.path_length, r.final_loss, r.iterations, r.stop_reason,
                   r.tree.count, r.stop_reason == GOAL_REACHED, _zeros(problem), *_no_trace(problem, trace_length),
                   None)

    return step


KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("vrrt", ("config", "params"), trace="tree", target=None, build=_build_vrrt, polish=True),
    Kind("dr_robot", ("descent",), trace="iterates", target=None, build=_descent(penalised=False)),
    Kind("prof_robot", ("descent",), trace="iterates", target=None, build=_descent(penalised=True),
         descent_defaults={"collision_weight": 100.0}),
    Kind("dr_robot_rrt_star", ("config", "descent", "rrt"), trace=None, target="stage", build=_build_dr_robot_rrt_star),
    Kind("rrt_star", ("config", "rrt"), trace=None, target="task", build=_build_rrt_star),
    Kind("rrt_star_to", ("config", "rrt"), trace=None, target="source", build=_build_rrt_star),
)}


def kind_of(method: "Method") -> Kind:
    try:
        return KINDS[method.kind]
    except KeyError:
        raise ValueError(f"unknown method kind {method.kind!r}") from None


def make_solve(method: "Method") -> Callable:
    """``solve(shared, item, params) -> Out`` for one problem of ``method``'s kind."""
    step = kind_of(method).build(method)

    def solve(shared: Shared, item: Item, params) -> Out:
        objective = dataclasses.replace(shared.objective, goal_rgb=item.goal_rgb)
        validity = dataclasses.replace(shared.validity, boxes=item.boxes)
        problem = make_problem(shared.q_start, shared.lower, shared.upper, objective, validity, item.hint,
                               item.has_hint)
        return step(problem, jax.random.wrap_key_data(item.key), shared, item, params)

    return solve


def method_params(method: "Method") -> dict:
    """The traced parameters of ``method`` (as arrays, so they never recompile), by the groups its kind reads."""
    groups = kind_of(method).groups
    out = {}
    if "params" in groups:
        out["vrrt"] = method.planner_params().as_arrays()
    if "descent" in groups:
        p = method.descent_params()
        ints = ("patience", "max_iterations")
        out["descent"] = dataclasses.replace(p, **{
            f.name: jnp.asarray(getattr(p, f.name), jnp.int32 if f.name in ints else jnp.float32)
            for f in dataclasses.fields(p)})
    if "rrt" in groups:
        out["rrt"] = method.rrt_params().as_arrays()
    return out


def compile_key(method: "Method") -> tuple:
    """What forces a new compilation of a method's batched planner."""
    groups = kind_of(method).groups
    config = method.planner_config() if "config" in groups else None
    steps = int(method.descent_params().max_iterations) if "descent" in groups else None
    return (method.kind, config, steps, method.refine_factor, method.refine_config())
