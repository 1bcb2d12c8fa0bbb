"""Simulated capture of the seed's chapter 5 (section 5.2.1): exemplars, video, masks, probe.

What :func:`build_dataset` renders (all in one ``ndt-50`` camera, cropped to the head and
resized to S x S, see :func:`crop_camera`):

- ``E`` exemplar static poses (head rotations and expressions; seed: 6), each with its
  full OLAT set on ``ndt-931`` (41 conditions, :func:`vhr.render.olat.render_olat`) and its
  image under the interview pattern (:func:`vhr.stage.patterns.interview`) as the
  camcorder records it;
- a video of ``T`` frames (seed: 100) of a performance (:func:`vhr.subject.sequence`)
  under the interview pattern only, camcorder-encoded;
- the OLAT sets of the video frames, **for evaluation only**: a separate held-out store
  (``heldout/``) that :func:`load_dataset` does not read (use :func:`load_heldout`);
- masks: the exact coverage (alpha) of the subject, and GrabCut (``cv2.grabCut``
  initialised from a box) as the method would get it; their IoU is in the manifest;
- the ground-truth shading normals (Mitsuba ``aov`` ``nn:sh_normal``) for the SH baseline;
- the interview lighting measured by a mirror-ball light probe
  (:func:`vhr.render.probe.probe_weights`).

The camcorder: exposure (fixed per data set), Poisson + read noise
(:class:`vhr.render.response.SensorNoise`), the dual gamma curve of eq. 5.1 with
parameters hidden from the method (``hidden`` in the manifest; default g1 = 2.4,
g2 = 1.9) and 8-bit quantization. The method sees the encoded frames only.

Units the method works in ("normalized"): OLAT images are the rendered radiance times
one global factor ``olat_scale`` (the 99.5th foreground percentile of the exemplar OLATs
maps to 0.5, so the U-Net's sigmoid has headroom); ``interview_weights`` (C, 3) are the
probe's per-condition weights divided by the condition powers and scaled so that the
exemplars relit with them (eq. 5.3) have their 99.5th foreground percentile at 0.8.

On disk (one directory per configuration, named by a hash of the config, written
atomically; the manifest is written last so a directory with ``manifest.json`` is
complete)::

    <root>/<key>/manifest.json     config, shapes, probe, scales, GrabCut IoU, hidden camera
                 exemplars.npz     olat (E,C,H,W,3) f16, interview (E,H,W,3) u8 codes,
                                   interview_linear (E,H,W,3) f32 (noise-free, normalized),
                                   alpha, grabcut (E,H,W), normals (E,H,W,3), poses
                 video.npz         frames (T,H,W,3) u8 codes, alpha, grabcut, normals,
                                   linear (T,H,W,3) f32 (noise-free, normalized; evaluation)
                 heldout/frame_<t>.npz   olat (C,H,W,3) f16 of video frame t (evaluation only)
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import read_json
from vhr.render.olat import render_alpha_normals  # noqa: F401  (re-exported: part of this module's API)

log = logging.getLogger("vhr.relight.data")

__all__ = ["DataConfig", "RelightDataset", "build_dataset", "load_dataset", "load_heldout",
           "crop_camera", "head_camera", "render_alpha_normals", "grabcut_mask", "mask_iou",
           "check_olat", "EXEMPLAR_POSES", "DATA_FORMAT"]

DATA_FORMAT = 1
N_CONDITIONS = 41

# (yaw, pitch, roll) degrees and expression preset of the exemplar static poses
EXEMPLAR_POSES = (
    ((0.0, 0.0, 0.0), "neutral"),
    ((-18.0, 4.0, 0.0), "smile"),
    ((18.0, -4.0, 0.0), "jaw-open"),
    ((-8.0, -10.0, 3.0), "brow-raise"),
    ((8.0, 10.0, -3.0), "squint"),
    ((0.0, 2.0, 8.0), "pucker"),
)


@dataclass(frozen=True)
class DataConfig:
    """Settings of the simulated capture (see the module docstring).

    size: S of the S x S crops (seed: 512). exemplars: static poses (<= 6; seed 6).
    frames: video frames (seed: 100). spp / video_spp: samples per pixel of the exemplar /
    video renders (OLATs and interview images). texture_res: the subject's textures.
    subject_seed: identity; motion_seed: the performance; fps; max_rotation_deg of the head.
    stage, rig, camera: the dome and the camcorder (index into the rig; 24 is the one
    nearest the subject's front). crop_m: side of the square crop at the head, metres.
    g1, g2: the camcorder's dual gamma (hidden from the method). full_well, read_noise:
    sensor noise (electrons); exposure_percentile / exposure_level: the camera operator's
    exposure (that percentile of exemplar 0's foreground maps to that signal level).
    probe_res, probe_spp: the mirror-ball probe render. seed: renderer seeds.
    independent_interview: the interview-lit images come from a second OLAT render with
        other seeds (independent render noise, as a separate capture); False relights the
        returned OLAT set itself (half the render time).
    """

    size: int = 512
    exemplars: int = 6
    frames: int = 100
    spp: int = 16
    video_spp: int = 16
    texture_res: int = 512
    subject_seed: int = 0
    motion_seed: int = 1
    fps: float = 24.0
    max_rotation_deg: float = 20.0
    stage: str = "ndt-931"
    rig: str = "ndt-50"
    camera: int = 24
    crop_m: float = 0.36
    g1: float = 2.4
    g2: float = 1.9
    full_well: float = 4000.0
    read_noise: float = 3.0
    exposure_percentile: float = 99.5
    exposure_level: float = 0.85
    probe_res: int = 512
    probe_spp: int = 16
    seed: int = 0
    independent_interview: bool = True

    def __post_init__(self):
        w = "DataConfig()"
        check(isinstance(self.size, int) and self.size >= 16, w, "size", "an int >= 16", self.size)
        check(isinstance(self.exemplars, int) and 1 <= self.exemplars <= len(EXEMPLAR_POSES), w,
              "exemplars", f"an int in [1, {len(EXEMPLAR_POSES)}]", self.exemplars)
        check(isinstance(self.frames, int) and self.frames >= 1, w, "frames", "an int >= 1", self.frames)
        for n in ("spp", "video_spp", "probe_res", "probe_spp"):
            check(isinstance(getattr(self, n), int) and getattr(self, n) >= 1, w, n, "an int >= 1",
                  getattr(self, n))
        check(self.g1 >= 1 and self.g2 >= 1, w, "g1, g2", ">= 1 (an increasing curve)", (self.g1, self.g2))
        check(0 < self.crop_m < 2, w, "crop_m", "in (0, 2) metres", self.crop_m)
        check(0 < self.exposure_level <= 1, w, "exposure_level", "in (0, 1]", self.exposure_level)

    def key(self) -> str:
        """Hash of the configuration (the cache directory's name)."""
        blob = json.dumps({"format": DATA_FORMAT, **asdict(self)}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class RelightDataset:
    """What the method may use (the held-out OLATs of the video are not here).

    Arrays are float32 in the normalized units of the module docstring unless stated:
    exemplar_olat (E, C, H, W, 3); exemplar_encoded (E, H, W, 3) camcorder values in [0, 1];
    exemplar_alpha, exemplar_grabcut (E, H, W); exemplar_normals (E, H, W, 3);
    video_encoded (T, H, W, 3) in [0, 1]; video_alpha, video_grabcut (T, H, W);
    video_normals (T, H, W, 3); interview_weights (C, 3); probe_weights (C, 3) raw
    (radiance x sr); probe_latlong (h, 2h, 3) raw; condition_power (C,);
    condition_dirs (C, 3); manifest: the JSON manifest; path: its directory.
    ``exemplar_linear`` / ``video_linear``: noise-free linear renders (normalized, for
    evaluation and diagnostics only, never inputs to the method).
    """

    exemplar_olat: np.ndarray
    exemplar_encoded: np.ndarray
    exemplar_alpha: np.ndarray
    exemplar_grabcut: np.ndarray
    exemplar_normals: np.ndarray
    video_encoded: np.ndarray
    video_alpha: np.ndarray
    video_grabcut: np.ndarray
    video_normals: np.ndarray
    interview_weights: np.ndarray
    probe_weights: np.ndarray
    probe_latlong: np.ndarray
    condition_power: np.ndarray
    condition_dirs: np.ndarray
    manifest: dict = field(default_factory=dict)
    path: Path | None = None
    exemplar_linear: np.ndarray | None = None
    video_linear: np.ndarray | None = None

    def __post_init__(self):
        where = "RelightDataset()"
        o = np.asarray(self.exemplar_olat)
        check(o.ndim == 5 and o.shape[-1] == 3, where, "exemplar_olat", "of shape (E, C, H, W, 3)", o.shape)
        e, c, h, w, _ = o.shape
        check_olat(o[0], c if self.manifest.get("n_conditions") is None else int(self.manifest["n_conditions"]),
                   where, "exemplar_olat")
        for name, shape in (("exemplar_encoded", (e, h, w, 3)), ("exemplar_alpha", (e, h, w)),
                            ("exemplar_grabcut", (e, h, w)), ("exemplar_normals", (e, h, w, 3)),
                            ("interview_weights", (c, 3)), ("condition_power", (c,)),
                            ("condition_dirs", (c, 3))):
            a = np.asarray(getattr(self, name))
            check(a.shape == shape, where, name, f"of shape {shape}", a.shape)
        t = np.asarray(self.video_encoded).shape[0]
        for name, shape in (("video_encoded", (t, h, w, 3)), ("video_alpha", (t, h, w)),
                            ("video_grabcut", (t, h, w)), ("video_normals", (t, h, w, 3))):
            a = np.asarray(getattr(self, name))
            check(a.shape == shape, where, name, f"of shape {shape}", a.shape)

    @property
    def size(self) -> tuple[int, int]:
        return tuple(self.exemplar_olat.shape[2:4])

    @property
    def n_conditions(self) -> int:
        return int(self.exemplar_olat.shape[1])

    @property
    def n_exemplars(self) -> int:
        return int(self.exemplar_olat.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.video_encoded.shape[0])


def check_olat(stack, conditions: int = N_CONDITIONS, where: str = "check_olat()", param: str = "olat") -> np.ndarray:
    """Raise InputError unless ``stack`` is a (conditions, H, W, 3) finite OLAT set; return it."""
    a = np.asarray(stack)
    check(a.ndim == 4 and a.shape[-1] == 3, where, param, f"an OLAT set of shape ({conditions}, H, W, 3)", a.shape)
    check(a.shape[0] == conditions, where, param, f"an OLAT set of {conditions} conditions", a.shape[0])
    return a


# -- cameras ---------------------------------------------------------------------------------
def crop_camera(camera, center_world, crop_px: int, size: int, name: str | None = None):
    """The camera of a square crop of ``camera``: ``crop_px`` native pixels around the
    projection of ``center_world``, resized to ``size`` x ``size`` (exact for a pinhole)."""
    from dataclasses import replace

    c = camera.project(np.asarray(center_world, dtype=np.float64).reshape(1, 3))[0]
    x0 = int(round(c[0] - crop_px / 2.0))
    y0 = int(round(c[1] - crop_px / 2.0))
    s = size / float(crop_px)
    K = camera.K.copy()
    K[0, 0] *= s
    K[1, 1] *= s
    K[0, 2] = (camera.K[0, 2] - x0 + 0.5) * s - 0.5
    K[1, 2] = (camera.K[1, 2] - y0 + 0.5) * s - 0.5
    return replace(camera, name=name or f"{camera.name}-crop", K=K, width=int(size), height=int(size))


def head_camera(cfg: DataConfig):
    """The ``cfg.camera``-th camcorder of ``cfg.rig`` cropped to the head, ``cfg.size`` square."""
    from vhr.stage.presets import load_rig

    cams = load_rig(cfg.rig)
    check(0 <= cfg.camera < len(cams), "head_camera()", "camera", f"in [0, {len(cams) - 1}]", cfg.camera)
    cam = cams[cfg.camera]
    dist = float(np.linalg.norm(cam.center - np.array([0.0, -0.04, 0.0])))
    crop_px = max(8, int(round(cfg.crop_m / dist * cam.K[0, 0])))
    return crop_camera(cam, [0.0, -0.04, 0.0], crop_px, cfg.size, name=f"{cam.name}-head")


# -- rendering helpers -------------------------------------------------------------------------
def grabcut_mask(image_encoded: np.ndarray, margin: int | None = None, iters: int = 5) -> np.ndarray:
    """(H, W) bool foreground by ``cv2.grabCut`` initialised from a box (the image less a margin).

    ``image_encoded``: (H, W, 3) display-referred values in [0, 1] (a camcorder frame).
    """
    import cv2

    img = np.asarray(image_encoded, dtype=np.float64)
    check(img.ndim == 3 and img.shape[-1] == 3, "grabcut_mask()", "image_encoded", "of shape (H, W, 3)", img.shape)
    h, w = img.shape[:2]
    m = max(1, int(round(0.03 * min(h, w)))) if margin is None else int(margin)
    check(0 < m < min(h, w) // 2, "grabcut_mask()", "margin", f"in [1, {min(h, w) // 2 - 1}]", m)
    bgr = np.ascontiguousarray((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1])
    mask = np.zeros((h, w), np.uint8)
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(bgr, mask, (m, m, w - 2 * m, h - 2 * m), bgd, fgd, int(iters), cv2.GC_INIT_WITH_RECT)
    return (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)


def mask_iou(a, b) -> float:
    """Intersection over union of two masks (> 0.5 is foreground); 1.0 if both are empty."""
    a = np.asarray(a) > 0.5
    b = np.asarray(b) > 0.5
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else float(np.logical_and(a, b).sum() / u)


def _camcorder(linear_raw: np.ndarray, exposure: float, cfg: DataConfig, rng) -> np.ndarray:
    """Raw radiance -> uint8 codes: exposure, shot + read noise, dual gamma (eq. 5.1), 8 bits."""
    from vhr.render.response import DualGammaCurve, Quantize, SensorNoise

    sig = np.asarray(linear_raw, np.float64) * exposure
    sig = SensorNoise(cfg.full_well, cfg.read_noise).apply(sig, rng=rng)
    enc = DualGammaCurve(cfg.g1, cfg.g2).apply(np.clip(sig, 0.0, 1.0))
    return Quantize(8).codes(enc)


def _pose_parts(cfg: DataConfig, pose):
    import vhr.subject as subject
    from vhr.subject.sequence import rotation_matrix

    angles, expr = pose
    s = subject.make(cfg.subject_seed, expr, texture_res=cfg.texture_res)
    s = s.transformed(rotation_matrix(angles), np.zeros(3))
    return s.render_parts()


def _render_pose(parts, dome, cam, cond_weights, spp, seed, independent: bool = True):
    """OLAT set (C, H, W, 3), its interview-lit image, alpha and normals of one pose.

    The interview-lit image is an OLAT set relit with the interview pattern's
    per-condition weights (light is linear; the bank means of the pattern): a direct
    Mitsuba render of the 931-LED pattern with the ``direct`` integrator is far noisier
    (median relative error 50 / 29 / 15 % at 4 / 16 / 64 spp, measured at 64 x 64).
    ``independent``: that OLAT set is a second render with another seed, so the
    interview image's render noise is independent of the returned OLAT set's, as two
    captures are (otherwise a method that passes the input frame through would share the
    ground truth's noise).
    """
    from vhr.render.olat import render_olat

    stack = render_olat(parts, dome, cam, spp=spp, seed=seed, show_progress=False)
    src = render_olat(parts, dome, cam, spp=spp, seed=seed + 50021, show_progress=False) if independent else stack
    inter = np.einsum("ck,chwk->hwk", cond_weights, src, optimize=True).astype(np.float32)
    alpha, normals = render_alpha_normals(parts, cam, spp=max(4, min(spp, 16)), seed=seed + 2)
    return stack, inter, alpha, normals


def _fg_percentile(x: np.ndarray, mask: np.ndarray, q: float) -> float:
    """Percentile ``q`` of the foreground values of (..., H, W, 3) ``x`` under (..., H, W) mask."""
    m = np.broadcast_to(np.asarray(mask) > 0.5, x.shape[:-1])
    v = x[m]
    return float(np.percentile(v, q)) if v.size else float(np.max(x))


def build_dataset(cfg: DataConfig, root, *, force: bool = False, show_progress: bool = True) -> Path:
    """Render (or find in the cache) the data set of ``cfg`` under ``root``; return its directory."""
    from vhr import __version__
    from vhr.io.atomic import atomic_dir
    from vhr.progress import progress
    from vhr.render.probe import probe_weights
    from vhr.stage.patterns import interview
    from vhr.stage.presets import load_stage

    dome = load_stage(cfg.stage)
    # the stage preset and the package version join the config in the cache key
    h = hashlib.sha1(np.ascontiguousarray(dome.led_positions).tobytes())
    h.update(json.dumps([float(dome.led_radiance), [len(b) for b in dome.banks], __version__]).encode())
    out = Path(root) / f"relight-{cfg.size}-{cfg.key()}-{h.hexdigest()[:8]}"
    if (out / "manifest.json").is_file() and not force:
        log.info("using cached data set %s", out)
        return out
    t0 = time.perf_counter()
    check(dome.n_conditions == N_CONDITIONS, "build_dataset()", "stage", f"a stage of {N_CONDITIONS} conditions",
          dome.n_conditions)
    cam = head_camera(cfg)
    pat = interview(dome)
    cond_w = pat.condition_weights(dome)
    rng = np.random.default_rng([cfg.seed, 2021])

    # exemplars
    ex = {"olat": [], "inter": [], "alpha": [], "normals": []}
    poses = EXEMPLAR_POSES[: cfg.exemplars]
    for i, pose in enumerate(progress(poses, desc="exemplars", disable=not show_progress)):
        parts = _pose_parts(cfg, pose)
        st, inter, a, n = _render_pose(parts, dome, cam, cond_w, cfg.spp, cfg.seed + 101 * i,
                                       cfg.independent_interview)
        for k, v in zip(ex, (st, inter, a, n)):
            ex[k].append(v)
    ex = {k: np.stack(v) for k, v in ex.items()}
    fg = ex["alpha"] > 0.5
    olat_scale = 0.5 / max(_fg_percentile(ex["olat"].reshape(-1, *ex["olat"].shape[2:]),
                                          np.repeat(fg, N_CONDITIONS, axis=0), 99.5), 1e-20)
    exposure = cfg.exposure_level / max(_fg_percentile(ex["inter"][:1], fg[:1], cfg.exposure_percentile), 1e-20)

    # the light probe of the interview lighting, in the method's normalized units
    w_probe, latlong = probe_weights(dome, pat, res=cfg.probe_res, spp=cfg.probe_spp, seed=cfg.seed + 7)
    power = np.asarray(dome.condition_power, dtype=np.float64).reshape(-1)
    w_norm = w_probe / power[:, None]
    olat_n = ex["olat"] * olat_scale
    relit = np.einsum("ck,echwk->ehwk", w_norm, olat_n, optimize=True)
    w_norm *= 0.8 / max(_fg_percentile(relit, fg, 99.5), 1e-20)

    ex_codes = np.stack([_camcorder(ex["inter"][i], exposure, cfg, rng) for i in range(len(poses))])
    ex_gc = np.stack([grabcut_mask(c / 255.0) for c in ex_codes])

    # the video (interview lighting only) and its held-out OLATs
    import vhr.subject as subject

    seq = subject.sequence(cfg.motion_seed, cfg.frames, fps=cfg.fps, max_rotation_deg=cfg.max_rotation_deg)
    vid = {"inter": [], "alpha": [], "normals": []}
    held = []
    for t, fr in enumerate(progress(seq, desc="video", disable=not show_progress)):
        parts = fr.subject(cfg.subject_seed, texture_res=cfg.texture_res).render_parts()
        st, inter, a, n = _render_pose(parts, dome, cam, cond_w, cfg.video_spp, cfg.seed + 100003 + 31 * t,
                                       cfg.independent_interview)
        vid["inter"].append(inter)
        vid["alpha"].append(a)
        vid["normals"].append(n)
        held.append((st * olat_scale).astype(np.float16))
    vid = {k: np.stack(v) for k, v in vid.items()}
    v_codes = np.stack([_camcorder(vid["inter"][t], exposure, cfg, rng) for t in range(cfg.frames)])
    v_gc = np.stack([grabcut_mask(c / 255.0) for c in v_codes])

    # the linear images in normalized units: raw * exposure * (what maps exposure-signal to relit units)
    # = the noise-free interview renders on the scale of the normalized relit exemplars
    ratio = _ratio(ex["inter"] * olat_scale, np.einsum("ck,echwk->ehwk", w_norm, olat_n, optimize=True), fg)
    ious_ex = [mask_iou(a, g) for a, g in zip(ex["alpha"], ex_gc)]
    ious_v = [mask_iou(a, g) for a, g in zip(vid["alpha"], v_gc)]
    man = {
        "kind": "vhr.relight.dataset", "format": DATA_FORMAT, "config": asdict(cfg), "key": cfg.key(),
        "n_conditions": N_CONDITIONS, "size": [cfg.size, cfg.size], "exemplars": len(poses), "frames": cfg.frames,
        "camera": {"name": cam.name, "K": cam.K.tolist(), "R": cam.R.tolist(), "t": cam.t.tolist(),
                   "width": cam.width, "height": cam.height},
        "exemplar_poses": [{"angles_deg": list(p[0]), "expression": p[1]} for p in poses],
        "video_poses": [fr.to_dict() for fr in seq],
        "olat_scale": olat_scale,
        "linear_scale": float(olat_scale * ratio),
        "interview_weights": w_norm.tolist(), "probe_weights": w_probe.tolist(),
        "condition_power": power.tolist(), "condition_dirs": np.asarray(dome.condition_directions).tolist(),
        "grabcut_iou": {"exemplars": ious_ex, "video": ious_v,
                        "mean": float(np.mean(ious_ex + ious_v))},
        "hidden": {"g1": cfg.g1, "g2": cfg.g2, "exposure": exposure,
                   "note": "the camcorder's response; the method must not read this"},
        "seconds": None, "files": ["exemplars.npz", "video.npz", "probe.npz", "heldout/"],
    }
    lin_n = float(olat_scale * ratio)
    with atomic_dir(out) as tmp:
        np.savez(tmp / "exemplars.npz", olat=olat_n.astype(np.float16), interview=ex_codes,
                 interview_linear=(ex["inter"] * lin_n).astype(np.float32),
                 alpha=ex["alpha"], grabcut=ex_gc, normals=ex["normals"])
        np.savez(tmp / "video.npz", frames=v_codes, alpha=vid["alpha"], grabcut=v_gc, normals=vid["normals"],
                 linear=(vid["inter"] * lin_n).astype(np.float32))
        np.savez(tmp / "probe.npz", latlong=latlong.astype(np.float32))
        (tmp / "heldout").mkdir()
        for t, st in enumerate(held):
            np.savez(tmp / "heldout" / f"frame_{t:04d}.npz", olat=st)
        man["seconds"] = round(time.perf_counter() - t0, 2)
        (tmp / "manifest.json").write_text(json.dumps(man, indent=1))
    log.info("rendered data set %s in %.1f s", out, man["seconds"])
    return out


def _ratio(raw_normed: np.ndarray, relit: np.ndarray, fg: np.ndarray) -> float:
    """Least-squares factor r with r * raw_normed ~= relit on the foreground."""
    m = np.broadcast_to(fg[..., None], raw_normed.shape)
    a = raw_normed[m].astype(np.float64)
    b = relit[m].astype(np.float64)
    return float(a @ b / max(a @ a, 1e-30))


def _read_manifest(path: Path, where: str) -> dict:
    mpath = Path(path) / "manifest.json"
    if not mpath.is_file():
        raise InputError(f"{where}: 'path' must be a data set directory written by build_dataset() "
                         f"(with manifest.json), got {str(path)!r}")
    man = read_json(mpath, where)
    if not (isinstance(man, dict) and man.get("kind") == "vhr.relight.dataset"):
        raise InputError(f"{where}: {mpath} must be a vhr.relight.dataset manifest, got kind "
                         f"{man.get('kind') if isinstance(man, dict) else type(man).__name__!r}")
    if man.get("format") != DATA_FORMAT:
        raise InputError(f"{where}: {mpath} must have format {DATA_FORMAT}, got {man.get('format')!r}")
    return man


def load_dataset(path) -> RelightDataset:
    """The method-side data of a directory written by :func:`build_dataset` (no held-out OLATs)."""
    where = "load_dataset()"
    path = Path(path)
    man = _read_manifest(path, where)
    try:
        ex = np.load(path / "exemplars.npz")
        vd = np.load(path / "video.npz")
        pr = np.load(path / "probe.npz")
    except (OSError, ValueError) as exc:
        raise InputError(f"{where}: data set {str(path)!r} is incomplete ({exc})") from exc
    return RelightDataset(
        exemplar_olat=ex["olat"].astype(np.float32), exemplar_encoded=ex["interview"].astype(np.float32) / 255.0,
        exemplar_alpha=ex["alpha"], exemplar_grabcut=ex["grabcut"].astype(np.float32),
        exemplar_normals=ex["normals"], video_encoded=vd["frames"].astype(np.float32) / 255.0,
        video_alpha=vd["alpha"], video_grabcut=vd["grabcut"].astype(np.float32), video_normals=vd["normals"],
        interview_weights=np.asarray(man["interview_weights"], np.float32),
        probe_weights=np.asarray(man["probe_weights"], np.float32), probe_latlong=pr["latlong"],
        condition_power=np.asarray(man["condition_power"], np.float64),
        condition_dirs=np.asarray(man["condition_dirs"], np.float64), manifest=man, path=path,
        exemplar_linear=ex["interview_linear"], video_linear=vd["linear"])


def load_heldout(path, frames=None) -> np.ndarray:
    """(T, C, H, W, 3) float32 ground-truth OLATs of the video frames (evaluation only)."""
    where = "load_heldout()"
    path = Path(path)
    man = _read_manifest(path, where)
    idx = range(int(man["frames"])) if frames is None else list(frames)
    out = []
    for t in idx:
        f = path / "heldout" / f"frame_{int(t):04d}.npz"
        if not f.is_file():
            raise InputError(f"{where}: 'frames' must index held-out frames of {str(path)!r}, missing {f.name}")
        out.append(check_olat(np.load(f)["olat"].astype(np.float32), int(man["n_conditions"]), where, f.name))
    return np.stack(out)
