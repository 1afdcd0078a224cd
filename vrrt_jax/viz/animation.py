"""Path animations and comparison images, rendered by MuJoCo.

* ``path_frames``: the path resampled at an even C-space speed and rendered
  with the obstacles visible, the goal image as an inset in the corner.
* ``write_animation``: GIF or MP4 (by extension) through imageio.
* ``overlay``: the final render blended over the goal image.
* ``side_by_side`` / ``path_strip``: final render beside the goal; a strip of
  poses along the path.
* ``write_comparison_images``: final.png, overlay.png and strip.png rendered
  at about ``display`` pixels (an integer multiple of the goal's size) and
  cropped to a square around the robot along its path and in the goal
  (``crop_box``), so that a small planning image still gives a legible picture.
"""

from __future__ import annotations

import os

import numpy as np

from vrrt_jax.io import OutputError, to_uint8, write_atomic, write_image
from vrrt_jax.render.mujoco import MujocoRenderer, RenderOptions


def resample_path(path: np.ndarray, n_frames: int) -> np.ndarray:
    """[n_frames, d] configurations evenly spaced in arc length along ``path`` [T, d]."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) == 1:
        return np.repeat(path, n_frames, axis=0)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(path[:1], n_frames, axis=0)
    targets = np.linspace(0.0, s[-1], n_frames)
    return np.stack([np.interp(targets, s, path[:, j]) for j in range(path.shape[1])], axis=1)


def with_inset(frame: np.ndarray, inset: np.ndarray, fraction: float = 0.3, label_color=(0.1, 0.1, 0.1)) -> np.ndarray:
    """``frame`` [H, W, 3] with ``inset`` scaled into its top-right corner, framed."""
    H, W = frame.shape[:2]
    h = max(int(H * fraction), 8)
    w = max(int(inset.shape[1] * h / inset.shape[0]), 8)
    rows = (np.arange(h) * inset.shape[0] / h).astype(int)
    cols = (np.arange(w) * inset.shape[1] / w).astype(int)
    small = inset[rows][:, cols]
    out = frame.copy()
    out[2 : 2 + h, W - w - 2 : W - 2] = small
    out[1, W - w - 3 : W - 1] = label_color
    out[2 + h, W - w - 3 : W - 1] = label_color
    out[1 : 3 + h, W - w - 3] = label_color
    out[1 : 3 + h, W - 2] = label_color
    return out


def path_frames(robot, scene, path: np.ndarray, camera, goal_rgb: np.ndarray | None = None, *, n_frames: int = 48,
                show_obstacles: bool = True) -> np.ndarray:
    """[n_frames, H, W, 3] float frames of the robot moving along ``path``."""
    qs = resample_path(path, n_frames)
    with MujocoRenderer(robot, scene, width=camera.width, height=camera.height) as r:
        frames = r.render_batch(qs, camera, RenderOptions(show_obstacles=show_obstacles), depth=False).rgb
    if goal_rgb is not None:
        frames = np.stack([with_inset(f, goal_rgb) for f in frames])
    return frames


def write_animation(path: str, frames: np.ndarray, fps: int = 16) -> str:
    """Write frames [n, H, W, 3] as a GIF or MP4 (chosen by the extension)."""
    import imageio.v3 as iio

    ext = os.path.splitext(path)[1].lower()
    data = to_uint8(frames)
    if ext == ".gif":
        write_atomic(path, lambda tmp: iio.imwrite(tmp, data, extension=".gif", duration=int(1000 / fps), loop=0))
    elif ext == ".mp4":
        # H.264 wants even sizes.
        h, w = data.shape[1] - data.shape[1] % 2, data.shape[2] - data.shape[2] % 2
        data = np.ascontiguousarray(data[:, :h, :w])
        write_atomic(path, lambda tmp: iio.imwrite(tmp, data, extension=".mp4", fps=fps, codec="libx264", plugin="pyav")
                     if _has_pyav() else _write_mp4_ffmpeg(tmp, data, fps))
    else:
        raise OutputError(f"cannot write animation {path!r}: use .gif or .mp4")
    return path


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401

        return True
    except ImportError:
        return False


def _write_mp4_ffmpeg(tmp: str, data: np.ndarray, fps: int) -> None:
    import imageio.v2 as iio2

    writer = iio2.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=1,
                             ffmpeg_log_level="error", pixelformat="yuv420p")
    try:
        for f in data:
            writer.append_data(f)
    finally:
        writer.close()


def overlay(render_rgb: np.ndarray, goal_rgb: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """The final render blended over the goal image (both [H, W, 3] in [0, 1])."""
    return np.clip(alpha * np.asarray(render_rgb) + (1 - alpha) * np.asarray(goal_rgb), 0, 1)


def side_by_side(*images: np.ndarray, gap: int = 4) -> np.ndarray:
    """Images [H, W, 3] of one height in a row, separated by white gaps."""
    H = images[0].shape[0]
    spacer = np.ones((H, gap, 3), np.float32)
    parts = []
    for i, img in enumerate(images):
        if img.shape[0] != H:
            raise ValueError("side_by_side: images must share a height")
        parts += ([spacer] if i else []) + [np.asarray(img, np.float32)]
    return np.concatenate(parts, axis=1)


def path_strip(robot, scene, path: np.ndarray, camera, n: int = 6) -> np.ndarray:
    """``n`` poses evenly spaced along the path, side by side."""
    frames = path_frames(robot, scene, path, camera, None, n_frames=n)
    return side_by_side(*frames)


def upscale(image: np.ndarray, factor: int) -> np.ndarray:
    """``image`` [H, W, ...] with every pixel repeated ``factor`` x ``factor`` times (exact, no blur)."""
    return np.repeat(np.repeat(np.asarray(image), factor, axis=0), factor, axis=1)


def crop_box(masks: np.ndarray, margin: float = 0.15, min_side: int = 16) -> tuple[int, int, int, int]:
    """The square (x0, y0, x1, y1) around every True pixel of ``masks`` [n, H, W], grown by ``margin``
    of its side on each side and kept inside the image (the whole image if nothing is set)."""
    masks = np.asarray(masks, bool)
    H, W = masks.shape[-2:]
    any_ = masks.reshape(-1, H, W).any(axis=0)
    if not any_.any():
        return 0, 0, W, H
    rows, cols = np.flatnonzero(any_.any(axis=1)), np.flatnonzero(any_.any(axis=0))
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = max(y1 - y0, x1 - x0)
    side = min(max(int(np.ceil(side * (1 + 2 * margin))), min_side), H, W)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    left = int(np.clip(round(cx - side / 2), 0, W - side))
    top = int(np.clip(round(cy - side / 2), 0, H - side))
    return left, top, left + side, top + side


def write_comparison_images(out_dir: str, robot, scene, path: np.ndarray, camera, goal_rgb: np.ndarray, *,
                            display: int = 480, strip_poses: int = 6) -> dict:
    """final.png (final pose, robot only, beside the goal), overlay.png (their blend) and strip.png
    (``strip_poses`` poses along the path, obstacles drawn) into ``out_dir``.

    All three are rendered at ``factor`` times the goal's size, the smallest
    whole factor reaching ``display`` pixels (the goal image is upscaled by
    pixel repetition), and cropped to one square, ``crop_box`` of the robot's
    MuJoCo silhouette along the path and the goal image's foreground.
    """
    path = np.asarray(path)
    factor = max(1, int(np.ceil(display / max(camera.width, camera.height))))
    big = camera.resized(camera.width * factor, camera.height * factor)
    goal_big = upscale(np.asarray(goal_rgb, np.float32), factor)
    poses = resample_path(path, strip_poses)
    with MujocoRenderer(robot, scene, width=big.width, height=big.height) as r:
        final = r.render(path[-1], big, depth=False)
        strip = r.render_batch(poses, big, RenderOptions(show_obstacles=True), depth=False)
    goal_fg = np.any(np.abs(goal_big - 1.0) > 0.02, axis=-1)  # the goal's background is white
    x0, y0, x1, y1 = crop_box(np.concatenate([strip.mask, final.mask[None], goal_fg[None]]))
    crop = lambda img: np.asarray(img)[y0:y1, x0:x1]  # noqa: E731
    files = {
        "final": os.path.join(out_dir, "final.png"),
        "overlay": os.path.join(out_dir, "overlay.png"),
        "strip": os.path.join(out_dir, "strip.png"),
    }
    write_image(files["final"], side_by_side(crop(final.rgb), crop(goal_big)))
    write_image(files["overlay"], crop(overlay(final.rgb, goal_big)))
    write_image(files["strip"], side_by_side(*[crop(f) for f in strip.rgb]))
    return files
