"""Files: atomic writes, content hashes and image reading with clear errors."""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import numpy as np


MAX_IMAGE_SIZE = 4096  # px: larger images (either side) are refused


class OutputError(OSError):
    """An output path cannot be written."""


def check_writable(path: str, folder: bool = False, name: str | None = None) -> str:
    """``path`` can be written: a file, or (``folder``) a folder that is missing or empty.
    ``name`` (e.g. ``"--out"``) starts the error message."""
    path = os.path.normpath(os.fspath(path)) if folder else os.fspath(path)
    parent = os.path.dirname(os.path.abspath(path))
    why = None
    if not os.path.isdir(parent):
        why = f"folder {parent!r} does not exist"
    elif not os.access(parent, os.W_OK):
        why = f"folder {parent!r} is not writable"
    elif not folder and os.path.isdir(path):
        why = "it is a folder"
    elif folder and os.path.exists(path) and not os.path.isdir(path):
        why = "it is a file, not a folder"
    elif folder and os.path.isdir(path) and os.listdir(path):
        why = "the folder is not empty"
    if why is not None:
        raise OutputError(f"{name + ': ' if name else ''}cannot write {path!r}: {why}")
    return path


def _tmp_name(path: str) -> str:
    root, ext = os.path.splitext(path)
    return f"{root}.tmp{os.getpid()}{ext}"


def write_atomic(path: str, write, *, folder: bool = False) -> None:
    """Call ``write(tmp_path)``, then rename onto ``path``; nothing half-written is left.

    folder: ``write`` makes a folder, which takes the place of a missing or empty ``path``.
    """
    path = check_writable(path, folder)
    tmp = _tmp_name(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.isdir(tmp):
            shutil.rmtree(tmp)
        elif os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_text_atomic(path: str, text: str) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    write_atomic(path, write)


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """The SHA-256 of a file's bytes (hex): its identity whatever its name or folder."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """[..., 3] float in [0, 1] (or uint8) -> uint8."""
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8:
        return rgb
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def check_image_path(path: str, *, mask: bool = False, name: str | None = None) -> None:
    """``path`` can take an image (``write_image``: .png or .jpg) or a mask (``write_mask``: .png)."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if mask and ext != ".png":
        raise OutputError(f"{name + ': ' if name else ''}cannot write {path!r}: masks are written as .png files")
    if not mask and ext not in (".png", ".jpg", ".jpeg"):
        raise OutputError(f"{name + ': ' if name else ''}cannot write {path!r}: use a .png or .jpg file name")
    check_writable(path, name=name)


def write_image(path: str, rgb: np.ndarray) -> None:
    """Write an image (PNG/JPEG by extension) atomically; ``rgb`` [H, W, 3] float in [0, 1] or uint8."""
    import imageio.v3 as iio

    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in (".png", ".jpg", ".jpeg"):
        raise OutputError(f"cannot write {path!r}: use a .png or .jpg file name")
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[-1] not in (3, 4) or 0 in img.shape:
        raise ValueError(f"rgb: expected an RGB image of shape [H, W, 3], got shape {img.shape}")
    if img.dtype != np.uint8 and not (np.issubdtype(img.dtype, np.floating) and np.all(np.isfinite(img))):
        raise ValueError(f"rgb: expected uint8 or finite float pixels, got dtype {img.dtype}")
    img = to_uint8(img[..., :3])
    write_atomic(path, lambda tmp: iio.imwrite(tmp, img))


def write_mask(path: str, mask: np.ndarray) -> None:
    """Write a mask [H, W] (bool, or float in [0, 1]) as a grey PNG atomically (white = 1)."""
    import imageio.v3 as iio

    if os.path.splitext(os.fspath(path))[1].lower() != ".png":
        raise OutputError(f"cannot write {path!r}: masks are written as .png files")
    m = np.asarray(mask)
    if m.ndim != 2 or 0 in m.shape:
        raise ValueError(f"mask: expected an array [H, W], got shape {m.shape}")
    img = (m.astype(np.uint8) * 255) if m.dtype == bool else to_uint8(m[..., None])[..., 0]
    write_atomic(path, lambda tmp: iio.imwrite(tmp, img))


def _imread(path: str, name: str) -> np.ndarray:
    """The pixels of the image file ``path``; ``ValueError`` naming ``name`` if missing or unreadable."""
    import imageio.v3 as iio

    try:
        return np.asarray(iio.imread(path))
    except FileNotFoundError:
        raise ValueError(f"{name}: file {path!r} does not exist") from None
    except Exception as e:
        raise ValueError(f"{name}: {path!r} is not a readable image ({e.__class__.__name__})") from None


def read_image(path: str, *, size: tuple[int, int] | None = None, name: str = "image") -> np.ndarray:
    """Read an RGB(A) image as [H, W, 3] float32 in [0, 1].

    Alpha is dropped (use a mask for partial goals). Raises ``ValueError``
    naming ``name`` for unreadable files, wrong channel counts or a size other
    than ``size`` = (height, width).
    """
    img = _imread(path, name)
    return check_image(img, size=size, name=name)


def check_image(img, *, size: tuple[int, int] | None = None, name: str = "image") -> np.ndarray:
    """Validate an RGB image array and return it as [H, W, 3] float32 in [0, 1]."""
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[-1] == 4:
        img = img[..., :3]
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"{name}: expected an RGB image of shape [H, W, 3], got shape {img.shape}")
    if img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"{name}: image is empty ({img.shape})")
    if max(img.shape[:2]) > MAX_IMAGE_SIZE:
        raise ValueError(f"{name}: {img.shape[0]}x{img.shape[1]} pixels (HxW) is larger than "
                         f"{MAX_IMAGE_SIZE}x{MAX_IMAGE_SIZE}")
    if size is not None and tuple(img.shape[:2]) != tuple(size):
        raise ValueError(f"{name}: expected {size[0]}x{size[1]} pixels (HxW), got {img.shape[0]}x{img.shape[1]}")
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"{name}: expected uint8 or float pixels, got dtype {img.dtype}")
    img = img.astype(np.float32)
    if not np.all(np.isfinite(img)):
        raise ValueError(f"{name}: contains NaN or Inf")
    if img.min() < 0.0 or img.max() > 1.0:
        raise ValueError(f"{name}: float pixels must lie in [0, 1], got [{img.min():.3g}, {img.max():.3g}]")
    return img


def read_mask(path: str, *, size: tuple[int, int] | None = None, name: str = "mask") -> np.ndarray:
    """Read a grey mask image as [H, W] float32 in [0, 1] (white = 1).

    A one-channel image, or RGB(A) whose three channels are equal (alpha is
    dropped). Raises ``ValueError`` naming ``name`` for unreadable files, a
    colour image, or a size other than ``size`` = (height, width).
    """
    img = _imread(path, name)
    if img.ndim == 3 and img.shape[-1] == 2:  # grey + alpha
        img = img[..., 0]
    if img.ndim == 3 and img.shape[-1] in (3, 4):
        rgb = img[..., :3]
        if not (np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2])):
            raise ValueError(f"{name}: {path!r} is a colour image; a mask must be grey (one channel, or R = G = B)")
        img = rgb[..., 0]
    if img.ndim != 2 or 0 in img.shape:
        raise ValueError(f"{name}: expected a grey image [H, W], got shape {img.shape}")
    if size is not None and tuple(img.shape) != tuple(size):
        raise ValueError(f"{name}: expected {size[0]}x{size[1]} pixels (HxW), got {img.shape[0]}x{img.shape[1]}")
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    if img.dtype == bool:
        return img.astype(np.float32)
    raise ValueError(f"{name}: expected 8- or 16-bit pixels, got dtype {img.dtype}")


def holds_plan(path: str) -> bool:
    """Whether the folder ``path`` holds the result.json of an earlier ``vrrt plan`` or ``vrrt demo``."""
    try:
        with open(os.path.join(path, "result.json")) as f:
            d = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(d, dict) and {"final_q", "files", "robot"} <= set(d)


def check_out_dir(path: str, flag: str = "--out", *, plan: bool = False) -> None:
    """Fail before any work if the output folder ``path`` cannot be made or written.

    plan: the folder takes a plan's outputs: it must be missing, empty, or
    hold an earlier plan (whose files are replaced); any other folder's files
    would be mixed with the plan's.
    """
    path = os.path.abspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise OutputError(f"{flag}: {path!r} is a file, not a folder")
    if plan and os.path.isdir(path) and os.listdir(path) and not holds_plan(path):
        raise OutputError(f"{flag}: {path!r} is not empty and holds no earlier plan (no result.json of vrrt plan); "
                       "choose a new or empty folder")
    parent = path
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(f"{flag}: {path!r} cannot be created ({parent!r} is a file)")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{flag}: {parent!r} is not writable")
