"""How many of the polish's Adam steps does it need? Each descent's whole loss curve on the demo's
problems, and what a stall rule would have stopped at.

    python benchmarks/polish_stop.py [--robots ur5e_robotiq,panda,fetch] [--seeds 20-25] [--tag _x]

Per seed: ``vrrt demo``'s problem and search (``vrrt_jax.demo``), then the polish's starts as
``refine.polish_best`` picks them (the best re-scored candidate and, when the coordinate sweep moved
a joint more than ``RefineConfig.sweep_min_move``, the swept pose). From each start, the demo's
descent (``RefineConfig.steps`` steps of projected Adam at its rate, on the goal at 192²) runs to the
end while every iterate's loss and mean absolute joint error to the true goal are recorded. Then the
relative stall rule (``planning.stopping.replay``: stop once the best loss has improved by less than
the fraction ``tolerance`` over ``patience`` steps) is replayed on each curve for a grid of
(tolerance, patience): the steps it takes, and how much the best iterate up to there differs from
the full descent's in loss and in joint error. Writes ``benchmarks/diagnostics/polish_stop_<device><tag>.json``
and ``.md`` after every seed. Choose on tuning seeds (20 and up; the README reports 0-19).
"""

from __future__ import annotations

import argparse
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

import vrrt_jax  # noqa: F401
from demo_rate import parse_seeds  # benchmarks/ is on the path of a script run from it
from vrrt_jax.bench.stamp import device_name, markdown_stamp, markdown_table, stamp, write_results
from vrrt_jax.planning import descent, refine
from vrrt_jax.planning.stopping import replay

TOLERANCES = (1e-4, 3e-4, 1e-3, 3e-3)
_rescore_and_sweep = jax.jit(refine._rescore_and_sweep, static_argnums=(5, 6))  # one compile for every seed
PATIENCES = (10, 20, 30, 50)


@functools.partial(jax.jit, static_argnums=5)
def recorded_descent(objective, q0, lower, upper, learning_rate, steps: int):
    """``descent.descend``'s iterates at ``learning_rate`` without its best-so-far bookkeeping or stop rule:
    (losses [steps + 1], q's [steps + 1, d])."""
    opt = descent.adam(learning_rate)

    def step(carry, _):
        q, state = carry
        loss, grad = objective.value_and_grad(q)
        q_next, state = descent.projected_step(opt, grad, state, q, lower, upper)
        return (q_next, state), (loss, q)

    _, (losses, qs) = jax.lax.scan(step, (q0, opt.init(q0)), None, length=steps + 1)
    return losses, qs


def polish_curves(planner, settings, robot, seed: int) -> list[dict]:
    """The descents of seed ``seed``'s polish, run in full: one dict per descent."""
    from vrrt_jax.demo import demo_problem

    cfg = settings.refine
    scene, q_goal, _, goal_rgb = demo_problem(robot, seed, settings, planner.checker)
    problem, fine = planner._goal_problem(goal_rgb, None, scene, (1.0, 1.0, 1.0), None, None)
    result, search_s, _ = planner.run(problem, seed=seed, fine=fine)
    lower, upper = problem.validity.lower, problem.validity.upper
    tree = result.tree
    neg, idx = jax.lax.top_k(-jnp.where(tree.valid, tree.loss, jnp.inf), min(cfg.candidates, tree.capacity))
    s = _rescore_and_sweep(
        fine, lower, upper, tree.q[idx], jnp.isfinite(neg), cfg.sweep_points, cfg.sweep_passes)
    starts = [("plain", s.q0)]
    if float(jnp.max(jnp.abs(s.q - s.q0))) > cfg.sweep_min_move:
        starts.append(("swept", s.q))
    out = []
    for name, q0 in starts:
        losses, qs = jax.device_get(recorded_descent(fine, q0, lower, upper, cfg.learning_rate, cfg.steps))
        errors = np.mean(np.abs(qs - q_goal), axis=1)
        out.append(dict(robot=robot.name, seed=seed, start=name, losses=[float(x) for x in losses],
                        errors=[float(x) for x in errors], search_seconds=search_s))
        print(f"{robot.name} seed {seed} {name}: loss {losses[0]:.3e} -> {losses.min():.3e}, best at step "
              f"{int(np.argmin(losses))}, error {errors[int(np.argmin(losses))]:.3f} rad", flush=True)
    return out


def stop_effect(curve: dict, tolerance: float, patience: int) -> tuple[int, float, float]:
    """(loss evaluations the rule needs, best loss up to there / the full curve's best, the best iterate's
    error up to there - the full curve's best iterate's (rad)); the full curve when the rule never fires."""
    losses, errors = np.asarray(curve["losses"]), np.asarray(curve["errors"])
    stop = replay(np.minimum.accumulate(losses), tolerance, patience)
    end = len(losses) - 1 if stop is None else stop
    full, part = int(np.argmin(losses)), int(np.argmin(losses[:end + 1]))
    return end + 1, float(losses[part] / losses[full]), float(errors[part] - errors[full])


def write(curves: list[dict], meta: dict, path: str) -> None:
    rows = []
    for tol in TOLERANCES:
        for pat in PATIENCES:
            effects = np.array([stop_effect(c, tol, pat) for c in curves])
            rows.append([f"{tol:g}", pat, f"{np.median(effects[:, 0]):.0f}", f"{effects[:, 0].max():.0f}",
                         f"{(effects[:, 1].max() - 1) * 100:.3f}", f"{effects[:, 2].max():.4f}"])
    steps = len(curves[0]["losses"]) if curves else 0
    best_at = [[c["robot"], c["seed"], c["start"], int(np.argmin(c["losses"])),
                f"{min(c['losses']):.4e}", f"{c['errors'][int(np.argmin(c['losses']))]:.3f}"] for c in curves]
    md = ["# The polish's descents: how many steps they need", "", markdown_stamp(meta), "",
          f"`benchmarks/polish_stop.py`: {len(curves)} descents ({steps} loss evaluations each) on the demo's "
          "problems, replayed with the relative stall rule (`planning.stopping.replay`). Steps: loss evaluations "
          "until the rule fires (all of them if it never does). Loss excess: how much the best loss up to "
          "there lies above the full descent's (largest, %). Error excess: the same for the best iterate's mean "
          "joint error to the true goal (largest, rad).", "",
          markdown_table(["tolerance", "patience", "median steps", "most steps", "largest loss excess (%)",
                          "largest error excess (rad)"], rows), "",
          "Each descent's lowest loss (step, loss, error at it):", "",
          markdown_table(["robot", "seed", "start", "best step", "best loss", "error (rad)"], best_at)]
    write_results(path, dict(meta, curves=curves), "\n".join(md) + "\n")


def main(argv=None):
    from vrrt_jax.demo import default_settings, demo_planner
    from vrrt_jax.robots import get_robot

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="ur5e_robotiq,panda,fetch")
    p.add_argument("--seeds", default="20-25")
    p.add_argument("--tag", default="")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "diagnostics"))
    args = p.parse_args(argv)
    if default_settings().refine_size is None:
        p.error("the demo polishes only on a CPU (refine_size); run this on one")
    meta = stamp(dict(robots=args.robots, seeds=args.seeds, refine=str(default_settings().refine)))
    path = os.path.join(args.out, f"polish_stop_{device_name()}{args.tag}")
    curves = []
    for robot_name in args.robots.split(","):
        robot, settings = get_robot(robot_name), default_settings(robot=robot_name)
        planner = demo_planner(robot, settings)
        for seed in parse_seeds(args.seeds):
            curves += polish_curves(planner, settings, robot, seed)
            write(curves, meta, path)
    print(f"wrote {path}.md")


if __name__ == "__main__":
    main()
