"""HDR environment maps and their projection onto a dome's lighting conditions (seed 5.2.1).

Maps are lat-long (equirectangular, width = 2 x height) in Mitsuba's ``envmap``
convention: a world direction d (Y up) looks up
``u = atan2(d_x, -d_z) / (2 pi) mod 1``, ``v = acos(d_y) / pi``, so that image-based
relighting from OLATs and Mitsuba's own ``envmap`` render agree. Rotation about the
vertical axis by ``rotate_deg`` turns the map as Mitsuba's ``to_world = rotate(Y, deg)``.

The built-in HDRIs are the 8 CC0 lat-long maps (HDRI Haven) of Debian's
``blender-data`` package.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from vhr.errors import InputError
from vhr.stage.dome import Dome

BLENDER_HDRI_DIRS = (
    "/usr/share/blender/datafiles/studiolights/world",
)
BUILTIN_HDRIS = ("city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset")


def hdri_path(name: str | os.PathLike) -> Path:
    """Resolve a built-in HDRI name or a user EXR/HDR path."""
    s = str(name)
    if s in BUILTIN_HDRIS:
        dirs = [os.environ["VHR_HDRI_DIR"]] if os.environ.get("VHR_HDRI_DIR") else []
        for d in dirs + list(BLENDER_HDRI_DIRS):
            p = Path(d) / f"{s}.exr"
            if p.is_file():
                return p
        raise InputError(f"hdri: built-in map {s!r} not found; install Debian's blender-data "
                         "(apt-get install -y blender-data) or give a path to an EXR/HDR file")
    p = Path(s)
    if not p.is_file():
        raise InputError(f"hdri: 'hdri' must be one of {list(BUILTIN_HDRIS)} or an existing EXR/HDR file, got {s!r}")
    if p.suffix.lower() not in (".exr", ".hdr"):
        raise InputError(f"hdri: 'hdri' must be an .exr or .hdr lat-long map, got {s!r}")
    return p


@lru_cache(maxsize=16)
def _load_cached(path: str) -> np.ndarray:
    from vhr.io.images import read_exr

    img = read_exr(path)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    h, w = img.shape[:2]
    if w != 2 * h:
        raise InputError(f"hdri: 'hdri' must be a 2:1 lat-long map, got {w}x{h} ({path})")
    if not np.isfinite(img).all():
        raise InputError(f"hdri: 'hdri' {path} contains NaN/Inf pixels")
    img = np.maximum(img, 0.0)
    img.setflags(write=False)
    return img


def load_hdri(name: str | os.PathLike | np.ndarray) -> np.ndarray:
    """(H, 2H, 3) float32 linear radiance of a built-in name, a file, or an array (checked)."""
    if isinstance(name, np.ndarray):
        a = np.asarray(name, dtype=np.float32)
        if a.ndim != 3 or a.shape[2] != 3 or a.shape[1] != 2 * a.shape[0]:
            raise InputError(f"hdri: 'hdri' array must be (H, 2H, 3), got {a.shape}")
        if not np.isfinite(a).all() or a.min() < 0:
            raise InputError("hdri: 'hdri' array must be finite and non-negative")
        return a
    return _load_cached(str(hdri_path(name)))


def latlong_directions(height: int, rotate_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World directions (H, W, 3) of a (H, 2H) map's pixel centres and their solid angles (H, W).

    The solid angles are exact for each pixel's lat-long cell and sum to 4 pi.
    """
    w = 2 * height
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(height) + 0.5) / height
    phi = 2 * np.pi * u
    theta = np.pi * v
    # local direction with u = atan2(x, -z) / 2pi, v = acos(y) / pi
    st = np.sin(theta)[:, None]
    x = st * np.sin(phi)[None, :]
    y = np.repeat(np.cos(theta)[:, None], w, axis=1)
    z = -st * np.cos(phi)[None, :]
    d = np.stack([x, y, z], axis=-1)
    if rotate_deg:
        a = np.radians(rotate_deg)
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # Mitsuba's rotate(Y, deg)
        d = d @ rot.T
    edges = np.cos(np.pi * np.arange(height + 1) / height)
    band = (edges[:-1] - edges[1:]) * (2 * np.pi / w)
    return d, np.repeat(band[:, None], w, axis=1)


def _led_barycentric(dome: Dome, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For (M, 3) unit directions, the 3 LEDs (M, 3) of the enclosing spherical Delaunay
    triangle of the active LEDs and the gnomonic barycentric weights (M, 3), summing to 1.

    The triangle is searched among those incident to the nearest LED; a direction in no
    such triangle (rare, near-degenerate layouts) falls back to its nearest LED.
    """
    from scipy.spatial import ConvexHull

    act = dome.active_leds
    P = dome.led_directions[act]
    tri = ConvexHull(P).simplices  # (T, 3) indices into act: the spherical Delaunay triangulation
    inv = np.linalg.inv(np.transpose(P[tri], (0, 2, 1)))  # (T, 3, 3): d -> coefficients
    inc: list[list[int]] = [[] for _ in range(len(act))]
    for t, (a, b, c) in enumerate(tri):
        inc[a].append(t)
        inc[b].append(t)
        inc[c].append(t)
    k = max(len(x) for x in inc)
    table = np.array([x + [x[0]] * (k - len(x)) for x in inc])  # (L, k) padded
    leds = np.empty((len(d), 3), dtype=np.int64)
    bary = np.empty((len(d), 3))
    step = 32768
    for s in range(0, len(d), step):
        dd = d[s:s + step]
        near = np.argmax(dd @ P.T, axis=1)
        cand = table[near]  # (m, k)
        coef = np.einsum("mkij,mj->mki", inv[cand], dd)  # (m, k, 3)
        ok = (coef >= -1e-12).all(axis=2)
        pick = np.argmax(ok, axis=1)
        found = ok[np.arange(len(dd)), pick]
        c = coef[np.arange(len(dd)), pick]
        c = np.maximum(c, 0.0)
        c /= c.sum(axis=1, keepdims=True)
        t = cand[np.arange(len(dd)), pick]
        lt = tri[t]
        c[~found] = [1.0, 0.0, 0.0]
        lt[~found, 0] = near[~found]
        leds[s:s + step] = act[lt]
        bary[s:s + step] = c
    return leds, bary


def env_weights(dome: Dome, hdri, rotate_deg: float = 0.0, method: str = "voronoi") -> np.ndarray:
    """(C, 3) the map's radiance integrated against each condition (radiance x sr).

    method "voronoi" (the seed's projection, 5.2.1): each map pixel's radiance times its
    solid angle goes to the condition whose LEDs are nearest its direction (the
    condition's spherical Voronoi region). The weights sum to the map's integral, and a
    constant map gives weights proportional to the conditions' solid angles.

    method "barycentric": each pixel is shared by the three LEDs of the spherical Delaunay
    triangle around it, by barycentric weight, and LED shares are summed per condition.
    It also sums to the map's integral, and it keeps the mean direction of a small bright
    source such as the sun (instead of moving it onto the nearest LED), which lowers the
    relighting error at high condition counts (see ``vhr validate stage``).
    """
    from vhr.errors import check

    check(method in ("voronoi", "barycentric"), "env_weights()", "method", "'voronoi' or 'barycentric'", method)
    img = load_hdri(hdri)
    h = img.shape[0]
    d, sa = latlong_directions(h, rotate_deg)
    d = d.reshape(-1, 3)
    contrib = img.reshape(-1, 3).astype(np.float64) * sa.reshape(-1, 1)
    out = np.zeros((dome.n_conditions, 3))
    if method == "voronoi":
        cond = dome.nearest_condition(d)
        for k in range(3):
            out[:, k] = np.bincount(cond, weights=contrib[:, k], minlength=dome.n_conditions)
        return out
    leds, bary = _led_barycentric(dome, d)
    cond = dome.condition_of_led[leds]  # (M, 3)
    for j in range(3):
        for k in range(3):
            out[:, k] += np.bincount(cond[:, j], weights=contrib[:, k] * bary[:, j], minlength=dome.n_conditions)
    return out


def integral(hdri, rotate_deg: float = 0.0) -> np.ndarray:
    """(3,) integral of the map over the sphere (radiance x sr)."""
    img = load_hdri(hdri)
    _, sa = latlong_directions(img.shape[0], rotate_deg)
    return (img.astype(np.float64) * sa[..., None]).sum(axis=(0, 1))


def downsample(hdri, height: int) -> np.ndarray:
    """A (height, 2 height, 3) version of the map, area-averaged (keeps the integral)."""
    import cv2

    img = load_hdri(hdri)
    if img.shape[0] == height:
        return np.array(img)
    # weight by solid angle so the integral is preserved, then divide back
    _, sa = latlong_directions(img.shape[0])
    _, sa2 = latlong_directions(height)
    num = cv2.resize(img * sa[..., None], (2 * height, height), interpolation=cv2.INTER_AREA)
    den = cv2.resize(sa.astype(np.float32), (2 * height, height), interpolation=cv2.INTER_AREA)
    out = num / np.maximum(den[..., None], 1e-20)
    return out.astype(np.float32)


def mitsuba_envmap(hdri, rotate_deg: float = 0.0, scale: float = 1.0) -> dict:
    """A Mitsuba ``envmap`` emitter dict for the map."""
    import mitsuba as mi

    img = load_hdri(hdri)
    return {
        "type": "envmap",
        "bitmap": mi.Bitmap(mitsuba_rows(img)),
        "scale": float(scale),
        "to_world": mi.ScalarTransform4f().rotate([0, 1, 0], float(rotate_deg)),
    }


def mitsuba_rows(img: np.ndarray) -> np.ndarray:
    """The (2H + 1, 2H, 3) float32 bitmap to hand Mitsuba's ``envmap`` for a (H, 2H, 3) map.

    Mitsuba 3's ``envmap`` puts its first and last bitmap rows *at* the poles (row
    ``v * (rows - 1)``; measured on 3.9.1) while its columns, and vhr's rows
    (:func:`latlong_directions`), have pixel centres at ``(i + 0.5) / n``. Rows at
    the pixel centres (odd rows) and the mean of neighbours at the pixel edges (even
    rows; the poles repeat the first/last row) make Mitsuba's bilinear lookup equal
    vhr's pixel-centred one in every direction, so ``envmap`` renders and
    :func:`env_weights` see the same map (without it, Mitsuba showed row r at polar
    angle pi r / (H - 1) instead of pi (r + 0.5) / H: up to half a row nearer the poles).
    """
    a = np.asarray(img, dtype=np.float32)
    out = np.empty((2 * a.shape[0] + 1,) + a.shape[1:], dtype=np.float32)
    out[1::2] = a
    out[2:-1:2] = 0.5 * (a[:-1] + a[1:])
    out[0] = a[0]
    out[-1] = a[-1]
    return out

