"""Cameras cropped to the face: a region of interest read out at the sensor's full sampling
(docs/crop.md).

:func:`face_points` gives a subject's face as world points (the template's skin inside
:data:`FACE_BOX_MM`, plus the landmarks), :func:`crop_rig` one window per camera of a
rig, all of one size, placed on each camera's view of those points
(:meth:`vhr.stage.camera.Camera.crop_to`). The capture folders of :mod:`vhr.recon.captures`
and the mesoscopic data sets of :mod:`vhr.meso.dataset` crop their cameras with them.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from vhr.errors import check
from vhr.stage.camera import Camera

#: The face window's box in the neutral template's frame (mm; origin between the eye
#: pivots, +Y up, +Z out of the face): ear to ear (|x| < 75; the jaw ends are at
#: x = +-71.9), chin to hairline (the chin is at y = -111.6, the brows at 25.7; the neck
#: below is left out), in front of the jaw ends (z = -58.7) so that the back of the head
#: and most of the ears are left out.
FACE_BOX_MM = {"x": 75.0, "y": (-118.0, 90.0), "z_min": -60.0}
CROPS = ("face",)


def _in_face_box(p_mm: np.ndarray) -> np.ndarray:
    b = FACE_BOX_MM
    return (np.abs(p_mm[:, 0]) < b["x"]) & (p_mm[:, 1] > b["y"][0]) & (p_mm[:, 1] < b["y"][1]) & (p_mm[:, 2] > b["z_min"])


def face_points(subject) -> np.ndarray:
    """(N, 3) world points (m) of the subject's face: the skin vertices of the neutral
    template inside :data:`FACE_BOX_MM`, at the subject's posed positions, plus its 68
    landmarks. A scan (a list of render parts) has no template topology: its vertices in
    that box of vhr's frame (a scan moved there with ``--align``)."""
    where = "face_points()"
    if isinstance(subject, (list, tuple)):
        V = np.concatenate([np.asarray(p.vertices, np.float64).reshape(-1, 3) for p in subject])
        P = V[_in_face_box(V * 1000.0)]
        check(len(P) > 0, where, "subject", "a scan in vhr's frame (face at the origin, facing +Z: --align)",
              "no vertex in the face box")
        return P
    from vhr.subject.template import load_template

    t = load_template()
    ids = t.skin_vertices[_in_face_box(t.vertices[t.skin_vertices] * 1000.0)]
    V = np.asarray(subject.vertices, np.float64)
    return np.vstack([V[ids], V[np.asarray(subject.landmark_ids)]])


def crop_rig(cameras: Sequence[Camera], crop, points: np.ndarray | None = None, *,
             margin_px: float | None = None, multiple: int = 8) -> list[Camera]:
    """The cameras cropped to one window each (:meth:`Camera.crop`), all of one size.

    crop: "face": each camera's window is centred on its view of ``points`` (N, 3) world
    metres (:func:`face_points`; those in front of the camera), the size the largest
    such box over the cameras grown by ``margin_px`` (default 2 % of the sensor width,
    at least 8 px) and rounded up to a multiple of ``multiple``, shifted inside the
    sensor; one size keeps :func:`read_captures`' one-image-size rule. A tuple (x0, y0,
    width, height): that window of every camera.
    """
    where = "crop_rig()"
    cams = list(cameras)
    if isinstance(crop, str):
        check(crop in CROPS, where, "crop", f"one of {CROPS} or (x0, y0, width, height)", crop)
        check(points is not None, where, "points", "the face's world points for crop 'face'", None)
        out = []
        for c in cams:
            m = max(8.0, 0.02 * c.sensor_size[0]) if margin_px is None else float(margin_px)
            out.append(c.crop_to(points, margin_px=m, multiple=multiple))
        size = (max(c.width for c in out), max(c.height for c in out))
        return [c.crop_to(points, size=(min(size[0], c.width), min(size[1], c.height))) for c in cams]
    win = tuple(crop) if isinstance(crop, (tuple, list)) else ()
    check(len(win) == 4 and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in win),
          where, "crop", f"one of {CROPS} or (x0, y0, width, height) integers", crop)
    return [c.crop(*win) for c in cams]


__all__ = ["CROPS", "FACE_BOX_MM", "crop_rig", "face_points"]
