"""Rigid eyeballs: pivot, radius, gaze; eyelid clearance (seed 3.4.5 treats eyes as rigid).

Each eyeball is a UV sphere of radius ``r`` about its pivot with the iris centre on +Z at
rest. Gaze (yaw, pitch in degrees; yaw > 0 turns toward +X, the subject's left; pitch > 0
looks up) rotates it about the pivot. The eyelids never intersect the eyeball: every skin
vertex closer to a pivot than ``r + EYELID_GAP_M`` is pushed out radially to that distance
(:func:`clear_eyelids`), and :func:`eyelid_clearance` measures the exact minimum distance
from each pivot to the skin *triangles* (a sphere meets a triangle iff that distance < r;
the polygonal eyeball lies inside its sphere).
"""

from __future__ import annotations

import numpy as np

from vhr.errors import check

EYE_RADIUS_M = 0.012          # adult eyeball, 24 mm across
EYELID_GAP_M = 0.0004         # eyelids kept 0.4 mm off the eyeball (tear film)
IRIS_HALF_ANGLE_DEG = 31.0    # 12.4 mm iris on a 12 mm-radius eyeball
PUPIL_HALF_ANGLE_DEG = 10.5


def gaze_rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """(3, 3) rotation taking +Z to the gaze direction."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(-p), -np.sin(-p)], [0, np.sin(-p), np.cos(-p)]])
    return ry @ rx


def gaze_direction(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    return gaze_rotation(yaw_deg, pitch_deg)[:, 2]


def check_gaze(gaze, where: str = "vhr.subject.make()") -> np.ndarray:
    """gaze: (yaw, pitch) for both eyes or (2, 2) per eye, degrees within +-40."""
    g = np.asarray(gaze, np.float64)
    if g.shape == (2,):
        g = np.stack([g, g])
    check(g.shape == (2, 2), where, "gaze", "(yaw, pitch) degrees or a (2, 2) array per eye", g.shape)
    check(bool(np.all(np.abs(g) <= 40.0)), where, "gaze", "angles within +-40 degrees", g.tolist())
    return g


def place_eyes(rest: np.ndarray, pivots: np.ndarray, radii: np.ndarray, gaze: np.ndarray) -> np.ndarray:
    """Eyeball vertices (2, n, 3) from unit-sphere rest vertices (2, n, 3)."""
    out = np.empty_like(rest)
    for k in range(2):
        R = gaze_rotation(*gaze[k])
        out[k] = (rest[k] * radii[k]) @ R.T + pivots[k]
    return out


def clear_eyelids(vertices: np.ndarray, skin_ids: np.ndarray, pivots: np.ndarray, radii: np.ndarray,
                  gap: float = EYELID_GAP_M, faces: np.ndarray | None = None, iterations: int = 8) -> np.ndarray:
    """Push skin out of the eyeballs; returns a copy.

    Vertices closer than ``r + gap`` move out radially to ``r + gap``; with ``faces`` (the
    skin triangles), triangles whose interior still dips inside (a chord across the
    sphere, e.g. a closed eyelid) push their three vertices out by the deficit, repeated
    until every triangle clears ``r + gap / 2``."""
    v = vertices.copy()
    for c, r in zip(pivots, radii):
        d = v[skin_ids] - c
        n = np.linalg.norm(d, axis=1)
        inside = n < r + gap
        if inside.any():
            ids = skin_ids[inside]
            v[ids] = c + d[inside] / np.maximum(n[inside, None], 1e-12) * (r + gap)
        if faces is None:
            continue
        near = faces[np.linalg.norm(v[faces].mean(1) - c, axis=1) < r + 0.01]
        for _ in range(iterations):
            dist = point_triangle_distance(c, v[near])
            bad = dist < r + 0.5 * gap
            if not bad.any():
                break
            push = np.zeros(len(v))
            np.maximum.at(push, near[bad].ravel(), np.repeat(r + gap - dist[bad], 3))
            ids = np.flatnonzero(push > 0)
            d = v[ids] - c
            nn = np.linalg.norm(d, axis=1, keepdims=True)
            v[ids] = c + d / np.maximum(nn, 1e-12) * (nn + push[ids, None])
    return v


def point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact distance from one point p (3,) to each triangle (F, 3, 3) -> (F,)."""
    from vhr.mesh import point_triangle_distance as ptd

    tri = np.asarray(tri, np.float64)
    return ptd(np.asarray(p, np.float64), tri[:, 0], tri[:, 1], tri[:, 2])


def eyelid_clearance(vertices: np.ndarray, skin_faces: np.ndarray, pivots: np.ndarray,
                     radii: np.ndarray) -> np.ndarray:
    """(2,) minimum distance (m) from each eyeball's sphere to the skin triangles;
    > 0 means no eyelid intersects that eyeball."""
    tri = vertices[skin_faces]
    out = []
    for c, r in zip(pivots, radii):
        near = np.linalg.norm(tri.mean(1) - c, axis=1) < r + 0.02
        out.append(float(point_triangle_distance(c, tri[near]).min() - r))
    return np.array(out)


def eye_texture(res: int, iris_rgb, seed: int = 0) -> np.ndarray:
    """Lat-long eyeball albedo (res, 2 res, 3), linear: sclera, iris with streaks, pupil.

    Row 0 is v = 1 (the iris centre, polar angle 0); u is the azimuth."""
    rng = np.random.default_rng([seed, 11])
    h, w = res, 2 * res
    v = 1.0 - (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    theta = np.degrees((1.0 - v) * np.pi)[:, None] * np.ones((1, w))
    phi = (u * 2 * np.pi)[None, :] * np.ones((h, 1))
    sclera = np.array([0.78, 0.74, 0.70])
    img = np.ones((h, w, 3)) * sclera
    # a few red veins toward the back
    veins = 0.5 + 0.5 * np.sin(phi * 23 + 3 * np.sin(phi * 5 + rng.uniform(0, 6)))
    img *= 1 - 0.15 * (veins[..., None] ** 8) * np.clip((theta[..., None] - 40) / 50, 0, 1) * [0.2, 1, 1]
    iris = np.asarray(iris_rgb, np.float64)
    streak = 0.75 + 0.25 * np.sin(phi * 60 + rng.uniform(0, 6)) * np.sin(phi * 17)
    t = theta / IRIS_HALF_ANGLE_DEG
    col = iris * streak[..., None] * (0.6 + 0.6 * t[..., None])
    col = np.where((t > 0.88)[..., None], col * 0.45, col)   # limbal ring
    img = np.where((theta < IRIS_HALF_ANGLE_DEG)[..., None], col, img)
    img = np.where((theta < PUPIL_HALF_ANGLE_DEG)[..., None], 0.01, img)
    return np.clip(img, 0, 1).astype(np.float32)
