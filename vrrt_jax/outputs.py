"""What ``vrrt plan`` and ``vrrt demo`` write: result.json, the path's animation, the final, overlay
and strip images of each view, the plan's arrays and plots."""

from __future__ import annotations

import json
import os
import sys

from tqdm import tqdm

from vrrt_jax.io import write_image, write_text_atomic
from vrrt_jax.render.mujoco import MujocoRenderer
from vrrt_jax.viz.animation import overlay, path_frames, side_by_side, write_animation, write_comparison_images
from vrrt_jax.viz.plots import save_plan_arrays, write_plots


def write_plan_outputs(out_dir, robot, scene, camera, goal_rgb, out, *, plots: bool, true_goal=None, frontier_size=200,
                       progress: bool = False, more_views=(), views=None):
    """result.json, path animation (GIF + MP4, if an encoder is installed), final/overlay/strip images, plots.

    camera, goal_rgb: the (first) view, for the animation and the comparisons.
    more_views: further (camera, goal image) pairs: final_view<i>.png and overlay_view<i>.png each.
    views: what each view was made of (files), recorded in result.json.
    progress: a bar on stderr over the output steps (rendering dominates).
    """
    os.makedirs(out_dir, exist_ok=True)
    files = {}
    bar = tqdm(total=6 if plots else 5, desc="outputs", unit="step", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)

    def step(name):
        bar.set_postfix_str(name, refresh=False)
        bar.update(1)

    with bar:
        frames = path_frames(robot, scene, out.path, camera, goal_rgb, n_frames=min(60, max(12, 4 * len(out.path))))
        step("frames")
        files["animation_gif"] = write_animation(os.path.join(out_dir, "path.gif"), frames)
        step("path.gif")
        mp4 = write_optional_mp4(os.path.join(out_dir, "path.mp4"), frames)
        if mp4 is not None:
            files["animation_mp4"] = mp4
        step("path.mp4")
        files.update(write_comparison_images(out_dir, robot, scene, out.path, camera, goal_rgb))
        for i, (cam_i, goal_i) in enumerate(more_views, start=1):
            files.update(write_view_images(out_dir, robot, scene, out.path[-1], cam_i, goal_i, i))
        step("final/overlay/strip")
        files["plan_arrays"] = save_plan_arrays(os.path.join(out_dir, "plan.npz"), out.result,
                                                frontier_size=frontier_size, goal_q=true_goal)
        step("plan.npz")
        if plots:
            tree_png, progress_png = write_plots(out.result, out_dir, frontier_size=frontier_size, goal_q=true_goal)
            files.update(tree=tree_png, progress=progress_png)
            step("plots")
    summary = out.summary()
    summary.update(robot=robot.name, files={k: os.path.basename(v) for k, v in files.items()})
    if true_goal is not None:
        summary["true_goal"] = [float(x) for x in true_goal]
    if views is not None:
        summary["views"] = views
    write_text_atomic(os.path.join(out_dir, "result.json"), json.dumps(summary, indent=2) + "\n")
    return summary


def write_optional_mp4(path, frames) -> str | None:
    """``write_animation`` to an MP4, or None with a warning on stderr when no H.264 encoder is installed
    (neither PyAV nor imageio-ffmpeg: a machine with only the core packages); the GIF holds the same frames."""
    try:
        return write_animation(path, frames)
    except ImportError as e:
        print(f"warning: {os.path.basename(path)} not written, no MP4 encoder ({e}); the GIF has the same frames",
              file=sys.stderr)
        return None


def write_view_images(out_dir, robot, scene, final_q, camera, goal_rgb, i: int) -> dict:
    """final_view<i>.png (the final pose beside the goal) and overlay_view<i>.png for view ``i``."""
    with MujocoRenderer(robot, scene, width=camera.width, height=camera.height) as r:
        final = r.render(final_q, camera, depth=False).rgb
    files = {f"final_view{i}": os.path.join(out_dir, f"final_view{i}.png"),
             f"overlay_view{i}": os.path.join(out_dir, f"overlay_view{i}.png")}
    write_image(files[f"final_view{i}"], side_by_side(final, goal_rgb))
    write_image(files[f"overlay_view{i}"], overlay(final, goal_rgb))
    return files
