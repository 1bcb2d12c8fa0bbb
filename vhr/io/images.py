"""Images as arrays and on disk.

Arrays: the sRGB transfer (colour-science's ``cctf_encoding`` / ``cctf_decoding``, IEC
61966-2-1) and clamped bilinear lookups, the one home every layer uses. The lookup is
written out in numpy rather than taken from ``cv2.remap``, which quantizes the sub-pixel
weights to 1/32 and works in float32; texture extraction and normal sampling need exact
float64 weights. Files: linear float EXR/HDR (Mitsuba's ``Bitmap``: OpenCV's pip wheels
ship without OpenEXR) and 8-bit sRGB PNG (OpenCV); every write is atomic.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path


# -- arrays: the sRGB transfer (colour-science) and bilinear lookups -------------------
def srgb_encode(linear) -> np.ndarray:
    """sRGB-encoded values (same shape, float64) of linear values, clipped to [0, 1]."""
    import colour

    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.asarray(colour.cctf_encoding(x, function="sRGB"), dtype=np.float64)


def srgb_decode(encoded) -> np.ndarray:
    """Linear values (same shape, float64) of sRGB-encoded values, clipped to [0, 1]."""
    import colour

    x = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.asarray(colour.cctf_decoding(x, function="sRGB"), dtype=np.float64)


def uv_to_px(uv: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(N, 2) OpenCV pixel coordinates (x right, y down, pixel centres at integers) of (N, 2)
    texture coordinates (bottom-left origin) in a map of ``shape`` (H, W[, C])."""
    uv = np.asarray(uv, dtype=np.float64)
    H, W = shape[:2]
    return np.stack([uv[:, 0] * W - 0.5, (1.0 - uv[:, 1]) * H - 0.5], axis=1)


def sample_bilinear(img: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear lookup (N[, C], float64) of an (H, W) or (H, W, C) array at (N, 2) OpenCV pixel
    coordinates, clamped to the border (edge pixels repeat)."""
    img = np.asarray(img)
    px = np.asarray(px, dtype=np.float64)
    check(img.ndim in (2, 3), "sample_bilinear()", "img", "an (H, W) or (H, W, C) array", img.shape)
    check(px.ndim == 2 and px.shape[1] == 2, "sample_bilinear()", "px", "(N, 2)", px.shape)
    H, W = img.shape[:2]
    x = np.clip(px[:, 0], 0.0, W - 1.0)
    y = np.clip(px[:, 1], 0.0, H - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(W - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(H - 2, 0))
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = x - x0, y - y0
    if img.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return np.asarray(top * (1 - fy) + bottom * fy, dtype=np.float64)


def sample_uv(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup (N[, C], float64) of a texture at (N, 2) UVs (bottom-left origin, clamped)."""
    uv = np.asarray(uv, dtype=np.float64)
    check(uv.ndim == 2 and uv.shape[1] == 2, "sample_uv()", "uv", "(N, 2)", uv.shape)
    return sample_bilinear(img, uv_to_px(uv, np.shape(img)))


# -- files ---------------------------------------------------------------------------------
def _cv2():
    import cv2

    return cv2


def write_exr(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Write a linear float image (H, W), (H, W, 1) or (H, W, 3) RGB as 32-bit float EXR."""
    import mitsuba as mi

    a = np.array(img, dtype=np.float32, order="C")       # a writable base-class copy (nanobind refuses memmaps)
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
    return np.rint(srgb_encode(np.asarray(img, dtype=np.float64) * exposure) * 255.0).astype(np.uint8)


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
        x = srgb_decode(x).astype(np.float32)
    return np.ascontiguousarray(x)


REC709 = np.array([0.2126, 0.7152, 0.0722])


def luminance(texture: np.ndarray) -> np.ndarray:
    """(H, W) Rec. 709 luminance of a linear (H, W, 3) image (an (H, W) input is returned as is)."""
    t = np.asarray(texture, dtype=np.float64)
    if t.ndim == 2:
        return t
    check(t.ndim == 3 and t.shape[2] == 3, "luminance()", "texture", "(H, W, 3) or (H, W)", t.shape)
    return t @ REC709
