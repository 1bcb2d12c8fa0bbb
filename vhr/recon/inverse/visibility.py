"""Which mesh vertices a camera sees, by Mitsuba ray casts against the refinement's scene.

Written here rather than taken from :func:`vhr.render.texture.visible`: that one lifts
each point along its normal and stops the ray a relative 1e-4 short of the camera; this
one starts 1e-4 m along the ray and stops 2e-4 m short, and also requires the vertex to
project inside the image and face the camera (cos > 0.1). Switching would change which
grazing vertices count as seen, hence the closed-form albedo and every refinement after it.
"""

from __future__ import annotations

import numpy as np

from vhr.stage.camera import Camera


def visible_vertices(scene, cam: Camera, v: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices seen by ``cam`` (in the image, facing it, no occluder in ``scene``):
    (mask (V,), pixel (V, 2), weight (V,) = cos^2 of the viewing angle, 0 where not seen)."""
    import mitsuba as mi  # lazy: keeps ``import vhr.recon.inverse`` light

    px = cam.project(v)
    z = cam.depth(v)
    inside = (px[:, 0] > -0.5) & (px[:, 0] < cam.width - 0.5) & (px[:, 1] > -0.5) & (px[:, 1] < cam.height - 0.5) \
        & (z > 0)
    to_c = cam.center - v
    dist = np.linalg.norm(to_c, axis=1)
    dirs = to_c / np.maximum(dist[:, None], 1e-12)
    cos = np.einsum("ij,ij->i", dirs, n)
    o = v + dirs * 1e-4
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, j].astype(np.float32)) for j in range(3)]),
                   mi.Vector3f(*[mi.Float(dirs[:, j].astype(np.float32)) for j in range(3)]))
    ray.maxt = mi.Float((dist - 2e-4).astype(np.float32))
    occluded = np.asarray(scene.ray_test(ray), dtype=bool)
    vis = inside & (cos > 0.1) & ~occluded
    return vis, px, np.where(vis, cos**2, 0.0)
