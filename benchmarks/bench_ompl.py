"""Cross-check our explicit-goal RRT* against OMPL's RRT* and RRTConnect.

Same problems (generated scenes of ten boxes, goals at the benchmark's bin
distances, start and goal free) and the same validity checker for everyone:
a configuration is valid iff ``SceneValidity.node_free`` (joint limits + the
planner's collision checker) says so, and an edge iff every configuration
along it, no joint moving more than 0.01 rad between checks, is valid (what
our RRT* checks; for OMPL a ``MotionValidator`` calling the jitted
``collision.edge_is_free``). Our RRT* is ``baselines.rrt_star`` with the
benchmark settings of method ``rrt_star`` (the explicit-goal planner of
Dr.Robot + RRT* and, without rewiring, of the dataset's feasibility test),
compiled once and timed per problem. OMPL runs with its default ranges; RRT*
uses its whole time budget (it is asymptotically optimal and keeps
improving), RRTConnect stops at its first solution; their path lengths are
reported raw and after ``PathSimplifier.simplifyMax``. Every returned path is
re-checked with our path checker and with C MuJoCo on the original meshes.

    pip install -e ".[ompl]"
    python benchmarks/bench_ompl.py --robots ur5e,panda --per-bin 2 --time 10

Writes ``benchmarks/results/ompl_crosscheck_<device>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import vrrt_jax  # noqa: F401  (GL backend)


def make_problems(robot, n_scenes: int, bins, per_bin: int, seed: int):
    """[(scene, q_goal, bin)]: goals with a free start and goal in their scene."""
    import jax.numpy as jnp

    from vrrt_jax.bench.dataset import sample_goal_candidates
    from vrrt_jax.collision import make_checker
    from vrrt_jax.planning.validity import scene_validity, start_free_test
    from vrrt_jax.scene import generate_scene

    checker = make_checker(robot, n_slots=10)
    accept = start_free_test(checker, robot)
    scenes = [generate_scene(robot, seed * 1000 + k, accept=accept) for k in range(n_scenes)]
    rng = np.random.default_rng([seed, 7])
    problems = []
    for b in bins:
        for i in range(per_bin):
            scene = scenes[(len(problems)) % n_scenes]
            v = scene_validity(checker, scene, robot)
            for q in sample_goal_candidates(robot, rng, b, 0.25, 64):
                if bool(v.node_free(jnp.asarray(q, jnp.float32))):
                    problems.append((scene, q, b))
                    break
    return checker, problems


class Ours:
    """Explicit-goal RRT* of the benchmark (method ``rrt_star``), compiled once."""

    def __init__(self, robot, checker, max_iterations: int | None = None):
        import jax

        from vrrt_jax.bench.methods import METHODS
        from vrrt_jax.planning.baselines import rrt_star

        m = METHODS["rrt_star"]
        if max_iterations is not None:
            m = m.with_overrides({"rrt.max_iterations": max_iterations})
        self.config, self.params = m.planner_config(), m.rrt_params()
        self.robot, self.checker = robot, checker
        self._fn = jax.jit(lambda problem, goal, key: rrt_star(self.config, problem, goal, key, self.params))
        self._compiled = None

    def problem(self, scene):
        import jax.numpy as jnp

        from vrrt_jax.planning.objectives import ConfigurationGoal
        from vrrt_jax.planning.validity import scene_validity
        from vrrt_jax.planning.vrrt import make_problem

        r = self.robot
        return make_problem(r.q_start, r.lower, r.upper, ConfigurationGoal(jnp.zeros(r.dof)),
                            scene_validity(self.checker, scene, r))

    def solve(self, scene, q_goal, seed: int):
        import jax
        import jax.numpy as jnp

        from vrrt_jax.planning.vrrt import GOAL_REACHED

        problem = self.problem(scene)
        goal = jnp.asarray(q_goal, jnp.float32)
        key = jax.random.key(seed)
        compile_s = 0.0
        if self._compiled is None:
            t0 = time.perf_counter()
            self._compiled = self._fn.lower(problem, goal, key).compile()
            compile_s = time.perf_counter() - t0
        compiled = self._compiled
        t0 = time.perf_counter()
        r = jax.block_until_ready(compiled(problem, goal, key))
        seconds = time.perf_counter() - t0
        n = int(r.path_points)
        return {"success": bool(int(r.stop_reason) == GOAL_REACHED), "seconds": seconds, "compile_seconds": compile_s,
                "path_length": float(r.path_length), "path": np.asarray(r.path[:n], np.float64),
                "iterations": int(r.iterations)}


class OmplPlanners:
    """OMPL RRT* and RRTConnect with our node and edge validity."""

    def __init__(self, robot, checker, resolution: float = 0.01):
        import jax
        import jax.numpy as jnp
        from ompl import base as ob

        from vrrt_jax import collision

        self.ob = ob
        self.robot, self.checker = robot, checker
        d = robot.dof
        self.space = ob.RealVectorStateSpace(d)
        bounds = ob.RealVectorBounds(d)
        for i in range(d):
            bounds.setLow(i, float(robot.lower[i]))
            bounds.setHigh(i, float(robot.upper[i]))
        self.space.setBounds(bounds)
        lower = jnp.asarray(robot.lower, jnp.float32)
        upper = jnp.asarray(robot.upper, jnp.float32)

        def node(boxes, q):
            in_limits = jnp.all((q >= lower - 1e-6) & (q <= upper + 1e-6))
            return in_limits & collision.is_free(checker, q, boxes)

        def edge(boxes, a, b):
            return node(boxes, a) & node(boxes, b) & collision.edge_is_free(checker, a, b, boxes, resolution)

        self._node = jax.jit(node)
        self._edge = jax.jit(edge)
        self.calls = {"node": 0, "edge": 0}

    def _si(self, boxes):
        ob = self.ob
        d = self.robot.dof
        outer = self

        def vec(s):
            return np.fromiter((s[i] for i in range(d)), np.float32, d)

        class Valid(ob.StateValidityChecker):
            def isValid(self, s):
                outer.calls["node"] += 1
                return bool(outer._node(boxes, vec(s)))

        class Motion(ob.MotionValidator):
            def checkMotion(self, s1, s2, *args):
                if args:  # the lastValid overload: not used by RRT*, RRTConnect or the simplifier
                    raise NotImplementedError("checkMotion with lastValid")
                outer.calls["edge"] += 1
                return bool(outer._edge(boxes, vec(s1), vec(s2)))

        si = ob.SpaceInformation(self.space)
        self._keep = (Valid(si), Motion(si))  # OMPL holds raw pointers: keep the Python objects alive
        si.setStateValidityChecker(self._keep[0])
        si.setMotionValidator(self._keep[1])
        si.setup()
        return si

    def solve(self, planner: str, scene, q_goal, time_limit: float):
        from ompl import geometric as og
        from ompl import util as ou

        import jax.numpy as jnp

        ob = self.ob
        ou.setLogLevel(ou.LOG_WARN)
        boxes = tuple(jnp.asarray(a, jnp.float32) for a in scene.arrays(self.checker.n_slots))
        self._node(boxes, jnp.asarray(self.robot.q_start, jnp.float32))  # compile outside the timing
        self._edge(boxes, jnp.asarray(self.robot.q_start, jnp.float32), jnp.asarray(q_goal, jnp.float32))
        si = self._si(boxes)
        start, goal = si.allocState(), si.allocState()
        for i in range(self.robot.dof):
            start[i] = float(self.robot.q_start[i])
            goal[i] = float(q_goal[i])
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(start, goal, 1e-6)
        pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        p = {"rrt_star": og.RRTstar, "rrt_connect": og.RRTConnect}[planner](si)
        p.setProblemDefinition(pdef)
        p.setup()
        self.calls = {"node": 0, "edge": 0}
        t0 = time.perf_counter()
        status = p.solve(time_limit)
        seconds = time.perf_counter() - t0
        exact = bool(pdef.hasExactSolution())
        out = {"success": exact, "seconds": seconds, "status": str(status), **{f"{k}_checks": v for k, v in self.calls.items()}}
        if exact:
            path = pdef.getSolutionPath()
            out["path_length_raw"] = float(path.length())
            t1 = time.perf_counter()
            og.PathSimplifier(si).simplifyMax(path)
            out["simplify_seconds"] = time.perf_counter() - t1
            out["path_length"] = float(path.length())
            d = self.robot.dof
            out["path"] = np.array([[path.getState(k)[i] for i in range(d)] for k in range(path.getStateCount())])
        return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", default="ur5e,panda")
    ap.add_argument("--bins", default="0.5,1.5,2.5")
    ap.add_argument("--per-bin", type=int, default=2)
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--time", type=float, default=10.0, help="OMPL time budget per problem (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ours-max-iterations", type=int, default=None,
                    help="iteration limit of our RRT* (default: the benchmark's rrt_star setting, 2000)")
    ap.add_argument("--out", default=None, help="results stem (default benchmarks/results/ompl_crosscheck_<device>)")
    ap.add_argument("--from-json", help="only rewrite the markdown of an earlier run's JSON")
    args = ap.parse_args(argv)
    if args.from_json:
        import json

        from vrrt_jax.io import write_text_atomic

        with open(args.from_json) as f:
            payload = json.load(f)
        rows = payload.pop("rows")
        write_text_atomic(args.from_json[: -len(".json")] + ".md", markdown(payload, rows))
        return 0
    try:
        from ompl import util as ou
    except ImportError:
        print("bench_ompl: OMPL is not installed (pip install -e '.[ompl]')", file=sys.stderr)
        return 2
    ou.RNG.setSeed(args.seed + 1)  # once, before OMPL samples anything (its sampling is then reproducible)

    from vrrt_jax.bench.context import PATH_RESOLUTION
    from vrrt_jax.bench.stamp import device_name, stamp, write_results
    from vrrt_jax.collision import path_is_free
    from vrrt_jax.robots import get_robot
    from vrrt_jax.bench.dataset import mujoco_path_collides
    import jax
    import jax.numpy as jnp

    bins = [float(b) for b in args.bins.split(",")]
    rows = []
    for name in args.robots.split(","):
        robot = get_robot(name)
        checker, problems = make_problems(robot, args.scenes, bins, args.per_bin, args.seed)
        ours, ompl_p = Ours(robot, checker, args.ours_max_iterations), OmplPlanners(robot, checker)
        free = jax.jit(lambda path, boxes: path_is_free(checker, path, boxes, PATH_RESOLUTION))
        for k, (scene, q_goal, b) in enumerate(problems):
            boxes = tuple(jnp.asarray(a, jnp.float32) for a in scene.arrays(checker.n_slots))
            results = {"ours_rrt_star": ours.solve(scene, q_goal, args.seed + k)}
            for planner in ("rrt_star", "rrt_connect"):
                results[f"ompl_{planner}"] = ompl_p.solve(planner, scene, q_goal, args.time)
            for key, r in results.items():
                path = r.pop("path", None)
                if path is not None and len(path):
                    r["path_free_checker"] = bool(free(jnp.asarray(path, jnp.float32), boxes))
                    r["path_free_mujoco"] = not mujoco_path_collides(robot, scene, path, resolution=PATH_RESOLUTION)
                    r["end_error"] = float(np.max(np.abs(path[-1] - q_goal)))
                row = {"robot": name, "problem": k, "bin": b, "distance": float(np.linalg.norm(q_goal - robot.q_start)),
                       "scene_seed": scene.seed, "planner": key, **r}
                rows.append(row)
                print({x: (round(y, 4) if isinstance(y, float) else y) for x, y in row.items()}, flush=True)
    meta = stamp({"robots": args.robots, "ours": {"method": "rrt_star", "max_iterations": args.ours_max_iterations or 2000},
                  "bins": bins, "per_bin": args.per_bin, "scenes": args.scenes,
                  "ompl_time_budget_s": args.time, "seed": args.seed, "edge_resolution_rad": PATH_RESOLUTION})
    try:
        import importlib.metadata

        meta["versions"]["ompl"] = importlib.metadata.version("ompl")
    except Exception:  # noqa: BLE001
        pass
    stem = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", f"ompl_crosscheck_{device_name()}")
    write_results(stem, {**meta, "rows": rows}, markdown(meta, rows))
    print(f"wrote {stem}.json, {stem}.md")
    return 0


def markdown(meta: dict, rows: list[dict]) -> str:
    from vrrt_jax.bench.stamp import markdown_stamp, markdown_table

    summary = {}
    for r in rows:
        s = summary.setdefault((r["robot"], r["planner"]), {"n": 0, "success": 0, "pl": [], "pl_raw": [], "t": []})
        s["n"] += 1
        if r["success"]:
            s["success"] += 1
            s["pl"].append(r["path_length"])
            if "path_length_raw" in r:
                s["pl_raw"].append(r["path_length_raw"])
            s["t"].append(r["seconds"])
    md_rows = []
    for (robot, planner), s in summary.items():
        md_rows.append([robot, planner, f"{s['success']}/{s['n']}",
                        f"{np.mean(s['pl']):.3f}" if s["pl"] else "–",
                        f"{np.mean(s['pl_raw']):.3f}" if s["pl_raw"] else "–",
                        f"{np.mean(s['t']):.3f}" if s["t"] else "–"])
    budget = meta["settings"]["ompl_time_budget_s"]
    ours_iters = meta["settings"].get("ours", {}).get("max_iterations")
    return ("# Explicit-goal RRT*: ours vs OMPL (same problems, same node and edge validity)\n\n" + markdown_stamp(meta)
            + f"OMPL {meta['versions'].get('ompl')}, time budget {budget} s per problem (RRT* uses all of it; "
            "RRTConnect stops at its first solution); OMPL's validity callbacks are jitted JAX calls from Python. "
            f"Ours: benchmark method rrt_star (iteration limit {ours_iters}), compiled once, timed per problem. "
            "PL: ours after its shortcutting, OMPL after simplifyMax; PL raw: OMPL before simplifyMax (ours not "
            "recorded). Means over solved problems.\n\n"
            + markdown_table(["robot", "planner", "solved", "PL (rad)", "PL raw (rad)", "time (s)"], md_rows)
            + "\nPer problem (bin = target ||q_start - q_goal||; every returned path re-checked with our path "
            "checker and C MuJoCo on the meshes; our unsolved runs stopped when the tree (8192 nodes) was full):\n\n"
            + markdown_table(["robot", "problem", "bin", "distance", "planner", "solved", "PL", "time (s)",
                              "iterations (ours)", "free (checker)", "free (MuJoCo)"],
                             [[r["robot"], r["problem"], r["bin"], f"{r['distance']:.2f}", r["planner"], r["success"],
                               f"{r['path_length']:.3f}" if r["success"] else "–", f"{r['seconds']:.3f}",
                               r.get("iterations", "–"), r.get("path_free_checker", "–"), r.get("path_free_mujoco", "–")]
                              for r in rows]))


if __name__ == "__main__":
    sys.exit(main())
