"""Benchmark of the planner's collision checker (vrrt_jax.collision).

(a) Throughput of batched kinematics + collision (``jax.vmap(is_free)``, jitted)
    in configurations per second at several batch sizes, per robot and backend,
    with MJX kinematics alone for reference.
(b) Conservativeness against C MuJoCo on the original meshes: over N uniform
    random configurations per robot, spread over generated scenes, the number
    of configurations C MuJoCo finds colliding that the checker passes as free
    (must be 0) and the false-collision rate (checker says collision, C MuJoCo
    says free, over the configurations C MuJoCo says free), with a breakdown
    by pair.
(c) The same for straight joint-space edges (``--edges``, default ``--n``):
    half of planner length through uniform configurations, C MuJoCo checking
    every 0.001 rad; half *crossing*, grazes of C MuJoCo's free-space boundary
    whose ends are free in C MuJoCo and in the checker, so that only the
    checker's sampling along the edge (``edge_is_free``, 0.01 rad) can find
    the collision; the crossing edges are also checked at coarser steps to
    show the step's margin.

    python benchmarks/bench_collision.py [--n 5000] [--edges N] [--out benchmarks/results]

Writes ``collision_<device>.json`` and ``.md`` into ``--out`` (``--tag``
appends a suffix). The conservativeness part uses the first generated scenes
whose start pose keeps the clearance ``generate_scene`` promises (its default)
in C MuJoCo, with the boxes compiled in place; rejected seeds are listed.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import functools
import importlib.metadata
import inspect
import json
import os
import platform
import re
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from vrrt_jax import collision as C  # noqa: E402
from vrrt_jax.io import write_text_atomic  # noqa: E402
from vrrt_jax.robots import get_robot  # noqa: E402
from vrrt_jax.scene import generate_scene  # noqa: E402

TOL = 1e-6  # m: C MuJoCo penetration that counts as a collision
# m: the clearance scene.generate_scene promises at the start pose (its default)
START_CLEARANCE = float(inspect.signature(generate_scene).parameters["clearance"].default)
EDGE_RESOLUTION = 0.01  # rad: the checker's largest per-joint step along an edge (the planner's default)
ORACLE_RESOLUTION = 0.001  # rad: C MuJoCo's along the same edges
EDGE_SPAN_MIN, EDGE_SPAN_MAX = 0.04, 0.12  # rad: largest joint change of a planner edge (step .. edge_points-1 steps)
EXTEND_MAX, EXTEND_STEP = 0.4, 0.01
COARSE_RESOLUTIONS = (0.03, 0.1, 0.3)  # rad: crossing edges are also checked this coarsely (the step's safety margin)  # rad: crossing edges' ends move out this far to where the checker finds them free


def version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
            cwd=os.path.dirname(os.path.abspath(__file__)),
        )
        return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else None
    except (OSError, subprocess.SubprocessError):
        return None


def timed(fn, *args, min_time: float = 1.0, min_reps: int = 3) -> tuple[float, float]:
    """(compile + first call seconds, mean seconds per later call)."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    reps, t = 0, time.perf_counter()
    while reps < min_reps or time.perf_counter() - t < min_time:
        jax.block_until_ready(fn(*args))
        reps += 1
    return first, (time.perf_counter() - t) / reps


def throughput(robots, backends, batches, min_time, on_row=lambda rows: None) -> list[dict]:
    """Configurations per second of MJX kinematics and of each backend's ``is_free``; ``on_row(rows so far)``
    after every measurement (the caller writes them, so a run cut short keeps them)."""
    out = []
    free = jax.jit(jax.vmap(C.is_free, in_axes=(None, 0, None)))

    def kin(ch, q, boxes):
        _, d = C.forward(ch, q, boxes)
        return d.geom_xpos

    kin_b = jax.jit(jax.vmap(kin, in_axes=(None, 0, None)))
    for name in robots:
        robot = get_robot(name)
        boxes = tuple(jnp.asarray(a) for a in generate_scene(robot, 0).arrays(10))
        for B in batches:
            qs = jnp.asarray(robot.random_q(np.random.default_rng(B), B), dtype=jnp.float32)
            row = {"robot": name, "batch": B}
            ch = C.make_checker(robot)
            first, per = timed(kin_b, ch, qs, boxes, min_time=min_time)
            row["kinematics"] = {"configs_per_s": B / per, "us_per_config": per / B * 1e6, "compile_s": first}
            for backend in backends:
                ch = C.make_checker(robot, backend=backend)
                first, per = timed(free, ch, qs, boxes, min_time=min_time)
                row[backend] = {"configs_per_s": B / per, "us_per_config": per / B * 1e6, "compile_s": first}
            print(f"  {name:6s} batch {B:5d}: " + ", ".join(
                f"{k} {row[k]['configs_per_s']:,.0f}/s ({row[k]['us_per_config']:.1f} us)" for k in ["kinematics", *backends]
            ), flush=True)
            out.append(row)
            on_row(out)
    return out


def start_distance(ref: C.MujocoReference, robot) -> float:
    """C MuJoCo at the start pose: the exact distance from the robot to the
    boxes (up to 1 m), or the deepest checked self contact if there is one
    (robot geoms have no contact margin: ``check`` reports self distances
    only where they penetrate)."""
    self_d = ref.check(robot.q_start)["self"]
    box_d = ref.box_distance(robot.q_start, distmax=1.0)
    return min(box_d, self_d) if self_d < 0 else box_d


def batched_free(ch, boxes, chunk: int, qs: np.ndarray) -> np.ndarray:
    """is_free over [M, d] configurations in fixed-size chunks (one compile)."""
    d = qs.shape[1]
    return np.concatenate([
        np.asarray(_free_batch(ch, jnp.asarray(np.resize(qs[i:i + chunk], (chunk, d)), jnp.float32), boxes))[: len(qs[i:i + chunk])]
        for i in range(0, len(qs), chunk)
    ])


_free_batch = jax.jit(jax.vmap(C.is_free, in_axes=(None, 0, None)))


def random_edges(robot, rng, centers: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``m`` straight edges (q0 [m, d], q1 [m, d]) of planner length: the
    largest joint change uniform in [EDGE_SPAN_MIN, EDGE_SPAN_MAX] rad, in a
    random direction, centred on ``centers`` (cycled) and clipped to the
    joint limits."""
    c = centers[np.arange(m) % len(centers)]
    v = rng.normal(size=c.shape)
    v *= (rng.uniform(EDGE_SPAN_MIN, EDGE_SPAN_MAX, size=(m, 1)) / np.abs(v).max(axis=1, keepdims=True))
    q0 = np.clip(c - v / 2, robot.lower, robot.upper)
    q1 = np.clip(c + v / 2, robot.lower, robot.upper)
    return q0, q1


def extend_to_checker_free(free_fn, robot, q0: np.ndarray, q1: np.ndarray, extend: float = EXTEND_MAX,
                           step: float = EXTEND_STEP):
    """Move both ends of the edges q0 -> q1 ([E, d] each) outward along the
    edge, every ``step`` rad (largest joint change) up to ``extend``, to the
    first configuration within the limits that the checker (``free_fn``:
    [M, d] -> [M] bool) finds free. Returns (q0, q1, found [E])."""
    E, d = q0.shape
    u = (q1 - q0) / np.abs(q1 - q0).max(axis=1, keepdims=True)
    t = np.arange(0.0, extend + step / 2, step)
    ends = np.stack([q0[:, None] - t[None, :, None] * u[:, None], q1[:, None] + t[None, :, None] * u[:, None]], 1)
    pts = ends.reshape(-1, d)
    ok = free_fn(pts) & np.all((pts >= robot.lower) & (pts <= robot.upper), axis=1)
    ok = ok.reshape(E, 2, len(t))
    first = ok.argmax(axis=2)  # [E, 2]
    rows = np.arange(E)
    return ends[rows, 0, first[:, 0]], ends[rows, 1, first[:, 1]], ok.any(axis=2).all(axis=1)


def conservativeness(robots, backends, n: int, n_scenes: int, n_edges: int, chunk: int = 1000) -> list[dict]:
    out = []
    sd = jax.jit(jax.vmap(C.pair_distances, in_axes=(None, 0, None)))
    edge_free = jax.jit(jax.vmap(C.edge_is_free, in_axes=(None, 0, 0, None, None)))
    for name in robots:
        robot = get_robot(name)
        checkers = {b: C.make_checker(robot, backend=b) for b in backends}
        ch0 = checkers[backends[0]]
        names = ch0.info.primitives.body_names
        per_scene = [n // n_scenes + (1 if i < n % n_scenes else 0) for i in range(n_scenes)]
        edges_per_scene = [n_edges // n_scenes + (1 if i < n_edges % n_scenes else 0) for i in range(n_scenes)]
        edge_res = {b: {"edges": 0, "ref_colliding": 0, "crossing": 0, "missed": 0, "missed_crossing": 0,
                        "false": 0, "ref_free": 0} for b in backends}
        t_edge_ref, interior_lengths, spans = 0.0, [], []
        coarse_missed = {r_: 0 for r_ in COARSE_RESOLUTIONS}
        rng = np.random.default_rng(2024)
        # Scenes that keep the generator's promise (no box within its
        # clearance of the robot at the start pose, checked with C MuJoCo on
        # the meshes with the boxes compiled in place); the others are listed.
        seeds, rejected, seed = [], [], 0
        while len(seeds) < n_scenes and seed < 50 * n_scenes:
            start = start_distance(C.MujocoReference(ch0, robot, generate_scene(robot, seed)), robot)
            if start >= START_CLEARANCE:
                seeds.append(seed)
            else:
                rejected.append({"seed": seed, "ref_start_distance_m": start})
            seed += 1
        if len(seeds) < n_scenes:
            raise SystemExit(f"{name}: only {len(seeds)} of the first {seed} generated scenes keep the start pose "
                             f"{START_CLEARANCE} m clear in C MuJoCo")
        res = {b: {"missed": 0, "false": 0, "colliding": 0, "free": 0, "false_by_kind": collections.Counter(),
                   "false_pairs": collections.Counter(), "per_config": []} for b in backends}
        scenes = []
        t_ref = t_ours = 0.0
        for seed, m, m_edges in zip(seeds, per_scene, edges_per_scene):
            sc = generate_scene(robot, seed)
            ref = C.MujocoReference(ch0, robot, sc)
            qs = robot.random_q(rng, m)
            t = time.perf_counter()
            checks = [ref.check(q) for q in qs]
            t_ref += time.perf_counter() - t
            ref_d = np.array([min(c["obstacle"], c["static_obstacle"], c["self"]) for c in checks])
            coll = ref_d < -TOL
            info = {"seed": seed, "configs": m, "ref_colliding": int(coll.sum()),
                    "ref_static_obstacle_distance_m": ref.box_distance(robot.q_start, bodies="static") if ref.static_bodies else None,
                    "ref_start_distance_m": start_distance(ref, robot)}
            boxes = tuple(jnp.asarray(a) for a in sc.arrays(10))
            for b, ch in checkers.items():
                kinds = np.array([r.kind for r in ch.info.rows])
                t = time.perf_counter()
                rows = np.concatenate([
                    np.asarray(sd(ch, jnp.asarray(np.resize(qs[i:i + chunk], (chunk, robot.dof)), dtype=jnp.float32), boxes))[: len(qs[i:i + chunk])]
                    for i in range(0, m, chunk)
                ])
                t_ours += time.perf_counter() - t
                ours_coll = rows.min(axis=1) <= 0
                missed = coll & ~ours_coll
                false = ~coll & ours_coll
                r = res[b]
                r["missed"] += int(missed.sum())
                r["false"] += int(false.sum())
                r["colliding"] += int(coll.sum())
                r["free"] += int((~coll).sum())
                for k in set(kinds):
                    r["false_by_kind"][k] += int(np.sum(false & (rows[:, kinds == k].min(axis=1) <= 0)))
                for i in np.flatnonzero(false):
                    for j in set(np.flatnonzero(rows[i] <= 0)):
                        pr = ch.info.rows[j]
                        if pr.kind in ("self", "static"):
                            r["false_pairs"][(min(pr.body1, pr.body2), max(pr.body1, pr.body2))] += 1
                # per configuration: ours without each self pair, C MuJoCo without it
                pair_rows = collections.defaultdict(list)
                for j, pr in enumerate(ch.info.rows):
                    if pr.kind in ("self", "static"):
                        pair_rows[(min(pr.body1, pr.body2), max(pr.body1, pr.body2))].append(j)
                r["per_config"].append((rows, coll, checks, pair_rows, ref_d))
                info[b] = {"missed": int(missed.sum()), "false": int(false.sum()),
                           "false_rate": float(false.sum() / max(1, (~coll).sum())),
                           "start_free": bool(np.asarray(C.is_free(ch, jnp.asarray(robot.q_start, dtype=jnp.float32), boxes)))}
            # Edges: half of planner length through uniform random
            # configurations; half crossing C MuJoCo's free-space boundary
            # tangentially with both ends free, only the interior colliding
            # (grazes: the case a sampled edge check can miss).
            free_q, coll_q = qs[ref_d >= 0], qs[ref_d < -TOL]  # C MuJoCo: free, colliding
            m_cross = m_edges // 2 if len(free_q) and len(coll_q) else 0
            t = time.perf_counter()
            ch0_free = functools.partial(batched_free, checkers[backends[0]], boxes, chunk)
            cross, tries, lengths = [], 0, []
            while len(cross) < m_cross and tries < 40 * m_cross:
                cand = []
                for _ in range(max(8, 2 * (m_cross - len(cross)))):
                    qb = ref.boundary(free_q[rng.integers(len(free_q))], coll_q[rng.integers(len(coll_q))], tol=TOL)
                    e = ref.grazing_edge(rng, qb, max_side=EDGE_SPAN_MAX / 2, step=2 * ORACLE_RESOLUTION)
                    tries += 1
                    if e is not None:
                        cand.append(e)
                if not cand:
                    continue
                a, b_, found = extend_to_checker_free(ch0_free, robot, np.array([c[0] for c in cand]),
                                                      np.array([c[1] for c in cand]))
                for i in np.flatnonzero(found)[: m_cross - len(cross)]:
                    cross.append((a[i], b_[i]))
                    lengths.append(cand[i][2])
                    spans.append(float(np.max(np.abs(b_[i] - a[i]))))
            m_uniform = m_edges - len(cross)
            e0, e1 = random_edges(robot, rng, robot.random_q(rng, m_uniform), m_uniform)
            e_coll = np.array([ref.edge_collides(a, b_, ORACLE_RESOLUTION, TOL) for a, b_ in zip(e0, e1)], dtype=bool)
            t_edge_ref += time.perf_counter() - t
            if cross:
                e0 = np.concatenate([e0, np.array([c[0] for c in cross])])
                e1 = np.concatenate([e1, np.array([c[1] for c in cross])])
                e_coll = np.concatenate([e_coll, np.ones(len(cross), bool)])
                interior_lengths.extend(lengths)
            interior = np.arange(len(e0)) >= m_uniform  # the crossing edges
            info["edges"] = {"edges": len(e0), "crossing": len(cross), "crossing_tries": tries,
                             "ref_colliding": int(e_coll.sum())}
            for b, ch in checkers.items():
                ok = np.concatenate([
                    np.asarray(edge_free(ch, jnp.asarray(np.resize(e0[i:i + chunk], (chunk, robot.dof)), jnp.float32),
                                         jnp.asarray(np.resize(e1[i:i + chunk], (chunk, robot.dof)), jnp.float32),
                                         boxes, jnp.float32(EDGE_RESOLUTION)))[: len(e0[i:i + chunk])]
                    for i in range(0, len(e0), chunk)
                ])
                r = edge_res[b]
                r["edges"] += len(e0)
                r["ref_colliding"] += int(e_coll.sum())
                r["crossing"] += int(interior.sum())
                r["missed"] += int(np.sum(e_coll & ok))
                r["missed_crossing"] += int(np.sum(interior & ok))
                r["false"] += int(np.sum(~e_coll & ~ok))
                r["ref_free"] += int(np.sum(~e_coll))
                info["edges"][b] = {"missed": int(np.sum(e_coll & ok)), "false": int(np.sum(~e_coll & ~ok))}
                if np.any(e_coll & ok):
                    i = int(np.flatnonzero(e_coll & ok)[0])
                    info["edges"][b]["first_missed"] = {"q0": e0[i].tolist(), "q1": e1[i].tolist()}
            # Safety margin of the step: the same crossing edges checked coarser.
            if cross:
                c0, c1 = e0[interior], e1[interior]
                for res_c in COARSE_RESOLUTIONS:
                    ok = np.concatenate([
                        np.asarray(edge_free(checkers[backends[0]],
                                             jnp.asarray(np.resize(c0[i:i + chunk], (chunk, robot.dof)), jnp.float32),
                                             jnp.asarray(np.resize(c1[i:i + chunk], (chunk, robot.dof)), jnp.float32),
                                             boxes, jnp.float32(res_c)))[: len(c0[i:i + chunk])]
                        for i in range(0, len(c0), chunk)
                    ])
                    coarse_missed[res_c] += int(ok.sum())
            scenes.append(info)
        entry = {"robot": name, "configs": n, "scenes": scenes, "rejected_scenes": rejected, "oracle_seconds": t_ref,
                 "edge_oracle_seconds": t_edge_ref}
        for b in backends:
            r = edge_res[b]
            entry.setdefault("edges", {})[b] = {**r, "false_collision_rate": r["false"] / max(1, r["ref_free"])}
        entry["edges"]["crossing_missed_at_coarser_steps"] = {str(k): v for k, v in coarse_missed.items()}
        L = np.asarray(interior_lengths)
        entry["edges"]["interior_colliding_length_rad"] = (
            {"min": float(L.min()), "median": float(np.median(L)), "max": float(L.max()),
             "below_resolution": int(np.sum(L < EDGE_RESOLUTION)),
             "edge_span_median_rad": float(np.median(spans)), "edge_span_max_rad": float(np.max(spans))}
            if len(L) else None)
        for b in backends:
            r = res[b]
            top = r["false_pairs"].most_common(1)
            without = None
            if top:
                pair = top[0][0]
                f_, free_ = 0, 0
                for rows, coll, checks, pair_rows, ref_d in r["per_config"]:
                    keep = np.ones(rows.shape[1], bool)
                    keep[pair_rows.get(pair, [])] = False
                    ours_c = rows[:, keep].min(axis=1) <= 0
                    ref_c = np.array([
                        min(c["obstacle"], c["static_obstacle"],
                            min([v for p_, v in c["pair_dist"].items() if p_ != pair], default=1.0)) < -TOL
                        for c in checks
                    ])
                    f_ += int(np.sum(~ref_c & ours_c))
                    free_ += int(np.sum(~ref_c))
                without = {"pair": f"{names[pair[0]]} - {names[pair[1]]}", "false_collision_rate": f_ / max(1, free_)}
            entry[b] = {
                "missed_collisions": r["missed"],
                "false_collisions": r["false"],
                "ref_colliding": r["colliding"],
                "ref_free": r["free"],
                "false_collision_rate": r["false"] / max(1, r["free"]),
                "false_by_kind": dict(r["false_by_kind"]),
                "top_false_self_pairs": [(f"{names[p_[0]]} - {names[p_[1]]}", c) for p_, c in r["false_pairs"].most_common(6)],
                "without_top_pair": without,
            }
        entry["primitives"] = {
            "capsules": len(ch0.info.primitives.capsules),
            "spheres": len(ch0.info.primitives.spheres),
            "world_welded_geoms": len(ch0.info.static_geoms),
            "padding_m": ch0.info.padding,
            "self_padding_m": ch0.info.self_padding,
            "per_body": ch0.info.primitives.summary(),
        }
        entry["excluded_pairs"] = [
            {"pair": f"{names[a]} - {names[b]}", "reason": why, "fraction": None if np.isnan(f) else f}
            for a, b, why, f in ch0.info.excluded_pairs
        ]
        entry["self_pairs_checked"] = len(ch0.info.self_pairs)
        print(f"  {name:6s}: " + "; ".join(
            f"{b}: missed {entry[b]['missed_collisions']}, false-collision rate {entry[b]['false_collision_rate']:.3f}"
            for b in backends
        ) + f" (C MuJoCo colliding {res[backends[0]]['colliding']} of {n})", flush=True)
        e = entry["edges"]
        print(f"  {name:6s} edges: " + "; ".join(
            f"{b}: missed {e[b]['missed']} (crossing {e[b]['missed_crossing']}), "
            f"false-collision rate {e[b]['false_collision_rate']:.3f}" for b in backends
        ) + f" (C MuJoCo colliding {e[backends[0]]['ref_colliding']} of {e[backends[0]]['edges']}, "
            f"{e[backends[0]]['crossing']} crossing)", flush=True)
        out.append(entry)
    return out


def markdown(report: dict) -> str:
    s = report["settings"]
    lines = [
        "# Collision checker benchmark",
        "",
        f"- device: {report['device']['kind']} ({report['device']['platform']}, {report['device']['cpu_count']} CPU cores, "
        f"{report['device']['machine']})"
        + (f"; 1-minute load average {report['device']['load_average_at_start'][0]:.1f} at the start (other processes "
           "shared the CPU: throughput is a lower bound)" if report["device"].get("load_average_at_start") else ""),
        f"- versions: jax {report['versions']['jax']}, jaxlib {report['versions']['jaxlib']}, mujoco "
        f"{report['versions']['mujoco']}, mujoco-mjx {report['versions']['mujoco-mjx']}",
        f"- git commit: {report['git_commit'] or 'none (no commit yet)'}; {report['timestamp']}",
        f"- settings: padding {s['padding_m'] * 1000:.1f} mm (spheres vs obstacles; capsules and world-welded polytopes "
        f"{s['padding_m'] * 500:.1f} mm each), margin {s['margin_m']} m, {s['n_slots']} box slots, "
        f"{s['configs_per_robot']} configurations per robot over {s['scenes']} generated scenes per robot: the first seeds "
        f"whose start pose has the generator's promised {s['start_clearance_m'] * 100:.0f} cm clearance in C MuJoCo "
        f"(rejected seeds are listed per robot)",
        "",
        "## Throughput (jit(vmap(is_free)), configurations per second)",
        "",
        "| robot | batch | MJX kinematics only | " + " | ".join(f"{b} backend" for b in s["backends"]) + " |",
        "|---|---:|---:|" + "---:|" * len(s["backends"]),
    ]
    for r in report["throughput"]:
        cells = [f"{r[k]['configs_per_s']:,.0f} ({r[k]['us_per_config']:.1f} µs)" for k in ["kinematics", *s["backends"]]]
        lines.append(f"| {r['robot']} | {r['batch']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Conservativeness vs C MuJoCo on the original meshes",
        "",
        "Uniform random configurations within the joint limits. *missed*: C MuJoCo finds a collision "
        "(deeper than 1e-6 m; obstacles or checked self pairs) that the checker passes as free. "
        "*false-collision rate*: checker collision among configurations C MuJoCo finds free.",
        "",
        "| robot | C MuJoCo colliding | " + " | ".join(f"{b}: missed | {b}: false rate" for b in s["backends"]) + " |",
        "|---|---:|" + "---:|---:|" * len(s["backends"]),
    ]
    for r in report["conservativeness"]:
        b0 = s["backends"][0]
        cells = [f"{r[b]['missed_collisions']} | {r[b]['false_collision_rate']:.1%}" for b in s["backends"]]
        lines.append(f"| {r['robot']} | {r[b0]['ref_colliding']} / {r['configs']} | " + " | ".join(cells) + " |")
    if "edge_resolution_rad" in s:
        lines += [
            "",
            "## Edges vs C MuJoCo",
            "",
            f"{s['edges_per_robot']} straight joint-space edges per robot over the same scenes. *uniform*: half of them "
            f"centred on uniform random configurations, the largest joint change uniform in [{s['edge_span_rad'][0]}, "
            f"{s['edge_span_rad'][1]}] rad (planner edges), clipped to the limits; C MuJoCo checks them every "
            f"{s['oracle_edge_resolution_rad']} rad per joint. *crossing*: the other half, grazes of C MuJoCo's "
            "free-space boundary that only the checker's sampling along the edge can catch: bisect between a free and "
            "a colliding configuration of the node sample to 1e-4 rad (a configuration just in collision), take a "
            "random direction orthogonal to the gradient of C MuJoCo's distance there, walk it both ways (every "
            f"{2 * s['oracle_edge_resolution_rad']} rad, at most {s['edge_span_rad'][1] / 2} rad each) to the first "
            "free configuration, then move each end further out along the edge (every "
            f"{s['extend_rad'][1]} rad, at most {s['extend_rad'][0]} rad) to the first configuration the checker "
            f"({s['backends'][0]} backend) finds free; grazes whose ends never become free in the checker are "
            "dropped. So both ends are free in C MuJoCo and in the checker, and only the interior collides, often "
            "over less than the checker's step. "
            f"The checker walks each edge at {s['edge_resolution_rad']} rad per joint (`edge_is_free`). *missed*: C "
            "MuJoCo finds a collision on the edge and the checker passes it as free; *false rate*: checker collision "
            "among the edges C MuJoCo finds free.",
            "",
            "| robot | C MuJoCo colliding | of which crossing | "
            + " | ".join(f"{b}: missed (crossing) | {b}: false rate" for b in s["backends"]) + " |",
            "|---|---:|---:|" + "---:|---:|" * len(s["backends"]),
        ]
        for r in report["conservativeness"]:
            e = r["edges"]
            b0 = s["backends"][0]
            cells = [f"{e[b]['missed']} ({e[b]['missed_crossing']}) | {e[b]['false_collision_rate']:.1%}" for b in s["backends"]]
            lines.append(f"| {r['robot']} | {e[b0]['ref_colliding']} / {e[b0]['edges']} | {e[b0]['crossing']} | "
                         + " | ".join(cells) + " |")
        lines.append("")
        for r in report["conservativeness"]:
            L = r["edges"].get("interior_colliding_length_rad")
            if L:
                lines.append(f"- {r['robot']}: crossing edges collide (C MuJoCo) over {L['min']:.3f} to {L['max']:.3f} rad "
                             f"of the edge (median {L['median']:.3f}; 0 = between two walking steps); "
                             f"{L['below_resolution']} of {r['edges'][b0]['crossing']} over less than the checker's "
                             f"{s['edge_resolution_rad']} rad step; edges span {L['edge_span_median_rad']:.2f} rad "
                             f"(median, largest joint change; at most {L['edge_span_max_rad']:.2f}); checked "
                             "coarser, the checker would pass "
                             + ", ".join(f"{v} at {k} rad" for k, v in r["edges"]["crossing_missed_at_coarser_steps"].items())
                             + f" ({s['backends'][0]} backend)")
    for r in report["conservativeness"]:
        b0 = s["backends"][0]
        lines += ["", f"### {r['robot']}", "",
                  f"Primitives: {r['primitives']['capsules']} capsules, {r['primitives']['spheres']} spheres, "
                  f"{r['primitives']['world_welded_geoms']} world-welded hulls; {r['self_pairs_checked']} self pairs checked.",
                  "",
                  "Not checked: " + ("; ".join(
                      f"{e['pair']} ({e['reason']}" + (f", primitives touch in {e['fraction']:.0%}" if e["fraction"] is not None else "") + ")"
                      for e in r["excluded_pairs"]) or "none"),
                  "",
                  f"Rejected scenes (start-pose clearance below {s['start_clearance_m'] * 100:.0f} cm in C MuJoCo; "
                  "negative = a box penetrates the robot): "
                  + (", ".join(f"seed {x['seed']} ({x['ref_start_distance_m']:.4f} m)" for x in r["rejected_scenes"]) or "none"),
                  "",
                  f"False collisions by row kind ({b0}): " + ", ".join(f"{k} {v}" for k, v in sorted(r[b0]["false_by_kind"].items())),
                  "",
                  "Self pairs most often falsely in collision: " + ", ".join(f"{p} ({c})" for p, c in r[b0]["top_false_self_pairs"]),
                  "",
                  (f"Without the pair {r[b0]['without_top_pair']['pair']} (in the checker and in C MuJoCo) the "
                   f"false-collision rate would be {r[b0]['without_top_pair']['false_collision_rate']:.1%}."
                   if r[b0]["without_top_pair"] else ""),
                  "",
                  "Distances below are exact (`mj_geomDistance`, capped at 1 m).",
                  "",
                  "| scene | C MuJoCo colliding | start pose: C distance (m) | world-welded vs boxes: C distance (m) | "
                  + " | ".join(f"{b}: start free, false rate" for b in s["backends"]) + " |",
                  "|---:|---:|---:|---:|" + "---|" * len(s["backends"])]
        for sc in r["scenes"]:
            cells = [f"{'yes' if sc[b]['start_free'] else 'NO'}, {sc[b]['false_rate']:.1%}" for b in s["backends"]]
            lines.append(f"| {sc['seed']} | {sc['ref_colliding']} / {sc['configs']} | {sc['ref_start_distance_m']:.4f} | "
                         f"{'none' if sc['ref_static_obstacle_distance_m'] is None else format(sc['ref_static_obstacle_distance_m'], '.4f')} | " + " | ".join(cells) + " |")
    lines.append("")
    text = "\n".join(lines)
    if not report["conservativeness"]:  # --skip-conservativeness: throughput only
        text = text[: text.index("## Conservativeness")]
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=5000, help="random configurations per robot (conservativeness)")
    p.add_argument("--edges", type=int, default=None, help="random edges per robot (default: --n)")
    p.add_argument("--scenes", type=int, default=5, help="generated scenes per robot (the first seeds with a clear start)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    p.add_argument("--robots", default="panda,ur5e,fetch")
    p.add_argument("--backends", default="mjx,jax")
    p.add_argument("--batches", default="1,32,256,4096")
    p.add_argument("--min-time", type=float, default=1.0, help="seconds of timed calls per measurement")
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument("--skip-conservativeness", action="store_true",
                   help="throughput only (no comparison with C MuJoCo)")
    p.add_argument("--tag", default="", help="suffix of the output file names (collision_<device><tag>.json)")
    args = p.parse_args(argv)
    robots = [r for r in args.robots.split(",") if r]
    backends = [b for b in args.backends.split(",") if b]
    batches = [int(b) for b in args.batches.split(",") if b]
    dev = jax.devices()[0]
    report = {
        "device": {"kind": dev.device_kind, "platform": dev.platform, "cpu_count": os.cpu_count(),
                   "machine": platform.processor() or platform.machine(),
                   "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "versions": {k: version(k) for k in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")},
        "git_commit": git_commit(),
        "timestamp": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "settings": {"padding_m": 0.005, "margin_m": 0.05, "n_slots": 10, "configs_per_robot": args.n,
                     "scenes": args.scenes, "backends": backends, "batches": batches, "robots": robots,
                     "penetration_tolerance_m": TOL, "start_clearance_m": START_CLEARANCE},
    }
    print(f"device {dev.device_kind} ({dev.platform}); jax {report['versions']['jax']}, mujoco {report['versions']['mujoco']}, "
          f"mjx {report['versions']['mujoco-mjx']}", flush=True)
    report["conservativeness"] = []
    if not args.skip_conservativeness:
        print("(b) conservativeness", flush=True)
        n_edges = args.n if args.edges is None else args.edges
        report["settings"].update(edges_per_robot=n_edges, edge_resolution_rad=EDGE_RESOLUTION,
                                  oracle_edge_resolution_rad=ORACLE_RESOLUTION, extend_rad=[EXTEND_MAX, EXTEND_STEP],
                                  edge_span_rad=[EDGE_SPAN_MIN, EDGE_SPAN_MAX])
        report["conservativeness"] = conservativeness(robots, backends, args.n, args.scenes, n_edges)
    report["throughput"] = []
    os.makedirs(args.out, exist_ok=True)
    tag = re.sub(r"[^A-Za-z0-9]+", "_", dev.device_kind).strip("_").lower() or dev.platform
    base = os.path.join(args.out, f"collision_{tag}{args.tag}")

    def write(rows):
        report["throughput"] = rows
        write_text_atomic(base + ".json", json.dumps(
            report, indent=2, default=lambda o: o.item() if hasattr(o, "item") else str(o)) + "\n")
        write_text_atomic(base + ".md", markdown(report))

    if not args.skip_throughput:
        print("(a) throughput", flush=True)
        throughput(robots, backends, batches, args.min_time, on_row=write)
    write(report["throughput"])
    print(f"wrote {base}.json and {base}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
