"""Goal refinement: a final gradient polish of the best node at a finer image size.

The tree search can run at a reduced image size (the CPU demo searches at
96²) where the fitted Gaussians' loss minimum sits a few hundredths of a
radian from the true pose (Adam started at the true goal drifts 0.03-0.12 rad
for the Panda at 96², 0.02-0.03 rad at 192²;
``benchmarks/results/model_bias_cpu.md``). The small image can also rank
the wrong pose first: a wrist turned half a revolution differs in a few
pixels at 96² (the demos where it happened: ``benchmarks/BENCHMARKS.md``, section 12).
``polish_best`` therefore re-scores the tree's ``candidates``
lowest-loss nodes on the full-size goal, then ``refine_goal`` starts at
the one that scores best there, runs Adam on the loss against the goal
image at full size (limits enforced by projection) and keeps the
lowest-loss iterate. Adam cannot turn a joint out of a pose that only looks
alike (a wrist rolled by a large angle: the demos' most common failure), so
a coordinate sweep (``sweep_joints``) first tries ``sweep_points`` values
across each joint's range, and Adam runs from the swept pose as well if the
sweep left the node's basin (moved a joint more than ``sweep_min_move``); that
one wins only by a clear margin. A robot's declared look-alike turns
(``Robot.look_alike_turns``: the Robotiq 2F-85 turned half a revolution)
leave the image as it was, so no image can choose between the poses they
join: the polish and its sweep start from the node's look-alike nearest the
plan's start, the shortest motion (``nearest_look_alike``), and such a joint
is swept over one turn of it. Each descent ends once its loss has stalled
(``RefineConfig.stop_tolerance``). The candidates and the sweep are scored in
one scan through one batched render, and both descents in one loop, so the
compiled program holds the render once of each kind. The result is
accepted only if it lowers the full-size loss and the straight segment from
the best node to it is collision-free, so the path stays valid: the refined
configuration becomes the path's last point.

``refine_plan`` does all of it to a ``PlanResult``, pure and jit-able: the
path is extracted and shortcut again when another node than the search's
best wins, and an accepted polish is appended to it.

This is an extension of the paper's method (it plans at the goal's 480²) and
is off unless asked for (``Planner(refine_size=...)``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from vrrt_jax.planning import descent
from vrrt_jax.planning.rrt_star import long_segment_free
from vrrt_jax.planning.shortcut import path_length
from vrrt_jax.planning.tree import Tree
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams, PlanResult, extract_path


# The descents' stop rule (RefineConfig.stop_tolerance, patience), chosen on the demo's tuning seeds 20-25
# (Panda, Fetch, ur5e_robotiq; 22 descents recorded to the end, benchmarks/polish_stop.py): the best
# iterate up to where it fires was the full descent's own in all of them but one, which differed by 2e-5 of
# its loss, after a median of 131 of the 301 loss evaluations (most descents had stopped improving after
# 30-230 steps). A tolerance of 1e-3 or a patience of 30 left the best pose up to 3e-3 rad further off
# (9e-3 with both).
STOP_TOLERANCE, PATIENCE = 1e-4, 50


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """steps: Adam steps (static); learning_rate: Adam's step size (rad);
    edge_resolution: largest per-joint gap between collision checks on the
    segment from the best node to the refined pose (rad); candidates: the
    lowest-loss tree nodes re-scored on the full-size goal (static; 1: the
    search's best node only); sweep_points: values per joint of the
    coordinate sweep (``sweep_joints``; static; 0: no sweep); sweep_passes:
    its passes over the joints (static); sweep_margin: how much lower (a
    fraction) the polished swept pose's loss must be than the plain
    polish's to replace it; sweep_min_move: the swept pose is polished too
    only if it moved some joint farther than this (rad): a nudge to the next
    value of the sweep's grid (2-20 % of a joint's range apart) stays in the
    basin that the plain polish descends, and Adam from it ends at the same
    pose (on the demo's tuning seeds: ``benchmarks/BENCHMARKS.md``, section 18),
    at the cost of a second descent, most of the polish's time. stop_tolerance, patience: each
    descent ends once its best loss has improved by less than the fraction ``stop_tolerance`` over
    ``patience`` steps (``descent.descend``; a negative tolerance: all ``steps``).

    300 steps at 2e-3: fewer left demo polishes still descending short of the
    goal, and a larger rate did worse (``benchmarks/BENCHMARKS.md``, section 12).
    The sweep of 32 values per joint with a 1 % margin: chosen on the demo's
    tuning seeds 20-39 (section 7, "The coordinate sweep").
    """

    steps: int = 300
    learning_rate: float = 2e-3
    edge_resolution: float = 0.01
    candidates: int = 32
    sweep_points: int = 32
    sweep_passes: int = 1
    sweep_margin: float = 0.01
    sweep_min_move: float = 0.25
    stop_tolerance: float = STOP_TOLERANCE
    patience: int = PATIENCE

    def __post_init__(self):
        if self.steps < 1 or self.candidates < 1 or not self.learning_rate > 0 or not self.edge_resolution > 0:
            raise ValueError(f"RefineConfig needs steps >= 1, candidates >= 1 and positive rates, got {self}")
        if self.patience < 1 or not math.isfinite(self.stop_tolerance):
            raise ValueError(f"RefineConfig needs patience >= 1 and a finite stop_tolerance, got {self}")
        if (self.sweep_points < 0 or self.sweep_passes < 1 or self.sweep_points == 1 or not 0 <= self.sweep_margin < 1
                or not self.sweep_min_move >= 0):
            raise ValueError(f"RefineConfig needs sweep_points 0 (off) or >= 2, sweep_passes >= 1, "
                             f"0 <= sweep_margin < 1 and sweep_min_move >= 0, got {self}")

    @property
    def n_edge_points(self) -> int:
        """Checks on the segment: Adam moves each joint at most about ``learning_rate`` per step."""
        return int(math.ceil(1.5 * self.steps * self.learning_rate / self.edge_resolution)) + 2

    @property
    def max_edge_chunks(self) -> int:
        """Chunks of ``n_edge_points`` that check a swept segment: any joint may cross 10 rad."""
        return int(math.ceil(10.0 / (self.edge_resolution * (self.n_edge_points - 1))))


class Polish(NamedTuple):
    """q: [d] the refined pose (the input if not accepted); loss_before, loss: [] full-size
    losses at the polish's start and at ``q``; accepted: [] bool; moved: [] max per-joint change (rad);
    swept_move: [] the sweep's largest joint move (rad; 0 without a sweep); descents: [] int32,
    Adam runs (2 when the swept pose was polished too); evaluations: [] int32, their loss and
    gradient evaluations; turned: [] bool, the polish started from the input's look-alike nearest
    the plan's start (``nearest_look_alike``), not from the input."""

    q: jax.Array
    loss_before: jax.Array
    loss: jax.Array
    accepted: jax.Array
    moved: jax.Array
    swept_move: jax.Array
    descents: jax.Array
    evaluations: jax.Array
    turned: jax.Array


class Refinement(NamedTuple):
    """What ``refine_plan`` did (all [] arrays).

    node: the tree node polished; search_best_node: the search's best node;
    search_best_loss: its loss on the full-size goal; loss_before: the
    polished node's full-size loss; loss: the final pose's (``loss_before``
    if not accepted); accepted: the polished pose was appended to the path;
    moved: its largest per-joint change (rad; 0 if not accepted);
    swept_move, descents, evaluations, turned: the sweep's largest joint move, the Adam runs, their
    loss evaluations, and whether the polish started from the node's look-alike turn (``Polish``).
    """

    node: jax.Array
    search_best_node: jax.Array
    search_best_loss: jax.Array
    loss_before: jax.Array
    loss: jax.Array
    accepted: jax.Array
    moved: jax.Array
    swept_move: jax.Array
    descents: jax.Array
    evaluations: jax.Array
    turned: jax.Array


def sweep_values(lower: jax.Array, upper: jax.Array, q0: jax.Array, points: int, period=0.0) -> jax.Array:
    """[..., points] the values ``sweep_joints`` tries for joints of limits ``lower``, ``upper``, value
    ``q0`` and look-alike turn ``period`` (rad; arrays of one shape [...], a joint each; 0: none).

    The images of a joint repeat every ``period`` (a symmetric tool's roll, ``Robot.look_alike_turns``)
    and every whole turn. A joint whose range spans such a repeat: one repeat of ``points`` values
    centred on ``q0``, period/points apart (2π/points for a range wider than a turn, the UR5e's ±2π),
    each brought into the limits by one repeat if it lies outside. A sweep over the full range would
    choose between equal images by rounding and could move the joint a repeat away from where the
    search left it. Any other joint: ``points`` values spread evenly over [lower, upper].
    """
    lower, upper, q0, period = (jnp.asarray(x)[..., None] for x in (lower, upper, q0, period))
    spread = lower + jnp.linspace(0.0, 1.0, points) * (upper - lower)
    turn = 2.0 * jnp.pi
    repeat = jnp.where((period > 0) & (upper - lower >= period), period,
                       jnp.where(upper - lower > turn + 1e-3, turn, 0.0))
    around = _into_limits(q0 + (jnp.arange(points) / points - 0.5) * repeat, lower, upper, repeat)
    return jnp.where(repeat > 0, around, spread)


def _into_limits(x: jax.Array, lower: jax.Array, upper: jax.Array, period: jax.Array) -> jax.Array:
    """``x`` moved by one ``period`` toward [lower, upper] where it lies outside (it may still)."""
    return jnp.where(x > upper, x - period, jnp.where(x < lower, x + period, x))


def nearest_look_alike(q: jax.Array, start: jax.Array, periods: jax.Array, lower: jax.Array,
                       upper: jax.Array) -> jax.Array:
    """[d] ``q`` [d] with each joint of a look-alike turn (``periods`` [d] rad, 0: none) turned by whole
    turns of it to the value nearest ``start`` [d] inside [lower, upper] (rad).

    Poses a look-alike turn apart give the same image, so no image can choose between them; the polish
    takes the one nearest the start, whose motion is the shortest. Joints without one, and joints whose
    limits leave no such value, keep ``q``'s.
    """
    safe = jnp.where(periods > 0, periods, 1.0)
    turned = _into_limits(start + jnp.mod(q - start + 0.5 * safe, safe) - 0.5 * safe, lower, upper, safe)
    # Only a whole turn moves a joint: one already nearest keeps its value to the last bit.
    return jnp.where((periods > 0) & (turned >= lower) & (turned <= upper) & (jnp.abs(turned - q) > 0.5 * safe),
                     turned, q)


class _Sweep(NamedTuple):
    """What ``_rescore_and_sweep`` returns (all []-shaped but ``node_q``, ``q0``, ``q`` [d]).

    pick: the candidate the sweep started from; first_loss: the first candidate's loss; node_q, loss0:
    that candidate and its loss; q0: the candidate turned to its look-alike nearest the start
    (``nearest_look_alike``; the candidate without look-alike turns); q, loss: the pose after the sweep
    (turned the same way) and its loss.
    """

    pick: jax.Array
    first_loss: jax.Array
    node_q: jax.Array
    q0: jax.Array
    loss0: jax.Array
    q: jax.Array
    loss: jax.Array


def _rescore_and_sweep(objective, lower: jax.Array, upper: jax.Array, candidates: jax.Array, usable: jax.Array,
                       points: int, passes: int, start: jax.Array | None = None,
                       periods: jax.Array | None = None) -> _Sweep:
    """Score ``candidates`` [K, d] (rows not ``usable`` [K] count as infinite), start at the lowest-loss
    one (the first if none is finite), then sweep its joints (``sweep_joints``; ``points`` 0: no sweep).

    With look-alike turns (``periods`` [d] rad, 0: none) and the plan's ``start`` [d], the pose is turned
    to its look-alike nearest the start after every round (``nearest_look_alike``; its loss is taken
    as the same), and each such joint sweeps one turn of it (``sweep_values``).

    Every round, the candidates' and each joint's, scores one batch of max(K, points) poses through one
    ``objective.value`` in one ``lax.scan``: the render is traced and compiled once, which halves the
    polish's program (a separate candidate batch, the start's loss and the sweep each held a copy).
    """
    K, d = candidates.shape
    P = max(K, points)
    rounds = jnp.concatenate([jnp.full((1,), -1, jnp.int32),  # -1: the candidates' round
                              jnp.tile(jnp.arange(d - 1, -1, -1, dtype=jnp.int32), passes if points else 0)])
    pad = P - K
    candidate_rows = jnp.concatenate([candidates, jnp.broadcast_to(candidates[:1], (pad, d))])
    candidate_ok = jnp.concatenate([usable, jnp.zeros((pad,), bool)])
    sweep_ok = jnp.arange(P) < points

    periods = jnp.zeros((d,), candidates.dtype) if periods is None else jnp.asarray(periods, candidates.dtype)
    turn_near_start = ((lambda q: q) if start is None
                       else (lambda q: nearest_look_alike(q, start, periods, lower, upper)))

    def one_round(carry, j):
        q, loss, q0, loss0, pick, first = carry
        first_round = j < 0
        jj = jnp.maximum(j, 0)
        # The values are centred on the pose as it is when the joint's turn comes (a wide-range joint).
        values = sweep_values(lower[jj], upper[jj], q[jj], max(points, 1), periods[jj])
        values = jnp.concatenate([values, jnp.broadcast_to(values[-1:], (P - values.shape[0],))])
        rows = jnp.where(first_round, candidate_rows, jnp.broadcast_to(q, (P, d)).at[:, jj].set(values))
        losses = jax.vmap(objective.value)(rows)
        losses = jnp.where(jnp.where(first_round, candidate_ok, sweep_ok) & jnp.isfinite(losses), losses, jnp.inf)
        i = jnp.argmin(losses)
        better = first_round | (losses[i] < loss)  # the candidates' round takes its best, even if infinite
        q, loss = jnp.where(better, rows[i], q), jnp.where(better, losses[i], loss)
        q0, loss0 = jnp.where(first_round, q, q0), jnp.where(first_round, loss, loss0)
        pick, first = jnp.where(first_round, i, pick), jnp.where(first_round, losses[0], first)
        return (turn_near_start(q), loss, q0, loss0, pick, first), None

    inf = jnp.asarray(jnp.inf, jnp.float32)
    init = (candidates[0], inf, candidates[0], inf, jnp.zeros((), jnp.int32), inf)
    (q, loss, node_q, loss0, pick, first), _ = jax.lax.scan(one_round, init, rounds)
    return _Sweep(pick=pick.astype(jnp.int32), first_loss=first, node_q=node_q, q0=turn_near_start(node_q),
                  loss0=loss0, q=q, loss=loss)


def sweep_joints(objective, lower: jax.Array, upper: jax.Array, q0: jax.Array, points: int,
                 passes: int = 1) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Coordinate sweep: each joint in turn, the last first, moves to the lowest-loss of ``points``
    values across its range (``sweep_values``), the other joints held, if that lowers the loss.

    A gradient cannot turn a joint whose image changes little and repeats (a wrist roll, a symmetric
    tool) out of a pose that only looks alike; ``points`` renders per joint can. Returns (q [d], its
    loss [], the loss at ``q0`` []); ``points`` and ``passes`` static; ``passes * d * points`` losses
    (and ``points`` for the start's, in the same batch shape).
    """
    s = _rescore_and_sweep(objective, lower, upper, q0[None], jnp.ones((1,), bool), points, passes)
    return s.q, s.loss, s.loss0


def _polish(config: RefineConfig, objective, validity, q0: jax.Array, swept: jax.Array | None,
            origin: jax.Array | None = None) -> Polish:
    """Adam from ``q0`` and, if ``swept`` (the sweep's pose) differs, from ``swept`` too: ``refine_goal``.

    origin: the pose the path reaches before the polish (default ``q0``; the tree node when ``q0`` is its
    look-alike turn): the segment from it must be free, and it stays the answer if the polish is not accepted.
    """
    # A segment of more than one chunk: the sweep's pose or the node's look-alike may lie across a joint's range.
    chunks = config.max_edge_chunks if config.sweep_points or origin is not None else 1
    origin = q0 if origin is None else origin

    def descend(start):
        return descent.descend(objective.value_and_grad, descent.adam(config.learning_rate), start,
                               validity.lower, validity.upper, config.steps, config.stop_tolerance,
                               config.patience)

    def free(a, b):
        return long_segment_free(validity.node_free, a, b, config.n_edge_points, config.edge_resolution, chunks)

    if swept is None:
        plain = descend(q0)
        best_q, best_loss, best_free = plain.best_q, plain.best_loss, free(origin, plain.best_q)
        swept_move, descents, evaluations = jnp.zeros((), jnp.float32), jnp.ones((), jnp.int32), plain.evaluations
    else:
        # Both descents in one loop (the second only when the sweep left the basin) and both segments in
        # one vmapped check: the render's forward and backward, and the check, each appear once in the program.
        swept_move = jnp.max(jnp.abs(swept - q0))
        tried = swept_move > config.sweep_min_move
        descents = 1 + tried.astype(jnp.int32)
        starts = jnp.stack([q0, swept])
        zero, zeros = jnp.zeros((2,), jnp.float32), jnp.zeros((2, q0.shape[0]), q0.dtype)
        empty = descent.Descent(q=zeros, loss=zero, loss0=zero, best_q=zeros, best_loss=zero,
                                losses=jnp.zeros((2, config.steps + 1), jnp.float32),
                                evaluations=jnp.zeros((2,), jnp.int32))
        runs = jax.lax.fori_loop(
            0, descents,
            lambda i, acc: jax.tree.map(lambda a, x: a.at[i].set(x), acc, descend(starts[i])), empty)
        plain, other = (jax.tree.map(lambda x, i=i: x[i], runs) for i in range(2))
        other_q = jnp.where(tried, other.best_q, plain.best_q)
        plain_free, other_free = jax.vmap(lambda b: free(origin, b))(jnp.stack([plain.best_q, other_q]))
        # The sweep found a lower loss: polish there too. Only the segment to the polished pose must be
        # free: a coarse sweep value may touch an obstacle that Adam's pose clears.
        wins = tried & (other.best_loss < (1.0 - config.sweep_margin) * plain.best_loss) & other_free
        best_q = jnp.where(wins, other_q, plain.best_q)
        best_loss = jnp.where(wins, other.best_loss, plain.best_loss)
        best_free = jnp.where(wins, other_free, plain_free)
        evaluations = jnp.sum(runs.evaluations)  # 0 in the slot of a descent not run
    loss0 = plain.loss0
    finite = jnp.all(jnp.isfinite(best_q)) & jnp.isfinite(best_loss)
    accepted = finite & (best_loss < loss0) & best_free
    q_out = jnp.where(accepted, best_q, origin)
    return Polish(q=q_out, loss_before=loss0, loss=jnp.where(accepted, best_loss, loss0), accepted=accepted,
                  moved=jnp.max(jnp.abs(q_out - origin)), swept_move=swept_move, descents=descents,
                  evaluations=evaluations.astype(jnp.int32), turned=jnp.any(q0 != origin))


def refine_goal(config: RefineConfig, objective, validity, q0: jax.Array) -> Polish:
    """Polish ``q0`` [d] on ``objective`` (a ``VisualGoal``) inside ``validity``'s limits.

    Adam from ``q0``; with ``config.sweep_points``, also Adam from the coordinate sweep's pose
    (``sweep_joints``) if it moved a joint more than ``config.sweep_min_move``, which wins only if its loss ends ``config.sweep_margin`` below the plain
    polish's and the segment to it is free: a pose across a joint's range that looks only
    about as alike (a symmetric gripper half a turn round) leaves the one the search found. The result
    is accepted if it lowers the loss and the segment from ``q0`` to it is free. Pure and jit-able
    with ``config`` static.
    """
    swept = None
    if config.sweep_points:
        swept, _, _ = sweep_joints(objective, validity.lower, validity.upper, q0, config.sweep_points,
                                   config.sweep_passes)
    return _polish(config, objective, validity, q0, swept)


def polish_best(config: RefineConfig, objective, validity, tree: Tree,
                periods: jax.Array | None = None) -> tuple[jax.Array, jax.Array, Polish]:
    """Re-score ``tree``'s lowest-loss nodes on ``objective`` and polish the best of them.

    Returns (node [] int32, the search's best node's loss on ``objective``
    [], the chosen node's ``Polish``). Nodes are ranked by the
    tree's own (search-size) loss; the ``config.candidates`` first (fewer if
    the tree has fewer valid nodes) are rendered once on ``objective``, in the
    same batches as the chosen node's sweep (``refine_goal``). With the robot's
    look-alike turns (``periods`` [d] rad, ``Robot.look_alike_periods``), the
    polish and its sweep start from the node's look-alike nearest the tree's
    root, the start (``nearest_look_alike``).
    """
    k = min(config.candidates, tree.capacity)
    search_loss = jnp.where(tree.valid, tree.loss, jnp.inf)
    neg_loss, idx = jax.lax.top_k(-search_loss, k)
    s = _rescore_and_sweep(objective, validity.lower, validity.upper, tree.q[idx], jnp.isfinite(neg_loss),
                           config.sweep_points, config.sweep_passes, None if periods is None else tree.q[0], periods)
    node = idx[s.pick].astype(jnp.int32)  # idx[0], the search's best, if none is finite
    polish = _polish(config, objective, validity, s.q0, s.q if config.sweep_points else None,
                     None if periods is None else s.node_q)
    return node, s.first_loss, polish


def refine_plan(config: PlannerConfig, params: PlannerParams, refine: RefineConfig, result: PlanResult, objective,
                validity, key: jax.Array, periods: jax.Array | None = None) -> tuple[PlanResult, Refinement]:
    """Polish ``result`` (of ``plan`` with ``config``, ``params``) on the full-size ``objective``.

    ``polish_best`` picks and polishes a node (``periods``: the robot's look-alike turns, [d] rad, 0 for
    none; None: no joint has one); if it is not the search's best,
    the path to it is extracted and shortcut again (``extract_path`` with
    ``key``); an accepted polish becomes the path's last point. The result's
    ``final_q`` is the final pose, ``final_loss`` and ``best_node`` the chosen
    node's (search-size loss). Pure; jit with ``config`` and ``refine`` static.
    """
    node, searched_loss, polish = polish_best(refine, objective, validity, result.tree, periods)
    def again():
        path, points, raw_path, raw_points = extract_path(config, params, result.tree, node, validity, key)
        return path, points, raw_path, raw_points, path_length(path, points)

    keep = (result.path, result.path_points, result.raw_path, result.raw_points, result.path_length)
    path, points, raw_path, raw_points, length = jax.lax.cond(node != result.best_node, again, lambda: keep)
    node_q = result.tree.q[node]
    accepted = polish.accepted & (points < path.shape[0])
    tail = jnp.arange(path.shape[0]) >= points
    path = jnp.where(accepted & tail[:, None], polish.q, path)
    length = jnp.where(accepted, length + jnp.linalg.norm(polish.q - node_q), length)
    refined = result._replace(path=path, path_points=points + accepted.astype(points.dtype), raw_path=raw_path,
                              raw_points=raw_points, path_length=length, final_q=jnp.where(accepted, polish.q, node_q),
                              final_loss=result.tree.loss[node], best_node=node)
    report = Refinement(node=node, search_best_node=result.best_node, search_best_loss=searched_loss,
                        loss_before=polish.loss_before, loss=jnp.where(accepted, polish.loss, polish.loss_before),
                        accepted=accepted, moved=jnp.where(accepted, polish.moved, 0.0),
                        swept_move=polish.swept_move, descents=polish.descents, evaluations=polish.evaluations,
                        turned=polish.turned)
    return refined, report
