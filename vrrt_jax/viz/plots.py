"""Matplotlib figures of a plan: the tree in 2D and the planning progression.

The tree's configurations are projected to 2D by PCA (computed on the tree's
own nodes) and drawn three ways, as in the paper's tree-structure analysis:
(a) frontier membership, (b) inertial step count (how many consecutive
gradient steps led to a node), (c) visual loss; the path is drawn on each.
All functions take host (NumPy) data and write PNG files atomically.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from vrrt_jax.io import write_atomic
from vrrt_jax.planning.tree import EXPLOIT, EXPLORE, HINT, ROOT

# Figures are made as matplotlib.figure.Figure, not through pyplot: they are written to files, and
# importing this module leaves the user's pyplot backend (a notebook's inline one) alone.

KIND_COLORS = {ROOT: "black", EXPLORE: "tab:red", EXPLOIT: "tab:blue", HINT: "tab:green"}


class TreeArrays(NamedTuple):
    """Host copy of the valid part of a tree: q [n, d], parent [n], origin [n],
    loss [n], kind [n], iteration [n]."""

    q: np.ndarray
    parent: np.ndarray
    origin: np.ndarray
    loss: np.ndarray
    kind: np.ndarray
    iteration: np.ndarray

    @property
    def count(self) -> int:
        """Nodes (like a ``Tree``'s ``count``: a loaded plan passes for a result)."""
        return len(self.q)


def tree_arrays(tree) -> TreeArrays:
    n = int(tree.count)
    get = lambda x: np.asarray(x)[:n]  # noqa: E731
    return TreeArrays(get(tree.q), get(tree.parent), get(tree.origin), get(tree.loss), get(tree.kind), get(tree.iteration))


def inertial_steps(t: TreeArrays) -> np.ndarray:
    """[n] consecutive gradient (exploit) steps ending at each node: the
    optimizer's step count i of inertial expansion."""
    steps = np.zeros(len(t.q), dtype=np.int64)
    for i in range(len(t.q)):  # origins precede nodes: one pass suffices
        if t.kind[i] == EXPLOIT and t.origin[i] >= 0:
            steps[i] = steps[t.origin[i]] + 1
    return steps


def frontier_mask(t: TreeArrays, size: int) -> np.ndarray:
    """[n] True for the ``size`` lowest-loss nodes."""
    order = np.argsort(np.where(np.isfinite(t.loss), t.loss, np.inf), kind="stable")
    mask = np.zeros(len(t.q), dtype=bool)
    mask[order[:size]] = True
    return mask


def pca_2d(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean [d], axes [2, d], explained variance ratio [2]) of ``points`` [n, d]."""
    mean = points.mean(axis=0)
    centred = points - mean
    if len(points) < 2 or not np.any(centred):
        d = points.shape[1]
        axes = np.eye(2, d)
        return mean, axes, np.zeros(2)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    var = s**2
    axes = vt[:2]
    if axes.shape[0] < 2:
        axes = np.vstack([axes, np.zeros((1, points.shape[1]))])
    ratio = (var[:2] / var.sum()) if var.sum() > 0 else np.zeros(2)
    return mean, axes, np.pad(ratio, (0, 2 - len(ratio)))


def _save(fig, path: str) -> str:
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    return path


def plot_tree(t: TreeArrays, path_q: np.ndarray, out: str, *, frontier_size: int = 200, goal_q: np.ndarray | None = None,
              title: str = "") -> str:
    """Three PCA panels of the tree (frontier, inertial steps, loss) with the path.

    The frontier (the lowest-loss nodes) sits in a small region near the goal,
    so panel (a) draws it last, larger and outlined, and a zoomed inset shows
    that region; the colour bars sit under their panels so their labels never
    meet the next panel's axis label.
    """
    mean, axes, ratio = pca_2d(t.q)
    xy = (t.q - mean) @ axes.T
    pxy = (path_q - mean) @ axes.T
    steps = inertial_steps(t)
    front = frontier_mask(t, frontier_size)
    goal_xy = None if goal_q is None else (np.asarray(goal_q) - mean) @ axes.T
    fig = Figure(figsize=(16, 5.8), layout="constrained")
    panels = fig.subplots(1, 3)
    edges_from = xy[np.clip(t.parent, 0, None)]
    segments = np.stack([edges_from[1:], xy[1:]], axis=1)

    def draw_edges(ax):
        ax.add_collection(LineCollection(segments, colors="0.85", linewidths=0.4, zorder=0))

    def draw_marks(ax, path_z=3):
        ax.plot(pxy[:, 0], pxy[:, 1], "-", color="tab:cyan", lw=2.0, label="path", zorder=path_z)
        ax.scatter(xy[0, 0], xy[0, 1], marker="s", s=50, c="black", label="start", zorder=6)
        if goal_xy is not None:
            ax.scatter(goal_xy[0], goal_xy[1], marker="*", s=160, c="gold", edgecolors="black", label="true goal",
                       zorder=7)

    for ax in panels:
        draw_edges(ax)
    a = panels[0]
    a.scatter(xy[~front, 0], xy[~front, 1], s=4, c="0.6", label="tree", zorder=1)
    draw_marks(a, path_z=2)
    a.scatter(xy[front, 0], xy[front, 1], s=16, c="tab:orange", edgecolors="black", linewidths=0.3,
              label=f"frontier (top {frontier_size})", zorder=5)
    a.set_title("(a) frontier membership")
    if front.any():  # zoom on the frontier
        fx, fy = xy[front, 0], xy[front, 1]
        pad = 0.15 * max(np.ptp(fx), np.ptp(fy), 1e-6)
        ins = a.inset_axes([0.58, 0.02, 0.4, 0.4])
        draw_edges(ins)
        ins.scatter(xy[~front, 0], xy[~front, 1], s=4, c="0.6", zorder=1)
        ins.scatter(fx, fy, s=14, c="tab:orange", edgecolors="black", linewidths=0.3, zorder=5)
        ins.plot(pxy[:, 0], pxy[:, 1], "-", color="tab:cyan", lw=1.5, zorder=2)
        if goal_xy is not None:
            ins.scatter(goal_xy[0], goal_xy[1], marker="*", s=120, c="gold", edgecolors="black", zorder=7)
        ins.set_xlim(fx.min() - pad, fx.max() + pad)
        ins.set_ylim(fy.min() - pad, fy.max() + pad)
        ins.set_xticks([])
        ins.set_yticks([])
        ins.set_title("frontier, zoomed", fontsize=7)
        a.indicate_inset_zoom(ins, edgecolor="0.4")
    sc = panels[1].scatter(xy[:, 0], xy[:, 1], s=5, c=steps, cmap="viridis", zorder=1)
    fig.colorbar(sc, ax=panels[1], location="bottom", shrink=0.8, label="inertial step count i")
    panels[1].set_title("(b) inertial gradient steps")
    finite = np.isfinite(t.loss)
    sc = panels[2].scatter(xy[finite, 0], xy[finite, 1], s=5, c=t.loss[finite], cmap="magma_r", zorder=1)
    fig.colorbar(sc, ax=panels[2], location="bottom", shrink=0.8, label="visual loss")
    panels[2].set_title("(c) visual loss")
    for ax in panels[1:]:
        draw_marks(ax)
    for ax in panels:
        ax.set_xlabel(f"PC1 ({100 * ratio[0]:.0f} %)")
        ax.set_ylabel(f"PC2 ({100 * ratio[1]:.0f} %)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
    a.legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, out)


def plot_progress(history, iterations: int, out: str, *, title: str = "") -> str:
    """Best loss and tree size per iteration; explored vs exploited nodes added.

    Three panels side by side (a twin axis put the tree-size label on top of
    the next panel's). The loss axis is logarithmic only when the loss spans
    more than a decade.
    """
    n = max(int(min(iterations, len(np.asarray(history.best_loss)))), 1)
    it = np.arange(1, n + 1)
    best = np.asarray(history.best_loss)[:n]
    size = np.asarray(history.tree_size)[:n]
    explored = np.asarray(history.explored)[:n]
    exploited = np.asarray(history.exploited)[:n]
    fig = Figure(figsize=(15, 4), layout="constrained")
    a, s, b = fig.subplots(1, 3)
    a.plot(it, best, color="tab:purple", marker="." if n <= 50 else None)
    finite = best[np.isfinite(best) & (best > 0)]
    if finite.size and finite.max() > 10 * finite.min():
        a.set_yscale("log")
    a.set_xlabel("iteration")
    a.set_ylabel("best visual loss")
    a.set_title("best loss")
    s.plot(it, size, color="0.3")
    s.set_xlabel("iteration")
    s.set_ylabel("tree size (nodes)")
    s.set_title("tree size")
    b.bar(it, explored, color="tab:red", width=1.0, label="exploration")
    b.bar(it, exploited, bottom=explored, color="tab:blue", width=1.0, label="exploitation")
    b.set_xlabel("iteration")
    b.set_ylabel("nodes added")
    b.legend()
    b.set_title("exploration vs exploitation")
    if title:
        fig.suptitle(title)
    return _save(fig, out)


def plot_success_by_bin(summary: dict, out: str, *, title: str = "Success rate by distance bin") -> str:
    """``summary[method][bin] -> success rate (%)`` as grouped lines."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for method, bins in summary.items():
        keys = sorted(bins, key=float)
        ax.plot([float(k) for k in keys], [bins[k] for k in keys], marker="o", label=method)
    ax.set_xlabel("‖q_start − q_goal‖₂ bin (rad)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.legend()
    ax.set_title(title)
    return _save(fig, out)


def plot_success_curves(curves: dict, out: str, *, title: str = "Success rate against budget") -> str:
    """Two panels, SR (%) against iterations and against seconds.

    ``curves[(method, bin)] = {"iterations", "sr", "seconds"}`` (``bench.anytime.success_curve``),
    optionally with ``paper_sr`` and ``paper_time``: drawn as a marker in the seconds panel.
    One colour per bin, one line style per method.
    """
    fig = Figure(figsize=(11, 4.2))
    ax_it, ax_s = fig.subplots(1, 2, sharey=True)
    bins = sorted({b for _, b in curves}, key=float)
    methods = list(dict.fromkeys(m for m, _ in curves))
    colours = {b: matplotlib.colormaps["viridis"](i / max(len(bins) - 1, 1)) for i, b in enumerate(bins)}
    styles = ["-", "--", ":", "-."]
    for (method, b), c in curves.items():
        style = styles[methods.index(method) % len(styles)]
        label = f"{method}, {b} rad"
        ax_it.plot(c["iterations"], c["sr"], style, marker="o", ms=3, color=colours[b], label=label)
        ax_s.plot(c["seconds"], c["sr"], style, marker="o", ms=3, color=colours[b])
        if c.get("paper_sr") is not None and c.get("paper_time") is not None:
            ax_s.plot([c["paper_time"]], [c["paper_sr"]], marker="*", ms=11, color=colours[b], mec="black", mew=0.6,
                      linestyle="none")
    ax_it.set_xscale("log", base=2)
    ax_s.set_xscale("log")
    ax_it.set_xlabel("iterations")
    ax_s.set_xlabel("seconds per task (amortised over a batch)")
    ax_it.set_ylabel("success rate (%)")
    ax_it.set_ylim(0, 100)
    for ax in (ax_it, ax_s):
        ax.grid(alpha=0.3)
    ax_s.plot([], [], marker="*", ms=11, color="grey", mec="black", linestyle="none", label="paper (SR, Time)")
    ax_s.legend(fontsize=7, loc="lower right")
    ax_it.legend(fontsize=7, loc="upper left", ncol=1 + len(curves) // 10)
    fig.suptitle(title)
    return _save(fig, out)


PLAN_ARRAYS_FORMAT = "vrrt-plan-arrays"


class _Result(NamedTuple):
    tree: TreeArrays
    path: np.ndarray
    path_points: int
    iterations: int
    history: object


def save_plan_arrays(path: str, result, *, frontier_size: int, goal_q=None) -> str:
    """What the plots need from a ``PlanResult`` (valid tree rows, path, history) as ``.npz``."""
    t = tree_arrays(result.tree)
    n_it = int(result.iterations)
    h = {f"history_{k}": np.asarray(getattr(result.history, k))[:n_it] for k in result.history._fields}
    arrays = dict(format=np.array(PLAN_ARRAYS_FORMAT), q=t.q, parent=t.parent, origin=t.origin, loss=t.loss, kind=t.kind,
                  iteration=t.iteration, path=np.asarray(result.path)[: int(result.path_points)],
                  iterations=np.array(n_it), frontier_size=np.array(frontier_size),
                  goal_q=np.asarray(goal_q if goal_q is not None else []), **h)

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    write_atomic(path, write)
    return path


def load_plan_arrays(path: str):
    """(result-like object, frontier_size, goal_q or None) from ``save_plan_arrays``'s file."""
    try:
        with np.load(path) as z:
            if str(z["format"]) != PLAN_ARRAYS_FORMAT:
                raise ValueError
            d = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"--result: {path!r} does not exist (is this a `vrrt plan` output folder?)") from None
    except Exception:
        raise ValueError(f"--result: {path!r} is not a vrrt plan file") from None
    fields = ("best_loss", "tree_size", "explored", "exploited", "rewired")
    needed = [f"history_{f}" for f in fields] + ["q", "parent", "origin", "loss", "kind", "iteration", "path",
                                                  "iterations", "goal_q", "frontier_size"]
    missing = [k for k in needed if k not in d]
    if missing:
        raise ValueError(f"--result: {path!r} is not a vrrt plan file (missing {', '.join(missing)})")
    history = NamedTuple("History", [(f, np.ndarray) for f in fields])(*(d[f"history_{f}"] for f in fields))
    tree = TreeArrays(d["q"], d["parent"], d["origin"], d["loss"], d["kind"], d["iteration"])
    result = _Result(tree, d["path"], len(d["path"]), int(d["iterations"]), history)
    goal = d["goal_q"] if d["goal_q"].size else None
    return result, int(d["frontier_size"]), goal


def write_plots(result, out_dir: str, *, frontier_size: int = 200, goal_q=None, title: str = "") -> list[str]:
    """Tree and progression plots of a ``PlanResult`` into ``out_dir``."""
    t = tree_arrays(result.tree)
    path = np.asarray(result.path)[: int(result.path_points)]
    return [
        plot_tree(t, path, os.path.join(out_dir, "tree.png"), frontier_size=frontier_size, goal_q=goal_q, title=title),
        plot_progress(result.history, int(result.iterations), os.path.join(out_dir, "progress.png"), title=title),
    ]
