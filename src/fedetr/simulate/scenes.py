"""Planar scene textures: photographs shipped with scikit-image, procedural targets, user images.

Every texture is a float32 ``[H, W]`` grey image in ``[0, 1]`` at the requested ``size = (width,
height)``; it is the reference image of the plane, i.e. what the camera sees at the identity pose.
Procedural targets are drawn with OpenCV (anti-aliased) from a seeded generator, so the same
``(name, seed, size)`` always gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from fedetr.errors import ConfigError, CorruptFileError

PHOTOGRAPHS = ("astronaut", "brick", "camera", "chelsea", "clock", "coffee", "coins", "grass", "gravel",
               "horse", "hubble_deep_field", "immunohistochemistry", "moon", "page", "rocket", "text")
"""scikit-image data images that ship inside the installed package (no download)."""

PROCEDURAL = ("checkerboard", "polygons", "blobs", "lines")
"""Seeded synthetic planar targets, like the printed patterns of corner-tracking datasets."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def scene_names() -> list[str]:
    """Names accepted by :func:`make_scene` (a path to an image file is accepted too)."""
    return list(PROCEDURAL) + list(PHOTOGRAPHS)


def image_folder(folder: str | Path) -> list[Path]:
    """Sorted image files of a user folder (e.g. COCO ``train2017``), usable as :func:`make_scene` names.

    Raises:
        ConfigError: the folder does not exist or holds no image.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError("scene folder does not exist", folder)
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ConfigError(f"no image ({', '.join(IMAGE_SUFFIXES)}) in the scene folder", folder)
    return files


def make_scene(name: str | Path, seed: int = 0, size: tuple[int, int] = (346, 260)) -> np.ndarray:
    """The texture of a planar scene.

    Args:
        name: one of :func:`scene_names` or the path of an image file.
        seed: seed of procedural targets (photographs and files ignore it).
        size: ``(width, height)`` of the texture in pixels.

    Returns:
        float32 ``[height, width]`` grey levels in ``[0, 1]``.

    Raises:
        ConfigError: unknown name; CorruptFileError: an image file that cannot be decoded.
    """
    width, height = int(size[0]), int(size[1])
    if width < 8 or height < 8:
        raise ConfigError(f"scene size {width}x{height} is too small (at least 8x8 pixels)")
    if str(name) in PROCEDURAL:
        rng = np.random.default_rng(seed)
        img = _DRAW[str(name)](rng, width, height)
        # A slight optical blur: the plane is seen through a lens, and hard edges would alias.
        return np.clip(cv2.GaussianBlur(img, (0, 0), 0.6), 0.0, 1.0).astype(np.float32)
    if str(name) in PHOTOGRAPHS:
        import skimage.data

        grey = _to_grey(getattr(skimage.data, str(name))())
    else:
        path = Path(name)
        if path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
            raise ConfigError(f"unknown scene {str(name)!r}: choose one of {', '.join(scene_names())} "
                              "or give an image file")
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise CorruptFileError("cannot decode the scene image", path)
        grey = grey.astype(np.float32) / 255.0
    return _fit(grey, width, height)


def _to_grey(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    scale = 255.0 if img.dtype == np.uint8 else 1.0
    img = img.astype(np.float32) / scale
    if img.ndim == 3:
        img = img[..., :3] @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return img


def _fit(grey: np.ndarray, width: int, height: int) -> np.ndarray:
    """Centre-crop to the target aspect ratio, then area-resize."""
    h0, w0 = grey.shape
    target = width / height
    if w0 / h0 > target:
        w1 = max(1, round(h0 * target))
        grey = grey[:, (w0 - w1) // 2:(w0 - w1) // 2 + w1]
    else:
        h1 = max(1, round(w0 / target))
        grey = grey[(h0 - h1) // 2:(h0 - h1) // 2 + h1]
    interp = cv2.INTER_AREA if grey.shape[1] >= width else cv2.INTER_CUBIC
    out = cv2.resize(grey, (width, height), interpolation=interp)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


# ------------------------------------------------------------------------------- procedural targets
_SS = 4  # supersampling of the drawing canvas, with 2 fractional bits of OpenCV coordinates


def _canvas(width: int, height: int, value: float) -> np.ndarray:
    return np.full((height * _SS, width * _SS), value, dtype=np.float32)


def _down(canvas: np.ndarray, width: int, height: int) -> np.ndarray:
    return cv2.resize(canvas, (width, height), interpolation=cv2.INTER_AREA)


def _checkerboard(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    square = int(rng.integers(max(4, min(width, height) // 12), max(6, min(width, height) // 5) + 1))
    ys, xs = np.mgrid[0:height * _SS, 0:width * _SS] // (square * _SS)
    ox, oy = rng.integers(0, 2, size=2)
    board = ((xs + ys + ox + oy) % 2).astype(np.float32)
    lo, hi = rng.uniform(0.0, 0.15), rng.uniform(0.85, 1.0)
    return _down(lo + (hi - lo) * board, width, height)


def _polygons(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    canvas = _canvas(width, height, float(rng.uniform(0.3, 0.7)))
    n = int(rng.integers(25, 45))  # sizes are relative to the image: same coverage at any size
    for _ in range(n):
        cx, cy = rng.uniform(0, width * _SS), rng.uniform(0, height * _SS)
        radius = rng.uniform(0.03, 0.12) * min(width, height) * _SS
        k = int(rng.integers(3, 7))
        angles = np.sort(rng.uniform(0, 2 * np.pi, k))
        pts = np.stack([cx + radius * np.cos(angles), cy + radius * np.sin(angles)], -1)
        cv2.fillPoly(canvas, [np.round(pts).astype(np.int32)], float(rng.uniform(0, 1)))
    return _down(canvas, width, height)


def _blobs(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    canvas = _canvas(width, height, float(rng.uniform(0.0, 0.2)))
    n = int(rng.integers(30, 60))
    for _ in range(n):
        centre = (int(rng.uniform(0, width * _SS)), int(rng.uniform(0, height * _SS)))
        axes = tuple(int(a) for a in rng.uniform(0.015, 0.07, 2) * min(width, height) * _SS)
        cv2.ellipse(canvas, centre, axes, float(rng.uniform(0, 180)), 0, 360, float(rng.uniform(0.4, 1.0)), -1)
    return _down(canvas, width, height)


def _lines(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    canvas = _canvas(width, height, float(rng.uniform(0.85, 1.0)))
    n = int(rng.integers(12, 25))
    for _ in range(n):
        k = int(rng.integers(2, 5))  # a polyline of k points: line art with corners
        pts = np.stack([rng.uniform(0, width * _SS, k), rng.uniform(0, height * _SS, k)], -1)
        thickness = int(rng.integers(1, 4) * _SS)
        cv2.polylines(canvas, [np.round(pts).astype(np.int32)], bool(rng.integers(0, 2)),
                      float(rng.uniform(0.0, 0.3)), thickness)
    return _down(canvas, width, height)


_DRAW = {"checkerboard": _checkerboard, "polygons": _polygons, "blobs": _blobs, "lines": _lines}


def hdr_illumination(size: tuple[int, int], seed: int = 0, decades: float = 4.0) -> np.ndarray:
    """An illumination map spanning ``decades`` orders of magnitude across the plane.

    Three bands separated by two soft straight shadow edges (random direction and offsets, about
    5 % of the image wide): a deep shadow at ``10^(-0.55 decades)``, a well-lit band at
    ``10^(-0.05 decades)`` and a glare band at ``10^(0.45 decades)`` (for 4 decades: 0.006, 0.6
    and 60 times white), so a frame shows a black, a readable and a clipped part while the event camera
    sees texture in all three. Multiplied into the albedo it gives the plane's irradiance, so it
    moves with the plane like a light fixed in the scene.

    Returns:
        float32 ``[height, width]`` map (linear, > 0).
    """
    width, height = int(size[0]), int(size[1])
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    xs, ys = xs / max(width - 1, 1) - 0.5, ys / max(height - 1, 1) - 0.5
    angle = rng.uniform(0, 2 * np.pi)
    proj = np.cos(angle) * xs + np.sin(angle) * ys
    lo, hi = -0.15 + rng.uniform(-0.05, 0.05), 0.15 + rng.uniform(-0.05, 0.05)
    field = sum(1.0 / (1.0 + np.exp(-(proj - edge) / 0.015)) for edge in (lo, hi)) / 2.0
    field = (field - field.min()) / (field.max() - field.min())
    return (10.0 ** (decades * (field - 0.55))).astype(np.float32)
