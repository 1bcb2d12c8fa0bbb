"""A user's own scan in vhr's frame: units, 68 landmarks, a rigid alignment.

vhr's frame (docs/CONTRACTS.md): metres, +Y up, the face looking +Z, the head at the
origin. A scan arrives in its scanner's units and orientation; with its 68 facial
landmarks (iBUG 300-W order, from a file or found by dlib on renders of the scan) it is
moved there by one rigid transform (the scale comes only from the units):

- the **origin** is the eye midpoint, the mean of the 12 eye landmarks 36-47;
- **+X** is the eye axis, from the subject's right eye (36-41) to the left (42-47);
- **+Z** is the face normal: the normal of the least-squares plane through the 51 inner
  landmarks (17-67: brows, nose, eyes, mouth), made perpendicular to X and pointing to the
  side of the nose tip (30), then tilted down by :data:`FACE_PITCH_DEG` about X;
- **+Y** completes the frame (Z x X), which puts the nose and mouth below the eyes (-Y).

The face plane leans back from the chin: on vhr's average digital human
(:class:`vhr.subject.identity.Identity()` defaults), with its landmarks on its visible
surface as an annotator marks them on a scan (:func:`surface_landmarks`), the plane's
normal points 9.4 degrees above the face's viewing direction. :data:`FACE_PITCH_DEG`
removes that lean, so that the average digital human comes back in its own orientation;
identities 0-5 of vhr come back within 10 degrees of theirs (head pitch differs between
faces; no landmark rule can know it). The eye midpoint of surface landmarks lies on the
eyelids, 1.2-1.7 cm in front of the eyeball centres that the digital human puts at the
origin. The jaw contour (0-16), which depends on the view, is not used.

:func:`scan_landmarks` finds the landmarks itself (``--align auto``): it renders the scan
from up to 26 directions (albedo under a light at the camera), runs dlib on each image
turned in 45 degree steps, stops at a detection seen within 45 degrees of frontal, casts
the 51 inner points onto the mesh (Mitsuba ray casts), aligns, and repeats on five views
around the front in vhr's frame (the median of their lifted points) until the frame moves
by less than half a degree (at most 3 rounds).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from vhr.errors import InputError
from vhr.mesh import RenderPart

FACE_PITCH_DEG = 9.3862   # the face-plane normal's lean on the average identity (reference_pitch_deg)
EYES = np.arange(36, 48)
RIGHT_EYE = np.arange(36, 42)
LEFT_EYE = np.arange(42, 48)
INNER = np.arange(17, 68)
MOUTH = np.arange(48, 68)
NOSE_TIP = 30
ALIGN_MODES = "none, auto or landmarks:<file.json|.pts|.ljson>"


@dataclass(frozen=True)
class Alignment:
    """x_vhr = rotation @ (scale * x_file) + translation.

    scale: metres per file unit (``--units``); rotation (3, 3), translation (3,) metres;
    landmarks: (68, 3) in vhr's frame (NaN where unknown, e.g. the jaw of detected points);
    source: ``"file:<path>"``, ``"auto"`` or ``"none"``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    landmarks: np.ndarray | None
    source: str

    def apply(self, points: np.ndarray) -> np.ndarray:
        return (self.scale * np.asarray(points, np.float64)) @ self.rotation.T + self.translation

    def to_dict(self) -> dict:
        return {"source": self.source, "scale": self.scale, "rotation": self.rotation.tolist(),
                "translation": self.translation.tolist(),
                "rule": "eye midpoint (landmarks 36-47) at the origin, eye axis +X, face normal +Z "
                        f"(inner-landmark plane tilted {FACE_PITCH_DEG} deg), +Y up"}


def _pitch_matrix(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def face_axes(landmarks: np.ndarray, where: str = "face_frame()", param: str = "landmarks") -> np.ndarray:
    """(3, 3) rows x, y, z of the face-plane frame (module docstring, before the pitch) of
    (68, 3) metric landmarks in any frame; one-line InputErrors for too few points, an
    implausible eye distance (wrong units) and mirrored or reordered points."""
    L = np.asarray(landmarks, np.float64)
    if L.shape != (68, 3):
        raise InputError(f"{where}: '{param}' must be 68 3D points in iBUG order, got shape {L.shape}")
    ok = np.isfinite(L).all(1)
    if not ok[EYES].all() or ok[INNER].sum() < 20 or not ok[MOUTH].any():
        raise InputError(f"{where}: '{param}' must have the 12 eye points (36-47), some mouth points (48-67) "
                         f"and >= 20 of the 51 inner points, got {int(ok[EYES].sum())} eye and "
                         f"{int(ok[INNER].sum())} inner points")
    x = L[LEFT_EYE].mean(0) - L[RIGHT_EYE].mean(0)
    d = float(np.linalg.norm(x))
    if not 0.03 <= d <= 0.2:
        raise InputError(f"{where}: the eye centres must be 3-20 cm apart in metres, got {d:.4g} m; "
                         "check '--units' (mm|cm|m) and that the landmarks are in the mesh's units")
    x /= d
    P = L[INNER][ok[INNER]]
    c = P.mean(0)
    z = np.linalg.svd(P - c)[2][2]
    z = z - z.dot(x) * x
    z /= np.linalg.norm(z)
    tip = L[NOSE_TIP] if ok[NOSE_TIP] else L[27:36][ok[27:36]].mean(0) if ok[27:36].any() else c
    if (tip - c).dot(z) < 0:
        z = -z
    y = np.cross(z, x)
    mouth = L[MOUTH][ok[MOUTH]].mean(0)
    if (mouth - L[EYES].mean(0)).dot(y) >= 0:
        raise InputError(f"{where}: '{param}' must be in iBUG 300-W order (the subject's right eye 36-41, left "
                         "eye 42-47, mouth 48-67); these put the mouth above the eyes (mirrored or reordered?)")
    return np.stack([x, y, z])


def face_frame(landmarks: np.ndarray, where: str = "face_frame()", param: str = "landmarks"):
    """(rotation (3, 3), translation (3,)) moving (68, 3) metric landmarks' frame into vhr's
    (module docstring): x_vhr = R x + t."""
    L = np.asarray(landmarks, np.float64)
    R = _pitch_matrix(FACE_PITCH_DEG).T @ face_axes(L, where, param)
    return R, -R @ L[EYES].mean(0)


def surface_landmarks(parts: Sequence[RenderPart], landmarks: np.ndarray, front=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(68, 3) landmarks moved onto the visible surface seen from ``front``: the first hit
    on ``parts`` of a ray from 0.5 m in front of each point back along -``front`` (the point
    itself where it misses or passes behind it). What an annotator clicking on a scan marks; vhr's landmark
    vertex ids put six eye points (36-38, 43-45) on the inner eyelid, up to 3 cm behind."""
    from vhr.render.raycast import first_hits

    L = np.asarray(landmarks, np.float64)
    f = np.asarray(front, np.float64) / np.linalg.norm(front)
    _, t = first_hits(list(parts), L + 0.5 * f, np.broadcast_to(-f, L.shape))
    t = np.where(t < 0.5 + 1e-3, t, 0.5)   # a miss, or a ray slipping between triangles at a vertex
    return L + (0.5 - t)[:, None] * f


def reference_pitch_deg() -> float:
    """The face-plane lean of vhr's average identity, from its landmarks on its visible
    surface (:func:`surface_landmarks`; what :data:`FACE_PITCH_DEG` holds); builds the
    digital human (seconds)."""
    from vhr.subject.identity import Identity
    from vhr.subject.subject import make

    s = make(0, "neutral", 64, identity=Identity())
    ax = face_axes(surface_landmarks(s.render_parts(), s.landmarks))
    return float(np.degrees(np.arctan2(ax[2, 1], ax[2, 2])))


def transform_parts(parts: Sequence[RenderPart], rotation, translation, scale: float = 1.0) -> list[RenderPart]:
    """Parts moved by x' = R (scale x) + t (shading normals rotated)."""
    R = np.asarray(rotation, np.float64)
    t = np.asarray(translation, np.float64).reshape(3)
    out = []
    for p in parts:
        v = (scale * np.asarray(p.vertices, np.float64)) @ R.T + t
        n = None if p.normals is None else np.asarray(p.normals, np.float64) @ R.T
        out.append(replace(p, vertices=v, normals=n))
    return out


# ----------------------------------------------------------------------------- auto
def _rotated(img: np.ndarray, deg: float):
    """(the image turned by ``deg`` about its centre, the 2x3 affine taking that image's
    pixel coordinates back to ``img``'s)."""
    import cv2

    h, w = img.shape[:2]
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), deg, 1.0)
    return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_LINEAR), cv2.invertAffineTransform(M)


def shaded_render(parts: Sequence[RenderPart], camera, spp: int = 2) -> np.ndarray:
    """(H, W, 3) the parts' albedo lit by a light at the camera (0.2 + 0.8 cos): one AOV
    render (albedo, shading normal), no emitters; for the detector, not for measurement."""
    from vhr import backend
    from vhr.render.scene import build_scene

    mi = backend.init()
    scene, _ = build_scene(parts, camera, spp=spp, rfilter="box", pixel_format="rgba",
                           integrator={"type": "aov", "aovs": "al:albedo,nn:sh_normal",
                                       "integrator": {"type": "direct", "hide_emitters": True}})
    img = np.asarray(mi.render(scene, spp=spp))
    al, n = img[..., 4:7].astype(np.float64), img[..., 7:10].astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)
    px = np.stack(np.meshgrid(np.arange(camera.width), np.arange(camera.height)), -1).reshape(-1, 2)
    _, dirs = camera.rays(px)
    cos = np.clip(-(n.reshape(-1, 3) * dirs).sum(1), 0.0, 1.0).reshape(camera.height, camera.width, 1)
    return (al * (0.2 + 0.8 * cos)).astype(np.float32)


def _lift(scene, cam, pts2d: np.ndarray) -> np.ndarray:
    """(68, 3) first hits on the scene of the rays through dlib's points; NaN for the jaw
    (silhouette points) and for rays that miss."""
    from vhr.render.raycast import first_hits

    o, d = cam.rays(pts2d)
    _, t = first_hits(scene, o, d)
    t[:17] = np.nan
    # a ray through an open eye or mouth of a scan without eyeballs or lip contact passes
    # into the head: such points (and misses) take the median depth of the face's points
    med = np.nanmedian(np.where(np.isfinite(t), t, np.nan)[17:])
    far = ~np.isfinite(t) | (t > med + 0.03)
    far[:17] = False
    t[far] = med
    X = o + d * t[:, None]
    X[:17] = np.nan
    return X


def _view_directions() -> np.ndarray:
    """The 26 directions of a 3 x 3 x 3 grid around its centre (at most 27 degrees from any
    direction), axis directions first."""
    g = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                 np.float64)
    g = g[np.argsort(np.abs(g).sum(1), kind="stable")]
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def scan_landmarks(parts: Sequence[RenderPart], res: int = 384, spp: int = 2, refine: int = 3,
                   where: str = "subject", param: str = "--align") -> np.ndarray:
    """(68, 3) landmarks of a scan (metres, the parts' own frame) found by dlib on renders
    (module docstring); the 17 jaw points are NaN. A one-line InputError when no view shows
    a face dlib finds.

    Search: the 26 directions of :func:`_view_directions`, each image turned in 45 degree
    steps; the first detection whose lifted points make a valid face frame seen within 45
    degrees of frontal ends it (else the most frontal one). Then up to ``refine`` rounds in
    the frame found so far: five views around the front (:func:`_refine_cameras`), each
    detected and lifted, the per-point median of the lifted points aligned again."""
    from vhr.render.raycast import occluder_scene
    from vhr.stage.camera import Camera
    from vhr.subject.landmarks import detect

    parts = list(parts)
    V = np.concatenate([np.asarray(p.vertices, np.float64) for p in parts])
    lo, hi = V.min(0), V.max(0)
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2
    fov = 30.0
    dist = 1.1 * radius / np.sin(np.radians(fov / 2))
    _, scene = occluder_scene(parts, "scan_landmarks()")
    best, best_score = None, -np.inf
    axes = np.eye(3)
    for d in _view_directions():
        up = axes[int(np.argmin(np.abs(d)))]
        cam = Camera.look_at("scan-view", centre + dist * d, centre, up=up, width=res, height=res, fov_deg=fov)
        img = shaded_render(parts, cam, spp)
        for deg in range(0, 360, 45):
            rimg, back = _rotated(img, deg)
            pts = detect(rimg)
            if pts is None:
                continue
            L = _lift(scene, cam, np.c_[pts, np.ones(68)] @ back.T)
            try:
                ax = face_axes(L)
            except InputError:
                continue
            v = cam.center - L[EYES].mean(0)
            score = float(ax[2].dot(v) / np.linalg.norm(v))
            if score > best_score:
                best, best_score = L, score
        if best_score > np.cos(np.radians(45)):
            break
    if best is None:
        raise InputError(f"{where}: '{param}' auto found no face on renders of the scan from 26 directions "
                         f"({res} px); give its 68 landmarks with --align landmarks:FILE")
    L = best
    for _ in range(int(refine)):
        R, t = face_frame(L)
        moved = transform_parts(parts, R, t)
        _, mscene = occluder_scene(moved, "scan_landmarks()")
        lifted = []
        for cam in _refine_cameras(res):
            pts = detect(shaded_render(moved, cam, spp))
            if pts is not None:
                lifted.append(_lift(mscene, cam, pts))
        if not lifted:
            break
        Lv = np.median(np.stack(lifted), axis=0)   # dlib's jitter between views, averaged out
        try:
            R2, _ = face_frame(Lv)
        except InputError:
            break
        L = (Lv - t) @ R   # back into the scan's frame
        if np.degrees(np.arccos(np.clip((np.trace(R2) - 1) / 2, -1, 1))) < 0.5:
            break
    return L


def _refine_cameras(res: int) -> list:
    """Five views of vhr's origin from 0.9 m: frontal, and 10 degrees left, right, above and
    below (20 degrees wide)."""
    from vhr.stage.camera import Camera

    c = np.array([0.0, -0.02, 0.0])
    cams = []
    for yaw, pitch in ((0, 0), (-10, 0), (10, 0), (0, 10), (0, -10)):
        a, b = np.radians(yaw), np.radians(pitch)
        d = np.array([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)])
        cams.append(Camera.look_at("scan-refine", c + 0.9 * d, c, width=res, height=res, fov_deg=20.0))
    return cams


# ----------------------------------------------------------------------------- specs
def parse_align(align: str | None, where: str = "subject", param: str = "--align") -> tuple[str, str | None]:
    """``None``/``none`` -> ("none", None); ``auto``; ``landmarks:FILE`` -> ("landmarks", FILE)."""
    if align is None or align == "none":
        return "none", None
    if align == "auto":
        return "auto", None
    if align.startswith("landmarks:") and len(align) > len("landmarks:"):
        return "landmarks", align[len("landmarks:"):]
    raise InputError(f"{where}: '{param}' must be {ALIGN_MODES}, got {align!r}")


def load_scan(path: str | os.PathLike, albedo: str | os.PathLike | None = None, units: str | None = None,
              align: str | None = None, name: str = "subject") -> tuple[list[RenderPart], dict]:
    """(parts, info) of a scan (OBJ/PLY with UVs, :func:`vhr.io.mesh.load_render_part`) in
    vhr's frame: scaled by ``units`` (mm|cm|m, default m) and, with ``align`` (``auto`` or
    ``landmarks:FILE``), moved by :func:`face_frame` of its landmarks. ``info`` (for
    manifests) records the path, units and the alignment."""
    from vhr.io.landmarks import read_landmarks
    from vhr.io.mesh import load_render_part, units_scale

    scale = units_scale(units)
    mode, file = parse_align(align)
    part = load_render_part(path, albedo, name=name, scale=scale)
    info = {"kind": "mesh", "path": os.fspath(path), "albedo": None if albedo is None else os.fspath(albedo),
            "units": units or "m"}
    if mode == "none":
        return [part], info
    if mode == "landmarks":
        L = read_landmarks(file, where="subject", param="--align") * scale
        src = f"file:{file}"
    else:
        L = scan_landmarks([part])
        src = "auto"
    R, t = face_frame(L, "subject", "--align")
    parts = transform_parts([part], R, t)
    al = Alignment(scale, R, t, L @ R.T + t, src)
    info["alignment"] = al.to_dict()
    return parts, info
