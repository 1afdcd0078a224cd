"""Goal refinement (planning/refine.py), camera scaling and image downsampling."""

import contextlib
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from planning_fixtures import CSpaceBalls
from vrrt_jax.camera import project, scale_camera
from vrrt_jax.planning.objectives import ConfigurationGoal
from vrrt_jax.planning.refine import (RefineConfig, nearest_look_alike, polish_best, refine_goal, sweep_joints,
                                     sweep_values)
from vrrt_jax.planning.tree import init_tree
from vrrt_jax.render.objective import downsample
from vrrt_jax.robots import get_robot

D = 4

# The functions of the programs ``Planner`` compiles (``api._PROGRAMS``).
PLANNER_PROGRAMS = ("start_search", "advance_search", "_conclude_and_finish", "_final_path_free", "_refine_plan")

_LOWERED: list[str] | None = None  # names of the programs lowered to MLIR inside ``lowerings()``


def _record_lowering(event: str, duration: float, **kwargs) -> None:
    if _LOWERED is not None and event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
        _LOWERED.append(kwargs.get("fun_name", "?"))


jax.monitoring.register_event_duration_secs_listener(_record_lowering)


@contextlib.contextmanager
def lowerings():
    """Yields the list of the programs (``jit(name)``) lowered inside the block."""
    global _LOWERED
    _LOWERED = names = []
    try:
        yield names
    finally:
        _LOWERED = None


def free_space(centers=((10.0, 10.0, 10.0, 10.0),), radii=(0.1,)):
    return CSpaceBalls(jnp.asarray(centers, jnp.float32), jnp.asarray(radii, jnp.float32),
                       -jnp.ones(D, jnp.float32), jnp.ones(D, jnp.float32))


def test_refine_equals_optax_adam_and_keeps_the_best_iterate():
    goal = jnp.asarray([0.3, -0.2, 0.1, 0.05], jnp.float32)
    q0 = goal + jnp.asarray([0.05, -0.04, 0.03, 0.02], jnp.float32)
    config = RefineConfig(steps=30, learning_rate=1e-3, sweep_points=0)
    ref = jax.jit(refine_goal, static_argnums=0)(config, ConfigurationGoal(goal), free_space(), q0)
    # The oracle: optax's Adam, step by step (nothing reaches a limit here).
    opt, objective = optax.adam(1e-3), ConfigurationGoal(goal)
    q, state, losses, iterates = q0, opt.init(q0), [], []
    for _ in range(config.steps + 1):
        iterates.append(q)
        losses.append(float(objective.value(q)))
        u, state = opt.update(jax.grad(objective.value)(q), state, q)
        q = optax.apply_updates(q, u)
    best = int(np.argmin(losses))
    assert bool(ref.accepted)
    np.testing.assert_allclose(ref.q, iterates[best], atol=1e-6)
    np.testing.assert_allclose(ref.loss, losses[best], rtol=1e-5)
    assert float(ref.loss) < float(ref.loss_before) == pytest.approx(losses[0])
    assert float(ref.moved) == pytest.approx(float(jnp.max(jnp.abs(ref.q - q0))))


def test_refine_stays_within_limits():
    goal = jnp.asarray([1.5, 0.0, 0.0, 0.0], jnp.float32)  # outside the upper limit of 1 on joint 0
    q0 = jnp.asarray([0.97, 0.0, 0.0, 0.0], jnp.float32)
    ref = refine_goal(RefineConfig(steps=40, learning_rate=5e-3, sweep_points=0), ConfigurationGoal(goal), free_space(),
                      q0)
    assert bool(ref.accepted)
    assert float(ref.q[0]) == pytest.approx(1.0)
    assert np.all(np.asarray(ref.q) <= 1.0) and np.all(np.asarray(ref.q) >= -1.0)


@pytest.mark.parametrize("sweep_points", [0, 9])  # 9 points over [-1, 1]: the sweep lands on the goal, past the ball
def test_refine_rejects_a_colliding_segment_and_a_rising_loss(sweep_points):
    goal = jnp.zeros(D, jnp.float32)
    q0 = jnp.asarray([0.1, 0.0, 0.0, 0.0], jnp.float32)
    config = RefineConfig(steps=60, learning_rate=3e-3, sweep_points=sweep_points)
    # A ball between q0 and the goal: the polished pose lies past it.
    blocked = free_space(centers=((0.05, 0.0, 0.0, 0.0),), radii=(0.01,))
    ref = refine_goal(config, ConfigurationGoal(goal), blocked, q0)
    assert not bool(ref.accepted)
    np.testing.assert_array_equal(ref.q, q0)
    assert float(ref.loss) == float(ref.loss_before) and float(ref.moved) == 0.0
    # Already at the minimum: nothing is lower, nothing changes.
    at_goal = refine_goal(config, ConfigurationGoal(goal), free_space(), goal)
    assert not bool(at_goal.accepted)
    np.testing.assert_array_equal(at_goal.q, goal)


def _ranked_tree(fine_goal):
    """Nodes 1-4 ranked by search loss 0.1 < 0.2 < 0.3 < 0.4; on the fine goal node 3 beats 1 and 2, node 4
    beats all; the padding rows sit exactly on the fine goal but are not nodes."""
    q = np.tile(np.asarray(fine_goal, np.float32), (8, 1))
    q[0] = 0.0
    q[1:5] = fine_goal + np.asarray([[0.5, 0, 0, 0], [0, -0.4, 0, 0], [0.1, 0, 0, 0], [0, 0, 0.02, 0]], np.float32)
    tree = init_tree(8, jnp.zeros(D, jnp.float32), 1.0, jnp.zeros(D, jnp.float32), ())
    return tree._replace(q=jnp.asarray(q), loss=jnp.asarray([1.0, 0.1, 0.2, 0.3, 0.4, 5.0, 5.0, 5.0], jnp.float32),
                         parent=jnp.asarray([-1, 0, 0, 0, 0, -1, -1, -1], jnp.int32), count=jnp.asarray(5, jnp.int32))


@pytest.mark.parametrize("candidates, expected", [(1, 1), (2, 2), (3, 3), (4, 4), (8, 4)])
def test_polish_best_rescores_the_search_best_nodes_on_the_fine_goal(candidates, expected):
    fine_goal = np.asarray([0.3, -0.2, 0.1, 0.05], np.float32)
    tree = _ranked_tree(fine_goal)
    objective = ConfigurationGoal(jnp.asarray(fine_goal))
    config = RefineConfig(steps=20, learning_rate=1e-3, candidates=candidates, sweep_points=0)
    node, search_best_loss, ref = jax.jit(polish_best, static_argnums=0)(config, objective, free_space(), tree)
    assert int(node) == expected  # (2, 2): node 2 is nearer the fine goal than node 1
    assert float(search_best_loss) == pytest.approx(float(objective.value(tree.q[1])))
    # The polish starts at the chosen node.
    assert float(ref.loss_before) == pytest.approx(float(objective.value(tree.q[expected])))
    assert bool(ref.accepted) and float(ref.loss) < float(ref.loss_before)


@pytest.mark.slow  # compiles a planner with its polish
def test_planner_follows_the_rescored_node_with_a_new_path():
    """When the full-size goal prefers another tree node, the path is extracted and shortcut to it again."""
    from visual_fixtures import SIZE, tiny_planner
    from vrrt_jax.api import Planner

    robot, rg, small = tiny_planner()
    planner = Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE, refine=RefineConfig(steps=5, learning_rate=1e-3, candidates=64))
    base = planner.problem(np.full((SIZE, SIZE, 3), 0.5, np.float32))
    result, _, _ = planner.run(base, seed=3)
    tree = jax.device_get(result.tree)
    n = int(tree.count)
    assert n > 4
    ranked = np.argsort(np.where(np.arange(tree.capacity) < n, tree.loss, np.inf))
    unique = [i for i in ranked[:n] if np.sum(np.all(tree.q[:n] == tree.q[i], axis=1)) == 1]
    target = int(unique[-1])  # the worst-ranked candidate with a configuration of its own
    assert target != int(result.best_node)
    fine = ConfigurationGoal(jnp.asarray(tree.q[target]))
    report, moved_result, _ = planner.refine_result(result, fine, base, seed=3)
    assert report["node"] == target and report["search_best_node"] == int(result.best_node)
    assert report["search_best_loss"] == pytest.approx(float(fine.value(tree.q[int(result.best_node)])), rel=1e-5)
    assert report["loss_before"] == 0.0 < report["search_best_loss"]
    assert not report["accepted"]  # the fine loss is already 0 at the target: nothing to polish
    out = planner.output(moved_result, base, 0.0, 0.0, refinement=report)
    np.testing.assert_allclose(out.final_q, tree.q[target])
    np.testing.assert_allclose(out.path[0], robot.q_start, atol=1e-6)
    np.testing.assert_allclose(out.path[-1], tree.q[target])
    # The raw path follows the tree's parents from the root to the target.
    chain = [target]
    while tree.parent[chain[-1]] >= 0:
        chain.append(int(tree.parent[chain[-1]]))
    np.testing.assert_allclose(out.raw_path, tree.q[chain[::-1]])
    assert out.path_collision_free
    steps = np.linalg.norm(np.diff(out.path, axis=0), axis=1).sum()
    assert out.path_length == pytest.approx(steps, rel=1e-4, abs=1e-6)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RollGoal:
    """A joint error that repeats in joint 3, as a wrist roll's image does: minima at ``goal[3] + k pi/2``,
    the lowest at ``goal[3]``; the other joints quadratic; ``floor`` added (an image loss never reaches 0)."""

    goal: jax.Array
    floor: float = 0.0

    def value(self, q):
        e = q - self.goal
        return (jnp.sum(jnp.square(e[:3])) + 0.5 * (1.0 - jnp.cos(4.0 * e[3])) + 0.05 * jnp.square(e[3])
                + self.floor)

    def value_and_grad(self, q):
        return jax.value_and_grad(self.value)(q)


_ROLL_GOAL = jnp.asarray([0.2, -0.1, 0.3, -0.6], jnp.float32)
_ROLL_START = jnp.asarray([0.25, -0.12, 0.28, -0.6 + jnp.pi / 2], jnp.float32)  # another minimum in joint 3


def test_sweep_joints_is_a_coordinate_sweep_over_each_joints_range():
    lower, upper = -jnp.ones(D), jnp.ones(D)
    objective = RollGoal(_ROLL_GOAL)
    q, loss, loss0 = jax.jit(sweep_joints, static_argnums=(4, 5))(objective, lower, upper, _ROLL_START, 9, 2)
    # The oracle: the same sweep in NumPy, joint by joint from the last, two passes.
    ref, best = np.asarray(_ROLL_START), float(objective.value(_ROLL_START))
    for j in [3, 2, 1, 0] * 2:
        for v in np.linspace(-1.0, 1.0, 9):
            c = ref.copy()
            c[j] = v
            value = float(objective.value(jnp.asarray(c, jnp.float32)))
            if value < best:
                ref, best = c, value
    np.testing.assert_allclose(q, ref, atol=1e-6)
    assert float(loss) == pytest.approx(best, rel=1e-5)
    assert float(loss0) == pytest.approx(float(objective.value(_ROLL_START)))
    assert float(loss) < float(loss0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TurnGoal:
    """A joint 3 whose image repeats every ``period`` (a whole turn; a two-finger gripper's half turn): the
    same loss at ``goal[3] + k period``, joints 0-2 quadratic, ``floor`` added."""

    goal: jax.Array
    period: float = 2 * np.pi
    floor: float = 0.0

    def value(self, q):
        e = q - self.goal
        scale = self.period / (2 * np.pi)
        return jnp.sum(jnp.square(e[:3])) + scale**2 * (1.0 - jnp.cos(e[3] / scale)) + self.floor

    def value_and_grad(self, q):
        return jax.value_and_grad(self.value)(q)


def test_a_joint_of_more_than_a_turn_is_swept_over_one_turn_around_its_pose():
    """A UR5e-like joint 3 with limits of +-2 pi: its sweep is one turn centred on the pose, so of the two
    equal minima it keeps the near one; the joints of less than a turn are swept over their range."""
    lower = jnp.asarray([-1.0, -1.0, -1.0, -2 * jnp.pi])
    upper = jnp.asarray([1.0, 1.0, 1.0, 2 * jnp.pi])
    goal = jnp.asarray([0.2, -0.1, 0.3, -2.0])
    start = jnp.asarray([0.25, -0.12, 0.28, -2.0 + 2 * jnp.pi - 0.4])  # near the minimum a turn up
    values = np.asarray(sweep_values(lower, upper, start, 8))
    np.testing.assert_allclose(values[:3], np.tile(np.linspace(-1.0, 1.0, 8), (3, 1)), atol=1e-6)
    # One turn around the pose, 2 pi / 8 apart, wrapped by a turn into the limits where outside.
    around = float(start[3]) + (np.arange(8) / 8 - 0.5) * 2 * np.pi
    around = np.where(around > 2 * np.pi, around - 2 * np.pi, around)
    np.testing.assert_allclose(values[3], around, atol=1e-5)
    assert np.all(values[3] >= -2 * np.pi) and np.all(values[3] <= 2 * np.pi)
    q, loss, loss0 = sweep_joints(TurnGoal(goal), lower, upper, start, 8)
    assert float(loss) < float(loss0)
    assert abs(float(q[3] - start[3])) <= np.pi  # not a whole turn away, where the loss is the same
    assert abs(float(q[3] - (goal[3] + 2 * jnp.pi))) < 0.5


def test_the_sweep_leaves_a_minimum_that_adam_cannot():
    objective, config = RollGoal(_ROLL_GOAL), RefineConfig(steps=100, learning_rate=5e-3, sweep_points=0)
    plain = refine_goal(config, objective, free_space(), _ROLL_START)
    assert abs(float(plain.q[3] - _ROLL_GOAL[3])) > 1.0  # Adam stays in the start's basin
    swept = jax.jit(refine_goal, static_argnums=0)(dataclasses.replace(config, sweep_points=17), objective,
                                                   free_space(), _ROLL_START)
    assert bool(swept.accepted) and int(swept.descents) == 2  # the sweep moved joint 3 by about pi / 2
    assert float(swept.swept_move) > 1.0
    np.testing.assert_allclose(swept.q, _ROLL_GOAL, atol=0.02)
    assert float(swept.loss_before) == pytest.approx(float(objective.value(_ROLL_START)))
    assert float(swept.loss) < float(plain.loss)
    # A ball on the straight segment to the swept pose's polish: it loses to the plain polish.
    blocked = free_space(centers=(0.5 * (_ROLL_START + _ROLL_GOAL),), radii=(0.05,))
    fallback = refine_goal(dataclasses.replace(config, sweep_points=17), objective, blocked, _ROLL_START)
    np.testing.assert_allclose(fallback.q, refine_goal(config, objective, blocked, _ROLL_START).q, atol=1e-6)
    assert abs(float(fallback.q[3] - _ROLL_GOAL[3])) > 1.0


@pytest.mark.parametrize("floor, swept_wins", [(1.0, True), (10.0, False)])
def test_the_swept_pose_must_beat_the_plain_polish_by_the_margin(floor, swept_wins):
    """The other minimum is 0.12 lower: 11 % of a loss of 1.1 wins, 1.2 % of 10.1 does not (margin 5 %)."""
    objective = RollGoal(_ROLL_GOAL, floor)
    config = RefineConfig(steps=100, learning_rate=5e-3, sweep_points=17, sweep_margin=0.05)
    out = refine_goal(config, objective, free_space(), _ROLL_START)
    plain = refine_goal(dataclasses.replace(config, sweep_points=0), objective, free_space(), _ROLL_START)
    assert bool(out.accepted)
    if swept_wins:
        np.testing.assert_allclose(out.q, _ROLL_GOAL, atol=0.02)
    else:
        np.testing.assert_allclose(out.q, plain.q, atol=1e-6)


def test_refine_config_rejects_nonsense():
    for bad in (dict(steps=0), dict(learning_rate=0.0), dict(edge_resolution=-1.0), dict(candidates=0),
                dict(sweep_points=1), dict(sweep_points=-2), dict(sweep_passes=0), dict(sweep_margin=1.0),
                dict(sweep_margin=-0.1), dict(patience=0), dict(stop_tolerance=float("nan"))):
        with pytest.raises(ValueError):
            RefineConfig(**bad)


def test_scale_camera_scales_projections_and_matches_the_robot_camera():
    robot = get_robot("panda")
    small, big = robot.camera(48), robot.camera(96)
    scaled = scale_camera(small, 2)
    assert (scaled.width, scaled.height) == (96, 96)
    for field in ("fx", "fy", "cx", "cy", "T_cam_world"):
        np.testing.assert_allclose(getattr(scaled, field), getattr(big, field), rtol=1e-6, atol=1e-6)
    points = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3)) + [0.3, 0.0, 0.5], jnp.float32)
    uv_small, _ = project(small, points)
    uv_scaled, _ = project(scaled, points)
    np.testing.assert_allclose(uv_scaled, 2 * uv_small, rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="whole image size"):
        scale_camera(small, 1.3)


def test_downsample_is_the_mean_of_each_block():
    rng = np.random.default_rng(1)
    img = rng.uniform(size=(2, 6, 9, 3)).astype(np.float32)
    out = downsample(img, 3)
    assert out.shape == (2, 2, 3, 3)
    for v in range(2):
        for i in range(2):
            for j in range(3):
                np.testing.assert_allclose(out[v, i, j], img[v, 3 * i:3 * i + 3, 3 * j:3 * j + 3].mean(axis=(0, 1)),
                                           rtol=1e-6)
    mask = rng.uniform(size=(6, 9)).astype(np.float32)
    np.testing.assert_allclose(downsample(mask, 3, channels=False), downsample(mask[..., None], 3)[..., 0])
    np.testing.assert_array_equal(downsample(img, 1), img)
    with pytest.raises(ValueError, match="multiple of 4"):
        downsample(img, 4)


def test_planner_compile_leaves_nothing_for_plan_to_compile():
    """``Planner.compile`` on placeholder inputs builds exactly the programs a later ``plan`` runs."""
    from visual_fixtures import SIZE, tiny_planner
    from vrrt_jax.api import Planner
    from vrrt_jax.scene import Box, Scene

    robot, rg, small = tiny_planner()
    planner = Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE, refine=RefineConfig(steps=7))  # a polish no other test compiles
    with lowerings() as at_compile:
        seconds = planner.compile()
    goal = np.random.default_rng(0).uniform(0, 1, (2 * SIZE, 2 * SIZE, 3)).astype(np.float32)
    with lowerings() as at_plan:
        out = planner.plan(goal, scene=Scene(robot.name, (Box((-0.8, -0.8, 0.1), (0.05, 0.05, 0.05)),)), seed=5)
    assert seconds > 0 and "jit(_refine_plan)" in at_compile
    for name in PLANNER_PROGRAMS:
        assert f"jit({name})" not in at_plan, (name, at_plan)
    assert out.compile_seconds == 0.0
    assert out.refinement is not None and out.path_collision_free


def test_a_background_compile_builds_the_polish_once_while_plan_searches():
    """``compile(background=True)`` returns with the polish still compiling; ``plan`` waits for that
    build after its search instead of lowering the polish again."""
    from visual_fixtures import SIZE, tiny_planner
    from vrrt_jax.api import Planner

    robot, rg, small = tiny_planner()
    planner = Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE, refine=RefineConfig(steps=9))  # a polish no other test compiles
    goal = np.random.default_rng(1).uniform(0, 1, (2 * SIZE, 2 * SIZE, 3)).astype(np.float32)
    with lowerings() as lowered:
        planner.compile(background=True)
        out = planner.plan(goal, seed=2)
        again = planner.plan(goal, seed=2)
    assert lowered.count("jit(_refine_plan)") == 1, lowered
    assert not planner._pending
    assert out.refinement is not None and again.compile_seconds == 0.0
    np.testing.assert_array_equal(out.final_q, again.final_q)


def test_planner_refines_on_the_full_size_goal():
    """Search at 16², polish at 32² against a goal the same Gaussians rendered at 32²."""
    from visual_fixtures import SIZE, tiny_planner
    from vrrt_jax.api import Planner, PlanningError
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.render.gaussians import render_q

    robot, rg, small = tiny_planner()
    planner = Planner(robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE, refine=RefineConfig(steps=40, learning_rate=3e-3))
    q_goal = np.clip(robot.q_start + np.array([0.15, -0.1, 0.12, 0.0, 0.0, 0.0]), robot.lower, robot.upper)
    cam = robot.camera(2 * SIZE)
    goal = np.asarray(render_q(rg, make_kinematics(robot), jnp.asarray(q_goal, jnp.float32), cam,
                               jnp.ones(3), planner.raster).rgb)
    with pytest.raises(ValueError, match="goal image"):
        planner.plan(goal[:SIZE, :SIZE], seed=0)  # the search size, not the goal size
    with lowerings() as lowered:
        out = planner.plan(goal, seed=0, true_goal=q_goal)
    # The compile step before the search lowered each program; the calls after it reuse them (none is
    # lowered twice). Programs of the same shapes lowered by an earlier test are reused as they are.
    for name in PLANNER_PROGRAMS:
        assert lowered.count(f"jit({name})") <= 1, (name, lowered)
    assert "jit(_refine_plan)" in lowered  # this test's RefineConfig is its own
    assert out.compile_seconds > 0
    ref = out.refinement
    assert ref is not None and ref["size"] == 2 * SIZE
    assert ref["loss"] <= ref["loss_before"]
    np.testing.assert_allclose(out.path[-1], out.final_q)
    assert out.path_collision_free
    assert np.all(out.final_q >= robot.lower) and np.all(out.final_q <= robot.upper)
    # Six iterations at 16² leave the best node well short of the goal: the polish must move it.
    assert ref["accepted"] and ref["moved"] > 0 and ref["loss"] < ref["loss_before"]
    np.testing.assert_allclose(out.path[-2], np.asarray(out.result.tree.q[int(out.result.best_node)]), atol=1e-6)
    steps = np.linalg.norm(np.diff(out.path, axis=0), axis=1).sum()
    assert out.path_length == pytest.approx(steps, rel=1e-4)
    with pytest.raises(PlanningError, match="refine_size"):
        Planner(robot, rg, size=SIZE, config=small.config, checker=small.checker, refine_size=SIZE + 5)


def test_a_sweep_that_only_nudges_the_pose_is_not_polished_again():
    """A quadratic bowl: the sweep's grid moves a joint by less than ``sweep_min_move`` (same basin),
    so one descent runs and the polish is the plain one; with a zero threshold both descents run and
    end at the same minimum."""
    goal = jnp.asarray([0.3, -0.2, 0.1, 0.05], jnp.float32)
    q0 = goal + jnp.asarray([0.06, -0.05, 0.04, 0.03], jnp.float32)
    config = RefineConfig(steps=60, learning_rate=5e-3, sweep_points=33)
    run = jax.jit(refine_goal, static_argnums=0)
    nudged = run(config, ConfigurationGoal(goal), free_space(), q0)
    plain = run(dataclasses.replace(config, sweep_points=0), ConfigurationGoal(goal), free_space(), q0)
    assert 0.0 < float(nudged.swept_move) <= config.sweep_min_move and int(nudged.descents) == 1
    assert int(plain.descents) == 1 and float(plain.swept_move) == 0.0
    np.testing.assert_array_equal(nudged.q, plain.q)
    both = run(dataclasses.replace(config, sweep_min_move=0.0), ConfigurationGoal(goal), free_space(), q0)
    assert int(both.descents) == 2
    np.testing.assert_allclose(both.q, plain.q, atol=5e-3)
    with pytest.raises(ValueError):
        RefineConfig(sweep_min_move=-0.1)


def test_nearest_look_alike_turns_only_declared_joints_by_whole_turns_toward_the_start():
    lower = jnp.asarray([-1.0, -2 * np.pi, -2 * np.pi, -2.0])
    upper = jnp.asarray([1.0, 2 * np.pi, 2 * np.pi, 2.0])
    periods = jnp.asarray([0.0, np.pi, np.pi, np.pi])
    start = jnp.asarray([0.0, 0.3, -6.0, 1.9])
    q = jnp.asarray([0.9, 0.3 + 2 * np.pi + 0.2, -6.0 + np.pi - 0.1, 1.9 - np.pi + 0.05])
    out = np.asarray(nearest_look_alike(q, start, periods, lower, upper))
    assert out[0] == np.float32(0.9)  # no look-alike turn
    np.testing.assert_allclose(out[1], 0.5, atol=1e-5)  # two half turns down
    # Nearest the start is -6 - 0.1, which the limits of -2 pi still allow.
    np.testing.assert_allclose(out[2], -6.1, atol=1e-5)
    # Limits of +-2 leave one twin of -1.19 besides itself: 1.95, nearer the start's 1.9.
    np.testing.assert_allclose(out[3], 1.95, atol=1e-5)
    # Turning again changes nothing, to the last bit.
    again = np.asarray(nearest_look_alike(jnp.asarray(out), start, periods, lower, upper))
    np.testing.assert_array_equal(again, out)
    # A turn that would leave the limits is not taken.
    blocked = np.asarray(nearest_look_alike(jnp.asarray([0.0, 0.0, 0.0, -1.0]), jnp.asarray([0.0, 0.0, 0.0, 1.9]),
                                            periods, lower, jnp.asarray([1.0, 2 * np.pi, 2 * np.pi, 1.95])))
    assert blocked[3] == np.float32(-1.0)


def test_a_joint_with_a_look_alike_turn_is_swept_over_one_turn_of_it():
    lower, upper = jnp.asarray([-1.0, -2 * np.pi]), jnp.asarray([1.0, 2 * np.pi])
    q = jnp.asarray([0.2, 5.0])
    values = np.asarray(sweep_values(lower, upper, q, 8, jnp.asarray([0.0, np.pi])))
    np.testing.assert_allclose(values[0], np.linspace(-1.0, 1.0, 8), atol=1e-6)  # a period it cannot span: the range
    around = 5.0 + (np.arange(8) / 8 - 0.5) * np.pi
    np.testing.assert_allclose(values[1], np.where(around > 2 * np.pi, around - np.pi, around), atol=1e-5)
    # Without the turn, the one-turn rule of a joint wider than a turn.
    np.testing.assert_allclose(np.asarray(sweep_values(lower, upper, q, 8, jnp.zeros(2)))[1],
                               np.asarray(sweep_values(lower, upper, q, 8))[1])


def _half_turn_tree(node_q):
    """A tree of the start (the origin) and one node at ``node_q``."""
    q = np.zeros((4, D), np.float32)
    q[1] = node_q
    tree = init_tree(4, jnp.zeros(D, jnp.float32), 1.0, jnp.zeros(D, jnp.float32), ())
    return tree._replace(q=jnp.asarray(q), loss=jnp.asarray([1.0, 0.1, 5.0, 5.0], jnp.float32),
                         parent=jnp.asarray([-1, 0, -1, -1], jnp.int32), count=jnp.asarray(2, jnp.int32))


@pytest.mark.parametrize("sweep_points", [0, 17])
def test_the_polish_takes_the_look_alike_nearest_the_start(sweep_points):
    """The node sits half a turn from the goal in a joint whose image repeats every half turn: with the
    turn declared, the polish starts from the node turned back (nearest the start) and ends at the goal,
    in one descent; without it, at the far look-alike; a ball on the turned segment keeps the node."""
    goal = jnp.asarray([0.3, -0.2, 0.1, 0.4], jnp.float32)
    node_q = goal + jnp.asarray([0.04, -0.03, 0.02, np.pi + 0.05], jnp.float32)
    lower, upper = jnp.asarray([-1.0, -1.0, -1.0, -2 * np.pi]), jnp.asarray([1.0, 1.0, 1.0, 2 * np.pi])
    space = CSpaceBalls(jnp.full((1, D), 10.0), jnp.asarray([0.1]), lower, upper)
    periods = jnp.asarray([0.0, 0.0, 0.0, np.pi], jnp.float32)
    config = RefineConfig(steps=100, learning_rate=5e-3, sweep_points=sweep_points)
    run = jax.jit(polish_best, static_argnums=0)
    tree = _half_turn_tree(node_q)
    node, _, near = run(config, TurnGoal(goal, np.pi, 0.01), space, tree, periods)
    assert int(node) == 1 and bool(near.turned) and bool(near.accepted) and int(near.descents) == 1
    np.testing.assert_allclose(near.q, goal, atol=0.02)
    assert float(near.moved) == pytest.approx(np.pi, abs=0.1)  # from the node, the path's last point
    _, _, far = run(config, TurnGoal(goal, np.pi, 0.01), space, tree, None)
    assert not bool(far.turned)
    np.testing.assert_allclose(far.q, goal + jnp.asarray([0, 0, 0, np.pi]), atol=0.02)
    blocked = CSpaceBalls(jnp.asarray([[0.3, -0.2, 0.1, 0.4 + np.pi / 2]]), jnp.asarray([0.2]), lower, upper)
    _, _, kept = run(config, TurnGoal(goal, np.pi, 0.01), blocked, tree, periods)
    assert bool(kept.turned) and not bool(kept.accepted)
    np.testing.assert_array_equal(kept.q, node_q)


@pytest.mark.slow  # compiles a planner with its polish
def test_planner_polishes_from_the_look_alike_nearest_the_start_of_a_robot_that_declares_one():
    """The Planner hands its robot's look-alike turns to the polish: a tree turned half a turn in wrist 3
    (the round flange of the bare UR5e looks the same; declared here) is polished from its turn back."""
    from visual_fixtures import SIZE, tiny_planner
    from vrrt_jax.api import Planner
    from vrrt_jax.kinematics import make_kinematics
    from vrrt_jax.render.gaussians import render_q

    robot, rg, small = tiny_planner()
    config = RefineConfig(steps=10, learning_rate=3e-3, sweep_points=0)
    q_goal = np.clip(robot.q_start + np.array([0.15, -0.1, 0.12, 0.0, 0.0, 0.0]), robot.lower, robot.upper)
    goal = np.asarray(render_q(rg, make_kinematics(robot), jnp.asarray(q_goal, jnp.float32), robot.camera(2 * SIZE),
                               jnp.ones(3), small.raster).rgb)
    wrist = robot.joint_names.index("wrist_3_joint")
    turned_robot = dataclasses.replace(robot, look_alike_turns=(("wrist_3_joint", np.pi),))
    planner = Planner(turned_robot, rg, size=SIZE, config=small.config, params=small.params, checker=small.checker,
                      refine_size=2 * SIZE, refine=config)
    problem, fine = planner._goal_problem(goal, None, None, (1.0, 1.0, 1.0), None, None)
    result, _, _ = planner.run(problem, seed=0, fine=fine)
    turn = np.zeros(robot.dof, np.float32)
    turn[wrist] = np.pi
    tree = result.tree._replace(q=result.tree.q.at[1:].add(turn))  # every node but the root (the start)
    report, refined, _ = planner.refine_result(result._replace(tree=tree), fine, problem)
    assert report["turned"] and report["accepted"] and report["evaluations"] >= 1 and report["descents"] == 1
    final = np.asarray(refined.final_q)
    assert abs(final[wrist] - robot.q_start[wrist]) < 0.6  # not the tree's pi away
    assert report["moved"] > 2.5  # from the turned node, the path's last point before the polish
