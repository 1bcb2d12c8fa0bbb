"""Capture folders for the reconstruction (seed 3.2 "Capture Setup" / 3.6 rig).

A capture folder holds one frame seen by a calibrated rig::

    DIR/
      calibration.yaml | calibration.yml | calibration.xml | calibration.json | colmap/
                                   the rig (vhr.stage.calibration: OpenCV, JSON or COLMAP text)
      images/<camera name>.exr     linear float, (H, W) monochrome or (H, W, 3) RGB
      images/<camera name>.png     (or PNG / JPEG, sRGB-decoded to linear)
      landmarks.json               optional: {camera name: [[x, y] x 68] or null}, 2D dlib-order
                                   landmarks used instead of running dlib (see
                                   :mod:`vhr.recon.pipeline`)
      capture.json                 optional manifest (how it was made)
      ground_truth.npz             optional, simulated captures only: ``vertices`` (V, 3)

A template folder is a capture folder of the reference subject plus ``template.npz`` with
``vertices`` (V, 3) metres in vhr's template topology (:mod:`vhr.subject.template`) and
optional ``eye_pivots`` (2, 3).

- :func:`write_captures` simulates a capture with :func:`vhr.render.render_patterns`
  (the ``mvs-12`` rig, the capture sphere's flat blue light, monochrome: the blue channel)
  of a digital human, or of a scan's render parts (:func:`vhr.render.subjects.resolve_subject`;
  then without ground_truth.npz or template.npz, which need vhr's template topology).
  With ``crop`` every camera reads out one window of its sensor at the full sensor's
  sampling (:meth:`vhr.stage.camera.Camera.crop`, rendered through Mitsuba's film crop
  window): "face" (:func:`~vhr.render.crop.crop_rig`, one window size for all cameras, placed on each
  camera's view of :func:`~vhr.render.crop.face_points`) or an explicit (x0, y0, width, height). The
  calibration then holds the cropped cameras and capture.json the windows.
- :func:`read_captures`, :func:`read_template` read them back with one-line
  :class:`~vhr.errors.InputError` for disagreeing calibration/image counts, images of
  different sizes, images that do not match their camera, and templates of another
  topology.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path
from vhr.render.crop import CROPS, FACE_BOX_MM, crop_rig, face_points  # noqa: F401 - their home is vhr.render.crop
from vhr.stage.camera import Camera

IMAGE_EXTS = (".exr", ".png", ".jpg", ".jpeg", ".hdr")
CALIBRATION_NAMES = ("calibration.yaml", "calibration.yml", "calibration.xml", "calibration.json", "colmap")
DEFAULT_STAGE = "capture-sphere"
DEFAULT_RIG = "mvs-12"


@dataclass(frozen=True, eq=False)
class Captures:
    """One frame of a calibrated multi-view capture.

    cameras: C cameras; images: C float32 (H, W) monochrome linear images (RGB files are
    reduced to their mean, or the blue channel when ``channel`` says so); landmarks2d:
    (C, 68, 2) float64 with NaN for missing views, or None; ground_truth: (V, 3) or None;
    manifest: the capture.json dict (may be empty); path: the folder.
    """

    cameras: list
    images: list
    landmarks2d: np.ndarray | None
    ground_truth: np.ndarray | None
    manifest: dict
    path: Path | None = None

    @property
    def n_views(self) -> int:
        return len(self.cameras)


@dataclass(frozen=True, eq=False)
class Template:
    """The reference (template) subject: its captures and its mesh.

    captures: :class:`Captures` of the template; vertices: (V, 3) metres in vhr's template
    topology; eye_pivots: (2, 3) metres (fitted to the eyeballs when absent).
    """

    captures: Captures
    vertices: np.ndarray
    eye_pivots: np.ndarray


def _calibration_path(folder: Path) -> Path:
    for n in CALIBRATION_NAMES:
        p = folder / n
        if p.exists():
            return p
    raise InputError(f"read_captures(): 'captures' {os.fspath(folder)!r} must hold one of "
                     f"{', '.join(CALIBRATION_NAMES)}, found none")


def to_mono(image: np.ndarray, channel: str = "mean") -> np.ndarray:
    """(H, W) float32 from an (H, W) or (H, W, 3) image: the channel mean or one of r/g/b."""
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 2:
        return a
    check(a.ndim == 3 and a.shape[2] >= 3, "to_mono()", "image", "(H, W) or (H, W, 3)", a.shape)
    if channel == "mean":
        return a[..., :3].mean(2)
    return a[..., "rgb".index(channel)].copy()


def read_captures(folder: str | os.PathLike) -> Captures:
    """Read a capture folder (module docstring); errors are one-line InputErrors."""
    from vhr.io.images import read_image
    from vhr.stage.calibration import read_rig

    where = "read_captures()"
    d = Path(folder)
    check(d.is_dir(), where, "captures", "an existing folder", os.fspath(d))
    cams = read_rig(_calibration_path(d))
    img_dir = d / "images"
    check(img_dir.is_dir(), where, "captures", f"a folder with an images/ subfolder ({os.fspath(d)})", "none")
    files = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS)
    by_stem: dict[str, Path] = {}
    for p in files:
        check(p.stem not in by_stem, where, "images", "one image per camera", f"two files for {p.stem!r}")
        by_stem[p.stem] = p
    names = [c.name for c in cams]
    if len(files) != len(cams):
        raise InputError(f"{where}: the calibration has {len(cams)} cameras but images/ holds {len(files)} images "
                         f"in {os.fspath(d)}")
    missing = [n for n in names if n not in by_stem]
    check(not missing, where, "images", f"one file named after each camera ({names[:3]}...)",
          f"no image for {missing[:3]}")
    manifest = {}
    if (d / "capture.json").is_file():
        try:
            manifest = json.loads((d / "capture.json").read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{where}: 'capture.json' in {os.fspath(d)} is not valid JSON ({exc.msg})") from None
    channel = manifest.get("channel", "mean")
    images = []
    size0 = None
    for cam in cams:
        img = to_mono(read_image(by_stem[cam.name]), channel if channel in ("r", "g", "b") else "mean")
        check(bool(np.isfinite(img).all()), where, "images", "finite pixel values", f"NaN/Inf in {cam.name}")
        size0 = img.shape if size0 is None else size0
        if img.shape != size0:
            raise InputError(f"{where}: images must all have one size, got {size0[1]}x{size0[0]} and "
                             f"{img.shape[1]}x{img.shape[0]} ({by_stem[cam.name].name})")
        check(img.shape == (cam.height, cam.width), where, "images",
              f"the calibrated size of camera {cam.name!r} ({cam.width}x{cam.height})",
              f"{img.shape[1]}x{img.shape[0]}")
        images.append(img)
    lm = None
    if (d / "landmarks.json").is_file():
        try:
            raw = json.loads((d / "landmarks.json").read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{where}: 'landmarks.json' in {os.fspath(d)} is not valid JSON ({exc.msg})") from None
        lm = np.full((len(cams), 68, 2), np.nan)
        for i, n in enumerate(names):
            pts = raw.get(n)
            if pts is None:
                continue
            a = np.asarray(pts, dtype=np.float64)
            check(a.shape == (68, 2), where, "landmarks.json", "(68, 2) points per camera", f"{a.shape} for {n}")
            lm[i] = a
    gt = None
    if (d / "ground_truth.npz").is_file():
        with np.load(d / "ground_truth.npz") as z:
            gt = np.asarray(z["vertices"], dtype=np.float64)
    return Captures(cams, images, lm, gt, manifest, d)


def read_template(folder: str | os.PathLike) -> Template:
    """Read a template folder: captures plus ``template.npz`` in vhr's topology."""
    from vhr.subject.template import load_template

    where = "read_template()"
    d = Path(folder)
    check(d.is_dir(), where, "template", "an existing folder", os.fspath(d))
    check((d / "template.npz").is_file(), where, "template", "a folder with template.npz", os.fspath(d))
    t = load_template()
    try:
        with np.load(d / "template.npz") as z:
            V = np.asarray(z["vertices"], dtype=np.float64)
            faces = np.asarray(z["faces"]) if "faces" in z else None
            piv = np.asarray(z["eye_pivots"], dtype=np.float64) if "eye_pivots" in z else None
    except (KeyError, ValueError, OSError) as exc:
        raise InputError(f"{where}: 'template.npz' in {os.fspath(d)} must hold 'vertices' ({exc})") from None
    if V.shape != (t.n_vertices, 3) or (faces is not None and (faces.shape != t.faces.shape
                                                               or not np.array_equal(faces, t.faces))):
        raise InputError(f"{where}: the template must have vhr's template topology ({t.n_vertices} vertices, "
                         f"{len(t.faces)} faces), got {V.shape[0]} vertices"
                         + ("" if faces is None else f", {len(faces)} faces"))
    check(bool(np.isfinite(V).all()), where, "template", "finite vertices", "NaN/Inf")
    if piv is None:
        piv = np.stack([V[t.part_vertices(n)].mean(0) for n in ("eye-l", "eye-r")])
    caps = read_captures(d)
    return Template(caps, V, piv)


LIGHTS = ("pattern", "uniform")


def render_views(subject, cameras: Sequence[Camera], *, stage: str = DEFAULT_STAGE, spp: int = 16, seed: int = 0,
                 light: str = "pattern", show_progress: bool = True) -> list[np.ndarray]:
    """Monochrome (blue-channel) renders (H, W) float32 of a subject under flat blue light.

    subject: a :class:`vhr.subject.Subject` or a list of render parts (a scan).

    light: "pattern" renders the stage's LEDs with :func:`vhr.stage.patterns.flat` (blue)
    through :func:`vhr.render.render_patterns`; "uniform" renders the continuous limit of
    that flat sphere, a constant blue environment of radiance 1 (the capture sphere's LEDs
    are normalised to light the centre like it), with :func:`vhr.render.render_envmap`:
    the same irradiance with much less Monte Carlo noise at equal time, because 346 small
    LEDs are hard to sample.
    """
    import vhr.render as R
    from vhr.progress import progress
    from vhr.stage import patterns as P
    from vhr.stage.presets import load_stage

    check(light in LIGHTS, "render_views()", "light", f"one of {LIGHTS}", light)
    parts = list(subject) if isinstance(subject, (list, tuple)) else subject.render_parts()
    out = []
    if light == "pattern":
        dome = load_stage(stage)
        pat = P.flat(dome, "blue")
    else:
        env = np.zeros((16, 32, 3), np.float32)
        env[..., 2] = 1.0
    for i, cam in enumerate(progress(list(cameras), desc="render views", disable=not show_progress)):
        if light == "pattern":
            img = R.render_patterns(parts, dome, cam, [pat], spp=spp, seed=seed + i, show_progress=False)[0]
        else:
            img = R.render_envmap(parts, cam, env, spp=spp, seed=seed + i)
        out.append(np.ascontiguousarray(img[..., 2], dtype=np.float32))
    return out


def select_cameras(cameras: Sequence[Camera], views: Sequence[int] | None) -> list[Camera]:
    cams = list(cameras)
    if views is None:
        return cams
    idx = [int(v) for v in views]
    check(len(idx) >= 2 and all(0 <= v < len(cams) for v in idx) and len(set(idx)) == len(idx),
          "select_cameras()", "views", f">= 2 distinct indices in [0, {len(cams)})", idx)
    return [cams[v] for v in idx]


def write_captures(folder: str | os.PathLike, subject, *, rig: str = DEFAULT_RIG, width: int = 512,
                   views: Sequence[int] | None = None, stage: str = DEFAULT_STAGE, spp: int = 16, seed: int = 0,
                   calibration: str = "calibration.yaml", landmarks2d: np.ndarray | None = None,
                   ground_truth: bool = True, template: bool = False, light: str = "pattern",
                   show_progress: bool = True, subject_info: dict | None = None,
                   crop: str | tuple[int, int, int, int] | None = None) -> Captures:
    """Simulate and write a capture folder of ``subject`` (a :class:`vhr.subject.Subject`,
    or a list of render parts: a scan, with ``subject_info`` for capture.json; a scan has no
    ground truth in the template topology, so ground_truth is skipped and template refused).

    rig/width/views: the cameras (``load_rig(rig, width)``, a subset by index; ``width``
    is the full sensor's); crop: None (whole frames), "face" or (x0, y0, width, height):
    render only that window of each sensor at its full sampling (:func:`crop_rig`; the
    calibration holds the cropped cameras, capture.json the windows); stage: the light
    (flat blue); calibration: the file name (``.yaml``/``.json``) or ``colmap``;
    landmarks2d: optional (C, 68, 2) points in the full sensors' pixels (the uncropped
    rig's), written to landmarks.json in each window's pixels; ground_truth: write the
    subject's vertices; template: also write template.npz (the reference subject).
    Every file is written atomically.
    """
    from vhr.io.images import write_exr
    from vhr.stage.calibration import write_rig
    from vhr.stage.presets import load_rig

    where = "write_captures()"
    check(calibration in CALIBRATION_NAMES, where, "calibration", f"one of {CALIBRATION_NAMES}", calibration)
    scan = isinstance(subject, (list, tuple))
    if scan and template:
        raise InputError(f"{where}: 'template' needs a digital human (vhr's template topology), "
                         "not a mesh subject; make the template with --subject default")
    ground_truth = ground_truth and not scan
    cams = select_cameras(load_rig(rig, width=int(width)), views)
    if crop is not None:
        cams = crop_rig(cams, crop, face_points(subject) if isinstance(crop, str) else None)
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    images = render_views(subject, cams, stage=stage, spp=spp, seed=seed, light=light, show_progress=show_progress)
    for cam, img in zip(cams, images):
        write_exr(d / "images" / f"{cam.name}.exr", img)
    write_rig(d / calibration, cams)
    subj = dict(subject_info or {"kind": "mesh"}) if scan else {
        "seed": int(subject.seed), "expression": {k: float(w) for k, w in subject.expression.items()}}
    manifest = {"format": "vhr-captures", "version": 1, "subject": subj,
                "rig": rig, "width": int(width), "views": [c.name for c in cams], "stage": stage,
                "pattern": "flat-blue", "light": light, "channel": "b", "spp": int(spp), "seed": int(seed), "units": "m"}
    if crop is not None:  # the windows (x0, y0, width, height) on each full sensor
        manifest["crop"] = {"mode": crop if isinstance(crop, str) else "window", "sensor": list(cams[0].sensor_size),
                            "windows": {c.name: list(c.window) for c in cams}}
    with atomic_path(d / "capture.json") as tmp:
        tmp.write_text(json.dumps(manifest, indent=1))
    if landmarks2d is not None:
        lm = np.asarray(landmarks2d, dtype=np.float64)
        check(lm.shape == (len(cams), 68, 2), where, "landmarks2d", f"({len(cams)}, 68, 2)", lm.shape)
        lm = lm - np.array([c.window[:2] for c in cams], np.float64)[:, None, :]
        data = {c.name: (None if not np.isfinite(p).all() else p.tolist()) for c, p in zip(cams, lm)}
        with atomic_path(d / "landmarks.json") as tmp:
            tmp.write_text(json.dumps(data))
    if ground_truth:
        with atomic_path(d / "ground_truth.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, vertices=subject.vertices, eye_pivots=subject.eye_pivots)
    if template:
        with atomic_path(d / "template.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, vertices=subject.vertices, faces=subject.faces, eye_pivots=subject.eye_pivots)
    return Captures(cams, images, None if landmarks2d is None else lm,
                    np.asarray(subject.vertices) if ground_truth else None, manifest, d)
