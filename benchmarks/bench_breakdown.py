"""Where a vRRT iteration's time goes (the paper's Tab. S4), and the plan's memory.

    python benchmarks/bench_breakdown.py [--robots panda,ur5e,fetch] [--size 96] [--batch 32] [--capacity 4096]
                                         [--iterations 20] [--repeats 5] [--time-limit S] [--models DIR]

For a real problem per robot (a generated scene of ten boxes, a goal about
1 rad from the start, its MuJoCo image; shipped Gaussians, the default camera,
the planner's collision checker, exactly what ``api.Planner`` assembles), the
four parts of an iteration are timed each as its own jitted function, with the
planner's shapes and settings (``PlannerConfig``, ``PlannerParams`` traced as
in ``plan``), on a tree grown by the planner itself to about half its capacity:

* rendering: the objective's loss and gradient vmapped over the iteration's
  batch of children (``VisualGoal.value_and_grad``, ``planning_raster``);
* frontier sampling: top-M selection by loss and the parents' ranks
  (``frontier.frontier`` + ``frontier.sample_ranks``);
* tree operations: the two nearest-node searches of an expansion over the
  padded capacity, the RRT* neighbours, parent choice, insertion and rewiring
  (with the exact path-cost recomputation it ends with);
* collision checking: every child's edge from its parent and, with rewiring,
  the edges to its K neighbours, ``edge_points`` configurations each
  (``rrt_star.segment_free`` of ``SceneValidity.node_free``).

Each is the median of ``--repeats`` calls after a warm-up, with
``block_until_ready``. The whole iteration comes from ``plan`` itself (the
stop rule off): the median time of a plan of ``--iterations`` iterations minus
that of a plan of 0 iterations (root render, tree set-up, path extraction and
shortcutting, which every plan pays once), over the iterations run. "other" is
the whole minus the parts: expansion arithmetic (steering, optimizer steps,
random draws, gathers), masks, best-loss and history updates and the loop
itself, less whatever XLA overlaps or fuses across parts inside the one
program (the parts are timed apart, so none of that overlap is credited to
them; a negative "other" would say the parts overlap).

Memory: ``memory_analysis()`` of the compiled plan (argument, output, temp
and generated-code bytes; null where the backend gives none), the device's
peak bytes in use where it reports them (null on the CPU), and the tree's own
bytes. Writes ``benchmarks/results/breakdown_<device>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401  (GL backend before mujoco)
from vrrt_jax.api import Planner
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.planning import frontier as frontier_lib
from vrrt_jax.planning.rrt_star import choose_parents, neighbours, rewire, segment_free
from vrrt_jax.planning.tree import insert, nearest
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams, _expand, plan

COMPONENTS = ("rendering", "frontier sampling", "tree operations", "collision checking")
MEMORY_FIELDS = ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes", "alias_size_in_bytes",
                 "generated_code_size_in_bytes")


# ----------------------------------------------------------------- helpers
def make_problem(robot, planner: Planner, size: int, seed: int = 0):
    """A demo-style problem: generated scene (start free), reachable goal ~1 rad away, its MuJoCo image."""
    from vrrt_jax.demo import sample_goal
    from vrrt_jax.planning.validity import start_free_test
    from vrrt_jax.render.mujoco import MujocoRenderer
    from vrrt_jax.scene import generate_scene

    scene = generate_scene(robot, seed, accept=start_free_test(planner.checker, robot))
    q_goal = sample_goal(robot, scene, np.random.default_rng(seed))
    with MujocoRenderer(robot, scene, width=size, height=size) as r:
        rgb = r.render(q_goal, robot.camera(size), depth=False).rgb
    return planner.problem(rgb, scene=scene), q_goal


def compile_fn(fn, args, donate=()):
    """(compiled, compile seconds)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn, donate_argnums=donate).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def median_seconds(compiled, make_args, repeats: int) -> tuple[float, list[float]]:
    """Median wall time of ``compiled(*make_args())`` over ``repeats`` calls after one warm-up.

    ``make_args`` is called (and its result made ready) outside the timed region,
    so donated inputs can be fresh copies.
    """
    jax.block_until_ready(compiled(*make_args()))
    times = []
    for _ in range(repeats):
        args = jax.block_until_ready(make_args())
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), times


def memory_stats(compiled) -> dict | None:
    """``memory_analysis()`` of a compiled program as ints, or None where the backend has none."""
    try:
        m = compiled.memory_analysis()
    except (AttributeError, NotImplementedError, RuntimeError):  # pragma: no cover - backend dependent
        return None
    if m is None:
        return None
    out = {}
    for f in MEMORY_FIELDS:
        v = getattr(m, f, None)
        out[f] = None if v is None else int(v)
    return out


def device_peak_bytes() -> int | None:
    """Peak bytes in use on the first device, where it reports it (not on the CPU)."""
    stats = jax.devices()[0].memory_stats()
    if not stats or "peak_bytes_in_use" not in stats:
        return None
    return int(stats["peak_bytes_in_use"])


def nbytes(tree) -> int:
    """Bytes of a pytree's leaves as JAX holds them (float64 host arrays count as float32 without x64)."""
    total = 0
    for x in jax.tree.leaves(tree):
        shape, dtype = np.shape(x), getattr(x, "dtype", None) or np.asarray(x).dtype
        total += math.prod(shape) * np.dtype(jax.dtypes.canonicalize_dtype(dtype)).itemsize
    return int(total)


def copy_tree(x):
    return jax.tree.map(jnp.copy, x)


# ----------------------------------------------------------------- parts
def component_functions(config: PlannerConfig):
    """The four parts of ``vrrt._iteration``, each a pure function of traced inputs."""
    B, K, P = config.batch_size, config.rewire_neighbours, config.edge_points

    def rendering(objective, q):
        return jax.vmap(objective.value_and_grad)(q)

    def frontier_sampling(params, tree, key):
        k_rank, k_from = jax.random.split(key)
        front_idx, m = frontier_lib.frontier(tree, config.frontier_size)
        rank = frontier_lib.sample_ranks(k_rank, config.frontier_strategy, params.kappa, m, params.top_k, (B,))
        from_frontier = jax.random.uniform(k_from, (B,)) < params.frontier_ratio
        return front_idx[rank], from_frontier

    def collision_checking(params, validity, q_parent, q_new, q_nb):
        edge_free = jax.vmap(lambda a, b: segment_free(validity.node_free, a, b, P, params.edge_resolution))
        parent_edges = edge_free(q_parent, q_new)
        if K == 0:
            return parent_edges, jnp.zeros((B, 0), bool)
        return parent_edges, jax.vmap(edge_free)(q_nb, jnp.broadcast_to(q_new[:, None, :], q_nb.shape))

    def tree_operations(params, tree, target, q_rand, q_new, parent, loss, grad, state, kind, keep, nb_edge_free,
                        iteration):
        p_target = nearest(tree, target)  # exploration: nearest node to the steering target
        p_rand = nearest(tree, q_rand)  # exploitation from a uniform sample
        origin = parent
        if K > 0:
            nb_idx, nb_dist, usable = neighbours(tree, q_new, K, params.rewire_radius)
            nb_free = usable & nb_edge_free
            parent = choose_parents(tree, q_new, parent, nb_idx, nb_dist, nb_free)
        tree, new_index = insert(tree, keep, q_new, parent, origin, loss, grad, state, kind, iteration)
        n_rewired = jnp.zeros((), jnp.int32)
        if K > 0:
            tree, n_rewired = rewire(tree, new_index, nb_idx, nb_dist, nb_free)
        return tree, p_target, p_rand, n_rewired

    return rendering, frontier_sampling, collision_checking, tree_operations


def breakdown(robot, *, size: int, config: PlannerConfig, iterations: int, repeats: int, plan_repeats: int,
              fill_iterations: int, gaussians=None, seed: int = 0) -> dict:
    """Time the parts and the whole iteration for one robot; returns a JSON-able dict."""
    planner = Planner(robot, gaussians, size=size, config=config)
    problem, _ = make_problem(robot, planner, size, seed)
    B, K, P = config.batch_size, config.rewire_neighbours, config.edge_points
    d = robot.dof
    key = jax.random.key(seed)
    base = PlannerParams(stop_tolerance=-1.0, patience=2**30)  # stop rule off: |change| < -1 never holds

    def params_for(n):
        return dataclasses.replace(base, max_iterations=int(n)).as_arrays()

    # ---- the whole plan: one compilation for every iteration count (max_iterations is traced)
    t0 = time.perf_counter()
    plan_c = jax.jit(plan, static_argnums=0).lower(config, params_for(iterations), problem, key).compile()
    plan_compile_s = time.perf_counter() - t0
    memory = memory_stats(plan_c)

    # The tree the parts run on: grown by the planner (this call is also the warm-up).
    filled = jax.block_until_ready(plan_c(params_for(fill_iterations), problem, key))
    tree = filled.tree
    count = int(tree.count)

    def time_plan(n):
        times, its = [], None  # no warm-up needed: the fill plan above ran this executable
        for _ in range(plan_repeats):
            t0 = time.perf_counter()
            r = jax.block_until_ready(plan_c(params_for(n), problem, key))
            times.append(time.perf_counter() - t0)
            its = int(r.iterations)
        return float(np.median(times)), times, its

    t_n, times_n, its = time_plan(iterations)
    t_0, times_0, its0 = time_plan(0)
    assert its0 == 0, its0
    if its < 1:
        raise RuntimeError(f"plan ran {its} iterations (capacity {config.capacity}, batch {B}): nothing to time")
    whole_s = (t_n - t_0) / its

    # ---- inputs for the parts, as the planner makes them on this tree
    params = base.as_arrays()
    k_expand, k_front, k_rand, k_target = jax.random.split(jax.random.fold_in(key, 7), 4)
    q_new, parent, state, kind = jax.jit(lambda p, pr, t, k: _expand(config, p, pr, t, k))(params, problem, tree, k_expand)
    q_parent = tree.q[parent]
    q_rand = jax.random.uniform(k_rand, (B, d), minval=problem.lower, maxval=problem.upper)
    target = q_rand + 0.1 * jax.random.normal(k_target, (B, d))
    if K > 0:
        nb_idx, _, _ = neighbours(tree, q_new, K, params.rewire_radius)
        q_nb = tree.q[nb_idx]
    else:
        q_nb = jnp.zeros((B, 0, d), jnp.float32)

    rendering, frontier_sampling, collision_checking, tree_operations = component_functions(config)
    parts, compile_s, part_memory, raw = {}, {}, {}, {}

    def measure(name, fn, args, donate=(), fresh=None):
        compiled, compile_s[name] = compile_fn(fn, args, donate)
        part_memory[name] = memory_stats(compiled)
        make = fresh or (lambda: args)
        parts[name], raw[name] = median_seconds(compiled, make, repeats)
        return compiled(*make())

    loss, grad = measure("rendering", rendering, (problem.objective, q_new))
    measure("frontier sampling", frontier_sampling, (params, tree, k_front))
    parent_free, nb_edge_free = measure("collision checking", collision_checking,
                                        (params, problem.validity, q_parent, q_new, q_nb))
    in_limits = jnp.all((q_new >= problem.lower) & (q_new <= problem.upper), axis=-1)
    keep = in_limits & parent_free & jnp.isfinite(loss)
    iteration = jnp.asarray(its + 1, jnp.int32)
    tree_args = (params, tree, target, q_rand, q_new, parent, loss, grad, state, kind, keep, nb_edge_free, iteration)
    measure("tree operations", tree_operations, tree_args, donate=(1,),
            fresh=lambda: (params, copy_tree(tree), *tree_args[2:]))

    parts_sum = sum(parts.values())
    other = whole_s - parts_sum
    share = {k: 100.0 * v / whole_s for k, v in parts.items()}
    share["other"] = 100.0 * other / whole_s
    return {
        "robot": robot.name,
        "dof": d,
        "n_gaussians": int(planner.gaussians.means.shape[0]),
        "tree_count": count,
        "fill_iterations": fill_iterations,
        "iterations_timed": its,
        "ms_per_iteration": {**{k: 1e3 * v for k, v in parts.items()}, "other": 1e3 * other, "whole": 1e3 * whole_s},
        "share_percent": share,
        "parts_sum_ms": 1e3 * parts_sum,
        "parts_overlap": other < 0,
        "plan_seconds": {"n_iterations": t_n, "zero_iterations": t_0, "per_iteration_naive": t_n / its,
                         "repeats_n": times_n, "repeats_zero": times_0},
        "per_plan_overhead_ms": 1e3 * t_0,
        "part_repeats_s": raw,
        "compile_seconds": {"plan": plan_compile_s, **compile_s},
        "checks_per_iteration": {"renders": B, "edges": B * (1 + K), "configurations": B * (1 + K) * P},
        "memory": {
            "plan": memory,
            "parts": part_memory,
            "device_peak_bytes": device_peak_bytes(),
            "tree_bytes": nbytes(tree),
            "tree_bytes_by_field": {f: nbytes(getattr(tree, f)) for f in tree._fields},
            "problem_bytes": nbytes(problem),
        },
        "loadavg_end": list(os.getloadavg()),
    }


# ----------------------------------------------------------------- report
def _mib(b):
    return "n/a" if b is None else f"{b / 2**20:.2f}"


def markdown(meta: dict, results: list[dict]) -> str:
    s = meta["settings"]
    rows = []
    for r in results:
        ms, sh = r["ms_per_iteration"], r["share_percent"]
        spread = {k: f"{1e3 * min(v):.2f} - {1e3 * max(v):.2f}" for k, v in r["part_repeats_s"].items()}
        ps, its = r["plan_seconds"], r["iterations_timed"]
        spread["whole"] = (f"{1e3 * (min(ps['repeats_n']) - ps['zero_iterations']) / its:.2f} - "
                           f"{1e3 * (max(ps['repeats_n']) - ps['zero_iterations']) / its:.2f}")
        for name in (*COMPONENTS, "other"):
            rows.append([r["robot"], name, f"{ms[name]:.2f}", spread.get(name, ""), f"{sh[name]:.1f} %"])
        rows.append([r["robot"], "**whole iteration**", f"**{ms['whole']:.2f}**", spread["whole"], "100.0 %"])
    mem_rows = []
    for r in results:
        m = r["memory"]
        p = m["plan"] or {}
        mem_rows.append([r["robot"], _mib(p.get("argument_size_in_bytes")), _mib(p.get("output_size_in_bytes")),
                         _mib(p.get("temp_size_in_bytes")), _mib(m["tree_bytes"]), _mib(m["device_peak_bytes"]),
                         _mib((m["parts"].get("rendering") or {}).get("temp_size_in_bytes"))])
    other_rows = [[r["robot"], r["tree_count"], r["iterations_timed"], f"{r['per_plan_overhead_ms']:.0f}",
                   f"{1e3 * r['plan_seconds']['per_iteration_naive']:.2f}", f"{r['compile_seconds']['plan']:.0f}",
                   " ".join(f"{x:.2f}" for x in r["loadavg_end"])] for r in results]
    c = s["config"]
    return (
        "# vRRT cost breakdown per iteration (Tab. S4)\n\n" + markdown_stamp(meta)
        + f"\n{s['size']}x{s['size']} goal image, batch {c['batch_size']}, capacity {c['capacity']}, frontier "
          f"{c['frontier_size']}, K = {c['rewire_neighbours']} rewiring neighbours, {c['edge_points']} configurations "
          f"per edge; parts timed apart (median of {s['repeats']} after a warm-up) on the planner's own tree; whole "
          f"iteration = (plan of {s['iterations']} iterations - plan of 0) / iterations (median of "
          f"{s['plan_repeats']}). Load average at the start: {' '.join(f'{x:.2f}' for x in s['loadavg_start'])} "
          f"({s['cores']} cores, shared).\n\n"
        + markdown_table(["robot", "component", "ms / iteration", "range of the repeats (ms)", "share"], rows)
        + "\n'other' = whole - parts: steering, optimizer steps, random draws, gathers, masks, history and the loop, "
          "less any overlap XLA finds across parts inside the one program (negative: the parts overlap). On a "
          "shared CPU the range of the repeats shows the load's noise: an 'other' smaller than the parts' ranges "
          "is not resolved.\n\n"
          "Memory (MiB; plan = `memory_analysis()` of the compiled `plan`, n/a where the backend gives none; "
          "device peak n/a on the CPU):\n\n"
        + markdown_table(["robot", "plan arguments", "plan outputs", "plan temp", "tree", "device peak",
                          "rendering temp (batch)"], mem_rows)
        + "\n" + markdown_table(["robot", "tree nodes (parts)", "iterations timed", "per-plan overhead (ms)",
                                 "plan / iterations (ms)", "plan compile (s)", "load at end"], other_rows)
        + "\nPer-plan overhead: the plan of 0 iterations (root render, tree set-up, path extraction, shortcutting), "
          "paid once per plan and left out of the per-iteration numbers.\n"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--size", type=int, default=96, help="goal image size (square)")
    p.add_argument("--batch", type=int, default=PlannerConfig.batch_size, help="PlannerConfig.batch_size")
    p.add_argument("--capacity", type=int, default=PlannerConfig.capacity, help="PlannerConfig.capacity (nodes)")
    p.add_argument("--frontier-size", type=int, default=PlannerConfig.frontier_size)
    p.add_argument("--iterations", type=int, default=20, help="iterations of the timed plan")
    p.add_argument("--fill-iterations", type=int, default=None,
                   help="iterations that grow the tree the parts are timed on (default: about half the capacity)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per part (median)")
    p.add_argument("--plan-repeats", type=int, default=3, help="timed plans per iteration count (median)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--models", help="folder with <robot>.npz (default: the shipped models)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    p.add_argument("--time-limit", type=float, default=float("inf"),
                   help="seconds; no new robot starts after this (results so far are written)")
    args = p.parse_args(argv)
    from vrrt_jax.render import checkpoint
    from vrrt_jax.robots import get_robot

    config = PlannerConfig(capacity=args.capacity, batch_size=args.batch,
                           frontier_size=min(args.frontier_size, args.capacity), history_length=1024)
    fill = args.fill_iterations
    if fill is None:
        fill = max(args.iterations, (config.capacity // 2) // config.batch_size)
    if (max(fill, args.iterations) * config.batch_size + 1) > config.capacity:
        p.error(f"--capacity {config.capacity} cannot hold {max(fill, args.iterations)} iterations of batch "
                f"{config.batch_size}")
    meta = stamp({"size": args.size, "config": dataclasses.asdict(config), "iterations": args.iterations,
                  "fill_iterations": fill, "repeats": args.repeats, "plan_repeats": args.plan_repeats,
                  "seed": args.seed, "models": args.models or "shipped", "loadavg_start": list(os.getloadavg()),
                  "cores": os.cpu_count(), "nice": os.nice(0)})
    stem = os.path.join(args.out, f"breakdown_{device_name()}")
    t_start = time.perf_counter()
    results = []
    md = markdown(meta, results)
    for name in args.robots.split(","):
        if time.perf_counter() - t_start > args.time_limit:
            print(f"time limit: {name} not started", flush=True)
            break
        robot = get_robot(name)
        rg = checkpoint.load(os.path.join(args.models, f"{name}.npz"), robot)[0] if args.models else None
        r = breakdown(robot, size=args.size, config=config, iterations=args.iterations, repeats=args.repeats,
                      plan_repeats=args.plan_repeats, fill_iterations=fill, gaussians=rg, seed=args.seed)
        results.append(r)
        md = markdown(meta, results)
        write_results(stem, {**meta, "results": results}, md)  # after every robot: a cut run keeps what it measured
        print(" | ".join(f"{k} {v:.2f} ms" for k, v in r["ms_per_iteration"].items()), flush=True)
    if not results:
        write_results(stem, {**meta, "results": results}, md)
    print(md)
    return stem


if __name__ == "__main__":
    main()
