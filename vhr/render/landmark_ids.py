"""The template's 68 landmark vertex ids found on a render, and the detector checked on renders.

:data:`vhr.subject.landmarks.LANDMARK_IDS` was made by :func:`bootstrap_ids` (reproduce with
``python -m vhr.render.landmark_ids --bootstrap``): dlib's 68-point predictor runs on a
frontal render of the average MakeHuman identity (neutral); each of the 51 inner points
(brows, nose, eyes, mouth) is cast as a camera ray onto the skin (Mitsuba ray casts,
:func:`vhr.render.raycast.first_hits`) and snapped to a nearby skin vertex; the 17
jaw-contour points, which dlib places on the silhouette, are snapped to the nearest
front-facing skin vertex in the image. The table is then made bilaterally symmetric and
the mouth's inner points use the lip-contact vertices. :func:`evaluate_detector` scores dlib
on a render of any subject against the projected ground truth.
"""

from __future__ import annotations

import numpy as np

from vhr.mesh import RenderPart, face_normals, vertex_normals
from vhr.render.olat import render_patterns
from vhr.render.raycast import first_hits
from vhr.subject.landmarks import (
    INNER,
    JAW,
    TWIN,
    detect,
    frontal_camera,
    interocular,
)


def _ray_mesh(origins, dirs, vertices, faces):
    """(triangle id into ``faces`` (R,), -1 for none; t (R,)) of each ray's nearest hit."""
    part = RenderPart("occluder", np.asarray(vertices, np.float32), np.asarray(faces, np.int32))
    return first_hits([part], origins, dirs)


def snap_points(points2d: np.ndarray, vertices: np.ndarray, faces: np.ndarray, camera) -> np.ndarray:
    """dlib points (68, 2) -> template vertex ids: rays for inner points, nearest visible
    vertex in the image for jaw points."""
    n = face_normals(vertices, faces)
    facing = np.flatnonzero((n * (camera.center - vertices[faces].mean(1))).sum(1) > 0)   # front faces only
    o, d = camera.rays(points2d)
    fid, t = _ray_mesh(o, d, vertices, faces[facing])
    fid = np.where(fid >= 0, facing[np.maximum(fid, 0)], -1)
    proj = camera.project(vertices)
    vn = vertex_normals(vertices, faces, default=(0.0, 0.0, 0.0))
    front = (vn * (camera.center - vertices)).sum(1) > 0
    cand = np.flatnonzero(front & np.isin(np.arange(len(vertices)), np.unique(faces)))
    ids = np.zeros(68, np.int64)
    for i in range(68):
        if i in JAW or fid[i] < 0:
            ids[i] = cand[np.argmin(np.linalg.norm(proj[cand] - points2d[i], axis=1))]
        else:  # among skin vertices within 6 mm of the hit, the one nearest in the image
            hitp = o[i] + d[i] * t[i]
            near = cand[np.linalg.norm(vertices[cand] - hitp, axis=1) < 0.006]
            if len(near) == 0:
                near = faces[fid[i]]
            ids[i] = near[np.argmin(np.linalg.norm(proj[near] - points2d[i], axis=1))]
    return ids


def symmetrize_ids(ids: np.ndarray, mirror: np.ndarray, cost) -> np.ndarray:
    """Make a landmark table bilaterally symmetric: for each pair keep whichever of the two
    detections (mirrored onto the other side) has the lower summed ``cost(point, vertex)``;
    midline points take the cheaper of their vertex and its twin."""
    out = ids.copy()
    for a in range(68):
        b = TWIN[a]
        if a == b:
            c = [ids[a], mirror[ids[a]]]
            out[a] = min(c, key=lambda v: cost(a, v))
        elif a < b:
            c = [ids[a], mirror[ids[b]]]
            best = min(c, key=lambda v: cost(a, v) + cost(b, mirror[v]))
            out[a], out[b] = best, mirror[best]
    return out


def split_inner_lips(ids, vertices, faces, proj, pts, mirror):
    """Closed lips give one contact line: put 61-63 on the upper lip and 65-67 on the lower
    lip (vertices that jawOpen moves little / much), nearest in the image to dlib's points."""
    from vhr.subject.expression import expression_offsets
    from vhr.subject.identity import Identity

    move = np.linalg.norm(expression_offsets({"jawOpen": 1.0}, Identity(), len(vertices)), axis=1)
    cand = np.unique(faces)
    out = ids.copy()
    for group, lower in (((61, 62, 63), False), ((65, 66, 67), True)):
        for i in group:
            near = cand[np.linalg.norm(vertices[cand] - vertices[ids[i]], axis=1) < 0.004]
            ref = move[near].max()
            ok = near[(move[near] > 0.6 * ref) if lower else (move[near] < 0.3 * ref)]
            if len(ok):
                out[i] = ok[np.argmin(np.linalg.norm(proj[ok] - pts[i], axis=1))]
    for a, b in ((61, 63), (67, 65)):
        out[b] = mirror[out[a]]
    for m in (62, 66):
        if mirror[out[m]] != out[m]:
            near = cand[(mirror[cand] == cand) & (np.linalg.norm(vertices[cand] - vertices[out[m]], axis=1) < 0.004)]
            if len(near):
                out[m] = near[np.argmin(np.linalg.norm(vertices[near] - vertices[out[m]], axis=1))]
    return out


def bootstrap_ids(res: int = 512, spp: int = 32, pattern: str = "interview") -> tuple[np.ndarray, dict]:
    """Recompute :data:`LANDMARK_IDS` (needs vhr.render and dlib; about a minute)."""
    from vhr.subject.identity import Identity
    from vhr.subject.subject import make
    from vhr.subject.template import load_template, symmetrized

    t = load_template()
    s = make(0, "neutral", 512, identity=Identity())
    s = s.with_vertices(symmetrized(s.vertices))
    cam = frontal_camera(s, res)
    img = render_flat(s, cam, spp, pattern)
    pts = detect(img)
    if pts is None:
        raise RuntimeError("bootstrap_ids(): dlib found no face on the template render")
    faces = s.part_faces("skin")   # outer skin: rays through the lip slit must not reach the throat
    ids = snap_points(pts, s.vertices, faces, cam)
    proj = cam.project(s.vertices)
    ids = symmetrize_ids(ids, t.mirror, lambda i, v: float(np.linalg.norm(proj[v] - pts[i])))
    ids = split_inner_lips(ids, s.vertices, faces, proj, pts, t.mirror)
    return ids, {"points": pts, "image": img, "camera": cam}


def evaluate_detector(subject, res: int = 512, spp: int = 32, pattern: str = "interview") -> dict:
    """Run dlib on a frontal flat-lit render of ``subject`` and compare with the projected
    ground-truth landmarks. Returns {found, inner (mean error / interocular of the 51
    inner points), jaw (same for the 17 contour points), interocular_px, points, truth}."""
    cam = frontal_camera(subject, res)
    img = render_flat(subject, cam, spp, pattern)
    pts = detect(img)
    truth = cam.project(subject.landmarks)
    if pts is None:
        return {"found": False, "inner": float("nan"), "jaw": float("nan"), "interocular_px": interocular(truth),
                "points": None, "truth": truth, "image": img}
    io = interocular(truth)
    err = np.linalg.norm(pts - truth, axis=1) / io
    return {"found": True, "inner": float(err[INNER].mean()), "jaw": float(err[JAW].mean()),
            "interocular_px": io, "points": pts, "truth": truth, "image": img}


def render_flat(subject, camera, spp: int = 32, pattern: str = "flat") -> np.ndarray:
    """Linear (H, W, 3) render of a subject on the stage under a named pattern (vhr.render):
    ``flat`` (all LEDs) or ``interview`` (a soft key light from the front and above)."""
    from vhr.stage import patterns
    from vhr.stage.presets import load_stage

    dome = load_stage("ndt-931")
    pat = patterns.interview(dome) if pattern == "interview" else patterns.flat(dome)
    return render_patterns(subject.render_parts(), dome, camera, [pat], spp=spp)[0]


def main(argv=None) -> int:  # pragma: no cover - a report script
    """``python -m vhr.render.landmark_ids [--bootstrap] [--seeds 0 1 2 3 4] [--res 512]``."""
    import argparse

    from vhr.subject.subject import make

    ap = argparse.ArgumentParser(prog="python -m vhr.render.landmark_ids")
    ap.add_argument("--bootstrap", action="store_true", help="recompute and print LANDMARK_IDS")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--spp", type=int, default=32)
    a = ap.parse_args(argv)
    if a.bootstrap:
        ids, _ = bootstrap_ids(a.res, a.spp)
        print("LANDMARK_IDS = np.array([" + ", ".join(str(int(i)) for i in ids) + "], dtype=np.int64)")
        return 0
    inner = []
    for s in a.seeds:
        r = evaluate_detector(make(s, "neutral", 512), a.res, a.spp)
        print(f"seed {s}: face found {r['found']}, inner 51 mean error {r['inner']:.4f} x interocular, "
              f"jaw 17 mean error {r['jaw']:.4f} x interocular (interocular {r['interocular_px']:.1f} px)")
        inner.append(r["inner"])
    print(f"mean over identities: inner {np.nanmean(inner):.4f}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
