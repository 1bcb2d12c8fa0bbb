"""Ray casts against a subject with Mitsuba (``scene.ray_test`` / ``ray_intersect``).

The one home for visibility and first hits: texture extraction asks which texels a
camera sees, the landmark bootstrap which triangle a detected point's ray hits.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from vhr import backend
from vhr.mesh import RenderPart
from vhr.render.scene import check_parts, part_to_mesh
from vhr.stage.camera import Camera


def occluder_scene(parts: Sequence[RenderPart], where: str = "occluder_scene()"):
    """(mitsuba module, a Mitsuba scene of ``parts`` with no emitter or sensor); bad parts
    raise an error naming the caller ``where``."""
    mi = backend.init()
    d: dict = {"type": "scene"}
    for p in check_parts(parts, where):
        d[f"part_{p.name}"] = part_to_mesh(p)
    return mi, mi.load_dict(d)


def _rays(mi, origins: np.ndarray, dirs: np.ndarray):
    o = mi.Point3f(*[mi.Float(origins[:, k].astype(np.float32)) for k in range(3)])
    w = mi.Vector3f(*[mi.Float(dirs[:, k].astype(np.float32)) for k in range(3)])
    return mi.Ray3f(o, w)


def visible(scene_or_parts, points: np.ndarray, normals: np.ndarray, camera: Camera,
            offset: float = 2e-4) -> np.ndarray:
    """(N,) bool: the segment from each point (lifted by ``offset`` m along its normal) to the
    camera centre is unoccluded (Mitsuba ``scene.ray_test``) and the point is in front of the
    camera. ``scene_or_parts``: a Mitsuba scene or a list of RenderParts."""
    if isinstance(scene_or_parts, (list, tuple)):
        mi, scene = occluder_scene(scene_or_parts)
    else:
        mi, scene = backend.init(), scene_or_parts
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3) + offset * np.asarray(normals).reshape(-1, 3)
    d = camera.center[None] - P
    dist = np.linalg.norm(d, axis=1)
    d = d / np.maximum(dist[:, None], 1e-30)
    if len(P) == 0:
        return np.zeros(0, bool)
    ray = _rays(mi, P, d)
    ray.maxt = mi.Float((dist * (1 - 1e-4)).astype(np.float32))
    hit = np.asarray(scene.ray_test(ray)).astype(bool).reshape(-1)
    return (~hit) & (camera.depth(P) > 0)


def first_hits(scene_or_parts, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest hit of each ray (origins, dirs: (R, 3)): (R,) primitive index within its
    shape (-1 for a miss) and (R,) distance along the unit direction (inf for a miss)."""
    if isinstance(scene_or_parts, (list, tuple)):
        mi, scene = occluder_scene(scene_or_parts)
    else:
        mi, scene = backend.init(), scene_or_parts
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
    if len(o) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    si = scene.ray_intersect_preliminary(_rays(mi, o, d))
    hit = np.asarray(si.is_valid()).astype(bool).reshape(-1)
    prim = np.where(hit, np.asarray(si.prim_index).astype(np.int64).reshape(-1), -1)
    t = np.where(hit, np.asarray(si.t, dtype=np.float64).reshape(-1), np.inf)
    return prim, t
