"""Images on disk: linear float EXR/HDR (Mitsuba's ``Bitmap``: OpenCV's pip wheels ship
without OpenEXR) and 8-bit sRGB PNG (OpenCV); every write is atomic."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vhr.errors import InputError
from vhr.io.atomic import atomic_path


def _cv2():
    import cv2

    return cv2


def write_exr(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Write a linear float image (H, W), (H, W, 1) or (H, W, 3) RGB as 32-bit float EXR."""
    import mitsuba as mi

    a = np.ascontiguousarray(np.asarray(img, dtype=np.float32))
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise InputError(f"write_exr(): 'img' must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {a.shape}")
    with atomic_path(path, suffix=".exr") as tmp:
        mi.Bitmap(a).write(str(tmp))
    return Path(path)


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR/HDR as float32 (H, W, 3) RGB (or (H, W) for single-channel files)."""
    import mitsuba as mi

    p = Path(path)
    if not p.is_file():
        raise InputError(f"read_exr(): 'path' must be an existing EXR/HDR file, got {str(p)!r}")
    try:
        a = np.array(mi.Bitmap(str(p)), dtype=np.float32)
    except RuntimeError as exc:
        raise InputError(f"read_exr(): 'path' {str(p)!r} is not a readable EXR/HDR image") from exc
    if a.ndim == 3:
        if a.shape[2] == 1:
            a = a[..., 0]
        else:
            a = a[..., :3]
    return np.ascontiguousarray(a)


def to_srgb8(img: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Linear float -> 8-bit sRGB (IEC 61966-2-1), clipped."""
    x = np.clip(np.asarray(img, dtype=np.float64) * exposure, 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.rint(y * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, img: np.ndarray, exposure: float = 1.0, linear: bool = True) -> Path:
    """Write a linear image as sRGB PNG (``linear=False``: values are already display-encoded)."""
    cv2 = _cv2()
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = to_srgb8(a, exposure) if linear else np.rint(np.clip(a * exposure, 0, 1) * 255).astype(np.uint8)
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[..., ::-1]
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(a)):
            raise OSError(f"write_png(): could not write {path}")
    return Path(path)


def read_image(path: str | os.PathLike, linear: bool = True) -> np.ndarray:
    """Read EXR/HDR as linear float, or PNG/JPEG (sRGB-decoded to linear when ``linear``) as float32 RGB in [0, 1]."""
    p = Path(path)
    if p.suffix.lower() in (".exr", ".hdr"):
        return read_exr(p)
    cv2 = _cv2()
    if not p.is_file():
        raise InputError(f"read_image(): 'path' must be an existing image file, got {str(p)!r}")
    a = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise InputError(f"read_image(): 'path' {str(p)!r} is not a readable image (PNG, JPEG, EXR, HDR)")
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    a = a[..., :3][..., ::-1]
    scale = 65535.0 if a.dtype == np.uint16 else 255.0
    x = a.astype(np.float32) / scale
    if linear:
        x = np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)
    return np.ascontiguousarray(x)
