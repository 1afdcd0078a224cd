"""Visual-RRT: tree search steered by random sampling and visual gradients.

One planning iteration expands a batch of ``B`` parents (paper Sec. 3):

* a share ``explore_ratio`` of the slots *explores*: a target is drawn either
  around a frontier node (uniform in a ball of radius ``rho``) or uniformly in
  the joint limits, the nearest node steers ``step_size`` toward it, and the
  child starts from a zero optimizer state. With ``joint_jumps`` > 0 (our
  extension, off by default) that many of these slots instead move one
  joint of a frontier node, drawn at random, to a random value up to
  ``jump_radius`` away, over an edge checked at ``jump_points`` points;
* the other slots *exploit*: the parent (a frontier node, or the node nearest
  to a uniform sample) takes one optimizer step on its cached visual gradient,
  and the child inherits the updated state (inertial gradient expansion).
  That step is deterministic, so with ``exploit_once`` (default) a node takes
  it once: exploiting slots draw from the frontier of nodes not yet
  exploited, and a slot that would repeat a step explores around its parent;
  with a configuration hint, a share ``hint_ratio`` of them instead steers a
  frontier node toward the hint (paper Tab. 5; with the goal configuration as
  objective and hint this is RRT's goal bias);
* in every slot the parent comes from the frontier with probability
  ``frontier_ratio`` (ranks from the truncated geometric distribution).

Children within the limits whose node and edge are collision-free get their
loss and gradient computed once (cached for their own children), are attached
RRT*-style to the cheapest free neighbour, rewire their neighbours, and are
appended to the tree. Planning stops when the search has stalled
(``planning.stopping``: by default the best loss improved by less than the
fraction ``stop_tolerance`` over ``patience`` iterations), at
``max_iterations``, or when the tree is full. The path to the best node is
then shortcut.

Shapes are fixed by ``PlannerConfig`` (static); every number in
``PlannerParams`` is traced, so a parameter sweep compiles once.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from vrrt_jax.planning import frontier as frontier_lib
from vrrt_jax.planning import optimizers
from vrrt_jax.planning import progress as progress_lib
from vrrt_jax.planning import stopping
from vrrt_jax.planning.rrt_star import choose_parents, long_segment_free, neighbours, rewire, segment_free
from vrrt_jax.planning.shortcut import path_length, shortcut
from vrrt_jax.planning.tree import EXPLOIT, EXPLORE, HINT, Tree, init_tree, insert, nearest, path_to

# Why planning stopped (``PlanResult.stop_reason``).
CONVERGED, MAX_ITERATIONS, CAPACITY, GOAL_REACHED = 0, 1, 2, 3
STOP_REASONS = ("converged", "max_iterations", "capacity", "goal_reached")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Static settings: they fix array shapes or code paths (changing one recompiles).

    capacity: maximum number of tree nodes.
    batch_size: expansions per iteration (the paper's 32).
    frontier_size: M, the number of lowest-loss nodes in the frontier.
    frontier_strategy: "geometric" (paper), "uniform" or "topk" (Tab. S1).
    frontier_candidates: 0 (paper): the frontier is the ``frontier_size``
      lowest-loss nodes. K > 0: a separated frontier (our extension,
      ``planning.frontier``) drawn from the K lowest-loss nodes, with
      ``PlannerParams.frontier_separation``.
    optimizer: inherited optimizer state, one of ``optimizers.OPTIMIZERS``.
    edge_points: configurations checked per tree edge (ends included);
      with ``edge_resolution`` this bounds the longest edge accepted.
    rewire_neighbours: K for RRT* parent choice and rewiring; 0 turns it off.
    shortcut_attempts, shortcut_points, shortcut_chunks: path shortcutting
      budget: a shortcut segment is checked in up to ``shortcut_chunks``
      chunks of ``shortcut_points`` configurations (with ``edge_resolution``
      this bounds the longest shortcut: 16 x 63 x 0.01 = 10 rad per joint by
      default). 1 is the rule before 2026-12-23: one chunk, so no shortcut
      could replace a stretch in which a joint moves more than 0.63 rad,
      which kept most of a long path's detours (``benchmarks/BENCHMARKS.md``,
      section 10).
    history_length: iterations recorded in ``PlanResult.history``.
    progress_every: report (iteration, best loss, tree size) to the host every
      this many iterations through ``planning.progress`` (a
      ``jax.debug.callback``); 0, the default, compiles no callback at all.
    exploit_once: a node takes its inertial gradient step once. The step is
      deterministic (the node's cached gradient and inherited optimizer
      state), so a second one only duplicates the first child (without the
      rule most of a tree and its frontier were duplicates: ``benchmarks/BENCHMARKS.md``, section 12).
      Exploiting slots then draw their parent from the frontier of nodes not
      yet exploited, and a slot whose parent was exploited already (a
      nearest-node parent, or one drawn twice in a batch) explores around it
      instead. The paper does not say; False gives the plain rule.
    joint_jumps: J, exploring slots per iteration that *jump* (our extension;
      0, the paper's: none): the child is a frontier node (drawn like the
      other frontier parents) with one random joint moved to a value uniform
      within ``PlannerParams.jump_radius`` of it and the limits, attached to
      it by one straight edge. A pose that looks like the goal except for one
      joint (most often a wrist a quarter or half turn off:
      ``benchmarks/BENCHMARKS.md``, section 10) is a local minimum of the
      image loss that steps of ``step_size`` toward targets in the ball of
      radius ``rho``, which move each joint by about ``rho / sqrt(d)``, rarely
      leave; a jump samples the loss along that joint in one node.
    jump_points: configurations checked along a jump's edge (ends
      included); with ``edge_resolution`` this bounds the longest jump
      accepted (the default, 316 at 0.01 rad, is 3.15 rad).
    render_chunk: render the ``batch_size`` new nodes of an iteration this
      many at a time (``lax.map``) instead of all at once (0). Bounds memory:
      at 480² the 32 x 32 renders of 32 problems planned at once need 86 GiB,
      more than an H100 has. None, the default, picks by backend at trace
      time: 1 on the CPU, where a vmapped render runs every image to the
      slowest one's chunk count and out of cache (one at a time is faster:
      ``benchmarks/BENCHMARKS.md``, section 12), 0 elsewhere.
    """

    capacity: int = 4096
    batch_size: int = 32
    frontier_size: int = 200
    frontier_strategy: str = "geometric"
    frontier_candidates: int = 0
    optimizer: str = "adam"
    edge_points: int = 13
    rewire_neighbours: int = 8
    shortcut_attempts: int = 100
    shortcut_points: int = 64
    shortcut_chunks: int = 16
    history_length: int = 2048
    progress_every: int = 0
    exploit_once: bool = True
    joint_jumps: int = 0
    jump_points: int = 316
    render_chunk: int | None = None

    def __post_init__(self):
        if self.frontier_strategy not in frontier_lib.FRONTIER_STRATEGIES:
            raise ValueError(f"frontier_strategy: {self.frontier_strategy!r} is not one of {frontier_lib.FRONTIER_STRATEGIES}")
        if self.optimizer not in optimizers.OPTIMIZERS:
            raise ValueError(f"optimizer: {self.optimizer!r} is not one of {optimizers.OPTIMIZERS}")
        for name in ("capacity", "batch_size", "frontier_size", "edge_points", "shortcut_points", "history_length"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.capacity < self.batch_size + 1:
            raise ValueError(f"capacity ({self.capacity}) must exceed batch_size ({self.batch_size})")
        if self.shortcut_chunks < 1:
            raise ValueError(f"shortcut_chunks must be at least 1, got {self.shortcut_chunks}")
        if self.edge_points < 2 or self.shortcut_points < 2:
            raise ValueError("edge_points and shortcut_points must be at least 2")
        if not 0 <= self.joint_jumps <= self.batch_size:
            raise ValueError(f"joint_jumps must be in [0, batch_size={self.batch_size}] (0: none), got {self.joint_jumps}")
        if self.frontier_candidates < 0:
            raise ValueError(f"frontier_candidates must be >= 0 (0: the paper's frontier), got {self.frontier_candidates}")
        if self.progress_every < 0:
            raise ValueError(f"progress_every must be >= 0 (0: no progress reports), got {self.progress_every}")
        if self.render_chunk is not None and not 0 <= self.render_chunk <= self.batch_size:
            raise ValueError(f"render_chunk must be None (by backend) or in [0, batch_size={self.batch_size}] "
                             f"(0: all at once), got {self.render_chunk}")

    def resolved_render_chunk(self) -> int:
        """``render_chunk``, with None resolved for the default backend (1 on the CPU, else 0)."""
        if self.render_chunk is not None:
            return self.render_chunk
        return 1 if jax.default_backend() == "cpu" else 0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlannerParams:
    """Traced tunables (paper defaults). Scalars or 0-d arrays; vmap-able for sweeps.

    step_size: epsilon, random steering step (rad).
    alpha: visual-gradient step size.
    explore_ratio: r, share of slots that explore.
    frontier_ratio: eta, probability a parent comes from the frontier.
    kappa: truncated-geometric bias toward low-loss frontier ranks.
    rho: radius of the exploration ball around frontier nodes (rad).
    beta1, beta2, momentum, opt_eps: optimizer hyperparameters.
    top_k: K for the "topk" frontier strategy.
    frontier_separation: with ``PlannerConfig.frontier_candidates`` > 0, the
      least C-space distance (rad) from a frontier node to any better
      candidate (0: the plain frontier).
    jump_radius: with ``PlannerConfig.joint_jumps`` > 0, the largest move of
      a jump's joint (rad).
    hint_ratio: share of exploiting slots steered toward the hint (if given).
    rewire_radius: RRT* neighbourhood radius (rad).
    edge_resolution: largest per-joint gap between edge checks (rad).
    stop_tolerance, patience, relative_stop: the stop rule
      (``planning.stopping``). With ``relative_stop`` (default) planning stops
      once the best loss improved by less than the fraction ``stop_tolerance``
      over ``patience`` iterations; without it, once it changed by less than
      ``stop_tolerance`` (loss units) in each of ``patience`` consecutive
      iterations (the paper's rule: ``stopping.PAPER_STOP``). The default,
      3e-4 over 100, is the soonest-stopping rule that kept every success of
      the GPU tuning run (``benchmarks/results/stop_rule_gpu_240_tune.md``).
    goal_loss: stop as soon as the best loss is at most this (-inf: never).
    max_iterations: iteration limit.
    """

    step_size: Any = 0.04
    alpha: Any = 0.04
    explore_ratio: Any = 0.3
    frontier_ratio: Any = 0.7
    kappa: Any = 0.9
    rho: Any = 0.7
    beta1: Any = 0.9
    beta2: Any = 0.9
    momentum: Any = 0.9
    opt_eps: Any = 1e-8
    top_k: Any = 10
    frontier_separation: Any = 0.0
    jump_radius: Any = 3.14159
    hint_ratio: Any = 0.0
    rewire_radius: Any = 0.15
    edge_resolution: Any = 0.01
    stop_tolerance: Any = 3e-4
    patience: Any = 100
    relative_stop: Any = True
    goal_loss: Any = -float("inf")
    max_iterations: Any = 1000

    def as_arrays(self) -> "PlannerParams":
        """Every field as a JAX array of its natural dtype (ints stay ints)."""
        ints = {"top_k", "patience", "max_iterations"}
        bools = {"relative_stop"}
        return PlannerParams(
            **{
                f.name: jnp.asarray(getattr(self, f.name),
                                    bool if f.name in bools else jnp.int32 if f.name in ints else jnp.float32)
                for f in dataclasses.fields(self)
            }
        )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """One planning problem (all traced: vmap over problems).

    q_start: [d] start configuration.
    lower, upper: [d] joint limits.
    objective: a pytree with ``value_and_grad(q [d]) -> (loss [], grad [d])``.
    validity: a pytree with ``node_free(q [d]) -> bool`` (collision and limits).
    hint: [d] an optional noisy goal configuration.
    has_hint: [] bool, whether ``hint`` is used.
    """

    q_start: jax.Array
    lower: jax.Array
    upper: jax.Array
    objective: Any
    validity: Any
    hint: jax.Array
    has_hint: jax.Array


def make_problem(q_start, lower, upper, objective, validity, hint=None, has_hint=None) -> Problem:
    """A ``Problem`` with a float32 start [d], limits [d] and hint [d].

    No ``hint``: zeros, unused. ``has_hint`` (a bool, traced or not) says whether
    ``hint`` is used when it is given as an array that is sometimes a placeholder
    (the benchmark's batched problems); by default, whether a hint was given.
    """
    q_start = jnp.asarray(q_start, jnp.float32)
    used = jnp.asarray(hint is not None if has_hint is None else has_hint)
    hint = jnp.zeros_like(q_start) if hint is None else jnp.asarray(hint, jnp.float32)
    return Problem(q_start, jnp.asarray(lower, jnp.float32), jnp.asarray(upper, jnp.float32), objective, validity,
                   hint, used)


class History(NamedTuple):
    """Per-iteration records [history_length] (rows past ``iterations`` are padding)."""

    best_loss: jax.Array
    best_node: jax.Array  # index of the best node after the iteration
    tree_size: jax.Array
    explored: jax.Array  # nodes added by exploration this iteration
    exploited: jax.Array  # nodes added by gradient steps (and hints)
    rewired: jax.Array


class PlanResult(NamedTuple):
    """What ``plan`` returns.

    path: [C, d] shortcut path from the start to the best node, padded by
      repeating its last row; ``path_points`` rows are valid.
    raw_path: [C, d] the tree path before shortcutting; ``raw_points`` rows valid.
    path_length: [] C-space length of ``path`` (rad).
    final_q: [d] the best node. final_loss: [] its visual loss.
    best_node: [] its index. iterations: [] iterations run.
    stop_reason: [] index into ``STOP_REASONS``.
    tree: the final ``Tree``. history: per-iteration ``History``.
    """

    path: jax.Array
    path_points: jax.Array
    raw_path: jax.Array
    raw_points: jax.Array
    path_length: jax.Array
    final_q: jax.Array
    final_loss: jax.Array
    best_node: jax.Array
    iterations: jax.Array
    stop_reason: jax.Array
    tree: Tree
    history: History


class SearchState(NamedTuple):
    """A search between iterations: what ``start_search`` makes and ``advance_search`` grows.

    tree: the ``Tree``. key: the PRNG key of the next iteration.
    iteration: [] iterations run. best_loss: [] the best node's loss.
    stall: the stop rule's state. history: per-iteration ``History``.
    rooted: [] bool, the root's loss and gradient are known (after the first trip).
    """

    tree: Tree
    key: jax.Array
    iteration: jax.Array
    best_loss: jax.Array
    stall: stopping.Stall
    history: History
    rooted: jax.Array


def _uniform_in_ball(key, shape_b: int, d: int, radius):
    k1, k2 = jax.random.split(key)
    direction = jax.random.normal(k1, (shape_b, d))
    direction = direction / jnp.maximum(jnp.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
    r = radius * jax.random.uniform(k2, (shape_b, 1)) ** (1.0 / d)
    return direction * r


def steer(q_from: jax.Array, q_to: jax.Array, step) -> jax.Array:
    """Move from ``q_from`` toward ``q_to`` by at most ``step`` (rad, Euclidean)."""
    delta = q_to - q_from
    dist = jnp.linalg.norm(delta, axis=-1, keepdims=True)
    safe = jnp.maximum(dist, 1e-12)
    return jnp.where(dist > step, q_from + delta * (step / safe), q_to)


def _expand(config: PlannerConfig, params: PlannerParams, problem: Problem, tree: Tree, key: jax.Array):
    """Propose one batch of children: (q [B, d], parent [B], opt_state [B], kind [B]).

    With ``config.joint_jumps`` = J > 0, the first J slots are jumps (their edges need the long check).
    """
    B = config.batch_size
    d = problem.q_start.shape[-1]
    keys = jax.random.split(key, 6)
    separated = dict(candidates=config.frontier_candidates, separation=params.frontier_separation)
    front_idx, m = frontier_lib.frontier(tree, config.frontier_size, **separated)
    rank = frontier_lib.sample_ranks(keys[0], config.frontier_strategy, params.kappa, m, params.top_k, (B,))
    front_node = front_idx[rank]
    from_frontier = jax.random.uniform(keys[1], (B,)) < params.frontier_ratio
    q_rand = jax.random.uniform(keys[2], (B, d), minval=problem.lower, maxval=problem.upper)
    slot = jnp.arange(B)
    explores = slot < jnp.round(params.explore_ratio * B)

    # Exploration: random steering toward a local or global target.
    local = tree.q[front_node] + _uniform_in_ball(keys[3], B, d, params.rho)
    target = jnp.where(from_frontier[:, None], local, q_rand)
    p_explore = nearest(tree, target)
    q_explore = steer(tree.q[p_explore], target, params.step_size)

    # Exploitation: inertial gradient step from the parent's cached gradient.
    exploit_front = front_node
    k_open, k_around = jax.random.split(keys[5])
    if config.exploit_once:
        exploited = exploited_nodes(tree)
        open_idx, m_open = frontier_lib.frontier(tree, config.frontier_size, exclude=exploited, **separated)
        open_rank = frontier_lib.sample_ranks(k_open, config.frontier_strategy, params.kappa, jnp.maximum(m_open, 1),
                                              params.top_k, (B,))
        exploit_front = jnp.where(m_open > 0, open_idx[open_rank], front_node)
    p_exploit = jnp.where(from_frontier, exploit_front, nearest(tree, q_rand))
    parent_state = jax.tree.map(lambda x: x[p_exploit], tree.opt_state)
    q_exploit, state_exploit = jax.vmap(lambda s, g, q: optimizers.step(config.optimizer, params, s, g, q))(
        parent_state, tree.grad[p_exploit], tree.q[p_exploit]
    )
    hints = (~explores) & problem.has_hint & (jax.random.uniform(keys[4], (B,)) < params.hint_ratio)
    q_hint = steer(tree.q[front_node], jnp.broadcast_to(problem.hint, (B, d)), params.step_size)
    exploits = ~explores & ~hints
    if config.exploit_once:
        # A second step from the same node would repeat its first child: explore around it instead.
        earlier = (p_exploit[:, None] == p_exploit[None, :]) & exploits[None, :] & (slot[None, :] < slot[:, None])
        repeat = exploits & (exploited[p_exploit] | jnp.any(earlier, axis=1))
        around = steer(tree.q[p_exploit], tree.q[p_exploit] + _uniform_in_ball(k_around, B, d, params.rho), params.step_size)
        q_explore = jnp.where(repeat[:, None], around, q_explore)
        p_explore = jnp.where(repeat, p_exploit, p_explore)
        explores = explores | repeat
        exploits = exploits & ~repeat

    q_new = jnp.where(explores[:, None], q_explore, jnp.where(hints[:, None], q_hint, q_exploit))
    parent = jnp.where(explores, p_explore, jnp.where(hints, front_node, p_exploit))
    if config.joint_jumps > 0:
        J = config.joint_jumps
        q_jump = joint_jump(jax.random.fold_in(key, 7), tree.q[front_node[:J]], problem.lower, problem.upper,
                            params.jump_radius)
        q_new = q_new.at[:J].set(q_jump)
        parent = parent.at[:J].set(front_node[:J])
        explores = explores.at[:J].set(True)
        exploits = exploits.at[:J].set(False)
        hints = hints.at[:J].set(False)
    zero = optimizers.zero_like_batch(config.optimizer, params, q_new)
    state = optimizers.select_state(~exploits, zero, state_exploit)
    kind = jnp.where(explores, EXPLORE, jnp.where(hints, HINT, EXPLOIT)).astype(jnp.int32)
    return q_new, parent, state, kind


def joint_jump(key: jax.Array, q: jax.Array, lower: jax.Array, upper: jax.Array, radius) -> jax.Array:
    """[J, d]: each row of ``q`` [J, d] with one random joint moved to a value uniform in
    [q - radius, q + radius] within the limits [d]."""
    J, d = q.shape
    k_joint, k_value = jax.random.split(key)
    joint = jax.random.randint(k_joint, (J,), 0, d)
    row = jnp.arange(J)
    lo = jnp.maximum(lower[joint], q[row, joint] - radius)
    hi = jnp.minimum(upper[joint], q[row, joint] + radius)
    value = lo + (hi - lo) * jax.random.uniform(k_value, (J,))
    return q.at[row, joint].set(value)


def exploited_nodes(tree: Tree) -> jax.Array:
    """[C] bool: nodes that already have an exploitation child (a node made by their gradient step)."""
    made = tree.valid & (tree.kind == EXPLOIT)
    return jnp.zeros(tree.capacity, bool).at[jnp.where(made, tree.origin, tree.capacity)].set(True, mode="drop")


def _iteration(config: PlannerConfig, params: PlannerParams, problem: Problem, carry: SearchState) -> SearchState:
    """One trip of the planning loop.

    The first trip only renders the root (``carry.rooted`` is False): the
    objective and the edge check each appear once in the compiled loop body,
    which keeps the program, and its compile time, smaller than a separate
    root render before the loop would.
    """
    tree = carry.tree
    key, k_expand = jax.random.split(carry.key)
    q_new, parent, state, kind = _expand(config, params, problem, tree, k_expand)

    node_free = problem.validity.node_free
    edge_free = jax.vmap(lambda a, b: segment_free(node_free, a, b, config.edge_points, params.edge_resolution))
    in_limits = jnp.all((q_new >= problem.lower) & (q_new <= problem.upper), axis=-1)
    moved = jnp.linalg.norm(q_new - tree.q[parent], axis=-1) > 1e-7
    finite = jnp.all(jnp.isfinite(q_new), axis=-1)
    safe_q = jnp.where(finite[:, None], q_new, tree.q[parent])

    # Every edge of the trip in one check: [B, 1 + K] (the parent's, then the K rewiring neighbours').
    starts = tree.q[parent][:, None, :]
    if config.rewire_neighbours > 0:
        nb_idx, nb_dist, usable = neighbours(tree, safe_q, config.rewire_neighbours, params.rewire_radius)
        starts = jnp.concatenate([starts, tree.q[nb_idx]], axis=1)
    edges_free = jax.vmap(edge_free)(starts, jnp.broadcast_to(safe_q[:, None, :], starts.shape))
    parent_edge_free = edges_free[:, 0]
    if config.joint_jumps > 0:  # the jumps' long edges, checked at jump_points points
        J = config.joint_jumps
        jump_free = jax.vmap(lambda a, b: segment_free(node_free, a, b, config.jump_points, params.edge_resolution))(
            tree.q[parent[:J]], safe_q[:J])
        parent_edge_free = parent_edge_free.at[:J].set(jump_free)
    keep = in_limits & moved & finite & parent_edge_free

    q_eval = jnp.where(carry.rooted, safe_q, tree.q[0])
    render_chunk = config.resolved_render_chunk()
    if 0 < render_chunk < config.batch_size:
        loss, grad = jax.lax.map(problem.objective.value_and_grad, q_eval, batch_size=render_chunk)
    else:
        loss, grad = jax.vmap(problem.objective.value_and_grad)(q_eval)
    keep = keep & jnp.isfinite(loss) & jnp.all(jnp.isfinite(grad), axis=-1)

    origin = parent
    if config.rewire_neighbours > 0:
        nb_free = usable & edges_free[:, 1:]
        parent = choose_parents(tree, safe_q, parent, nb_idx, nb_dist, nb_free)

    tree, new_index = insert(tree, keep, safe_q, parent, origin, loss, grad, state, kind, carry.iteration + 1)

    n_rewired = jnp.zeros((), jnp.int32)
    if config.rewire_neighbours > 0:
        tree, n_rewired = rewire(tree, new_index, nb_idx, nb_dist, nb_free)

    best_node = jnp.argmin(jnp.where(tree.valid, tree.loss, jnp.inf)).astype(jnp.int32)
    best = tree.loss[best_node]
    stall = stopping.update(carry.stall, best, params.stop_tolerance, params.relative_stop)
    added = new_index >= 0
    h = carry.history
    i = carry.iteration
    history = History(
        best_loss=h.best_loss.at[i].set(best, mode="drop"),
        best_node=h.best_node.at[i].set(best_node, mode="drop"),
        tree_size=h.tree_size.at[i].set(tree.count, mode="drop"),
        explored=h.explored.at[i].set(jnp.sum(added & (kind == EXPLORE)), mode="drop"),
        exploited=h.exploited.at[i].set(jnp.sum(added & (kind != EXPLORE)), mode="drop"),
        rewired=h.rewired.at[i].set(n_rewired.astype(jnp.int32), mode="drop"),
    )
    progress_lib.emit(config.progress_every, jnp.where(carry.rooted, i + 1, 0), best, tree.count)
    grown = SearchState(tree, key, i + 1, best, stall, history, jnp.ones((), bool))
    root_tree = carry.tree._replace(loss=carry.tree.loss.at[0].set(loss[0]), grad=carry.tree.grad.at[0].set(grad[0]))
    rooted = carry._replace(tree=root_tree, best_loss=loss[0], rooted=jnp.ones((), bool),
                            stall=stopping.update(carry.stall, loss[0], params.stop_tolerance, params.relative_stop))
    return jax.tree.map(lambda g, r: jnp.where(carry.rooted, g, r), grown, rooted)


class Search(NamedTuple):
    """What ``search`` returns: the grown tree and how the loop ended.

    tree: the final ``Tree``. best_node: [] its lowest-loss node.
    iterations: [] iterations run. stop_reason: [] index into ``STOP_REASONS``.
    history: per-iteration ``History``. key: the loop's last PRNG key (the
    path's shortcutting draws from it).
    """

    tree: Tree
    best_node: jax.Array
    iterations: jax.Array
    stop_reason: jax.Array
    history: History
    key: jax.Array


def start_search(config: PlannerConfig, params: PlannerParams, problem: Problem, key: jax.Array) -> SearchState:
    """A tree holding only ``problem.q_start``; the root's loss comes from the first iteration."""
    params = params.as_arrays()
    q0 = problem.q_start.astype(jnp.float32)
    tree = init_tree(config.capacity, q0, jnp.inf, jnp.zeros_like(q0), optimizers.init_state(config.optimizer, params, q0))
    H = config.history_length
    history = History(
        best_loss=jnp.full((H,), jnp.nan, jnp.float32),
        best_node=jnp.zeros((H,), jnp.int32),
        tree_size=jnp.zeros((H,), jnp.int32),
        explored=jnp.zeros((H,), jnp.int32),
        exploited=jnp.zeros((H,), jnp.int32),
        rewired=jnp.zeros((H,), jnp.int32),
    )
    return SearchState(tree, key, jnp.zeros((), jnp.int32), jnp.full((), jnp.inf, jnp.float32), stopping.init(),
                       history, jnp.zeros((), bool))


def search_running(config: PlannerConfig, params: PlannerParams, state: SearchState) -> jax.Array:
    """[] bool: no stop rule has fired (the goal loss, the stall rule, the iteration limit, a full tree)."""
    params = params.as_arrays()
    return ~state.rooted | (
        (state.iteration < params.max_iterations)
        & (state.stall.count < params.patience)
        & (state.best_loss > params.goal_loss)
        & (state.tree.count + config.batch_size <= config.capacity)
    )


def advance_search(config: PlannerConfig, params: PlannerParams, problem: Problem, state: SearchState,
                   until: jax.Array) -> SearchState:
    """Run iterations while the search runs and fewer than ``until`` (traced) have been run.

    ``Planner`` calls it in chunks to report progress between them (and to
    be interruptible); ``search`` calls it once with the iteration limit.
    """
    params = params.as_arrays()
    return jax.lax.while_loop(
        lambda s: search_running(config, params, s) & ((s.iteration < until) | ~s.rooted),
        lambda s: _iteration(config, params, problem, s), state)


def conclude_search(config: PlannerConfig, params: PlannerParams, state: SearchState) -> Search:
    """The ``Search`` of a stopped (or interrupted) state: its best node and why it stopped."""
    params = params.as_arrays()
    tree = state.tree
    stop_reason = jnp.select(
        [state.best_loss <= params.goal_loss, state.stall.count >= params.patience, state.iteration >= params.max_iterations],
        [GOAL_REACHED, CONVERGED, MAX_ITERATIONS],
        CAPACITY,
    ).astype(jnp.int32)
    best_node = jnp.argmin(jnp.where(tree.valid, tree.loss, jnp.inf)).astype(jnp.int32)
    return Search(tree, best_node, state.iteration, stop_reason, state.history, state.key)


def search(config: PlannerConfig, params: PlannerParams, problem: Problem, key: jax.Array) -> Search:
    """Grow a vRRT tree from ``problem.q_start`` until the stop rule, the iteration limit or a full tree.

    The first half of ``plan``; ``finish`` is the second. Pure and jit-able
    with ``config`` static: ``start_search``, one ``advance_search`` to the
    iteration limit, ``conclude_search``.
    """
    params = params.as_arrays()
    state = start_search(config, params, problem, key)
    state = advance_search(config, params, problem, state, params.max_iterations)
    return conclude_search(config, params, state)


def finish(config: PlannerConfig, params: PlannerParams, found: Search, validity) -> PlanResult:
    """The path to ``found``'s best node, shortcut inside ``validity``: the second half of ``plan``.

    A program of its own in ``Planner`` (compiled beside the search's, on
    another thread: XLA compiles one program on one core).
    """
    tree, best_node = found.tree, found.best_node
    path, points, raw_path, raw_points = extract_path(config, params, tree, best_node, validity,
                                                      jax.random.fold_in(found.key, 1))
    return PlanResult(
        path=path,
        path_points=points,
        raw_path=raw_path,
        raw_points=raw_points,
        path_length=path_length(path, points),
        final_q=tree.q[best_node],
        final_loss=tree.loss[best_node],
        best_node=best_node,
        iterations=found.iterations,
        stop_reason=found.stop_reason,
        tree=tree,
        history=found.history,
    )


def plan(config: PlannerConfig, params: PlannerParams, problem: Problem, key: jax.Array) -> PlanResult:
    """Grow a vRRT tree from ``problem.q_start`` and return the best path: ``search``, then ``finish``.

    Pure and jit-able with ``config`` static; ``jax.vmap`` over ``problem``
    (and ``key``, and ``params`` for sweeps) plans many problems at once.
    """
    return finish(config, params, search(config, params, problem, key), problem.validity)


def extract_path(config: PlannerConfig, params: PlannerParams, tree: Tree, node: jax.Array, validity,
                 key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The tree path from the root to ``node`` and its shortcut version.

    Returns (path [C, d], path_points [], raw_path [C, d], raw_points []);
    ``validity.node_free`` checks the shortcut segments. ``plan`` uses it for
    its best node; ``Planner`` again when the polish picks another one.
    """
    params = params.as_arrays()
    raw_path, raw_points = path_to(tree, node)
    path, points = shortcut(
        raw_path,
        raw_points,
        lambda a, b: long_segment_free(validity.node_free, a, b, config.shortcut_points, params.edge_resolution,
                                       config.shortcut_chunks),
        config.shortcut_attempts,
        key,
    )
    return path, points, raw_path, raw_points
