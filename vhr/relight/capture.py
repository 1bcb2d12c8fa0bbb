"""The simulated capture of the seed's chapter 5 (section 5.2.1): exemplars, video, masks, probe.

What :func:`build_dataset` renders (all in one ``ndt-50`` camera, cropped to the head and
resized to S x S, see :func:`crop_camera`):

- ``E`` exemplar static poses (head rotations and expressions; seed: 6), each with its
  full OLAT set on ``ndt-931`` (41 conditions, :func:`vhr.render.olat.render_olat`) and its
  image under the interview pattern (:func:`vhr.stage.patterns.interview`) as the
  camcorder records it;
- a video of ``T`` frames (seed: 100) of a performance (:func:`vhr.subject.make_sequence`)
  under the interview pattern only, camcorder-encoded;
- the OLAT sets of the video frames, **for evaluation only**: a separate held-out store
  (``heldout/``) that :func:`~vhr.relight.dataset.load_dataset` does not read;
- masks: the exact coverage (alpha) of the subject, and GrabCut as the method would get
  it (:mod:`vhr.relight.masks`); their IoU is in the manifest;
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

The directory it writes and its reading: :mod:`vhr.relight.dataset`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from vhr import __version__
from vhr.errors import check
from vhr.io.atomic import atomic_dir
from vhr.progress import progress
from vhr.relight.dataset import DATA_FORMAT, N_CONDITIONS
from vhr.relight.masks import grabcut_mask, mask_iou
from vhr.render.olat import render_alpha_normals, render_olat
from vhr.render.probe import probe_weights
from vhr.render.response import DualGammaCurve, Quantize, SensorNoise
from vhr.stage.patterns import interview
from vhr.stage.presets import load_rig, load_stage
from vhr.subject import make as make_subject
from vhr.subject.sequence import make_sequence, rotation_matrix

log = logging.getLogger("vhr.relight.capture")

__all__ = ["DataConfig", "build_dataset", "crop_camera", "head_camera", "EXEMPLAR_POSES"]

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

    size: int = 512  # crop side S, px (seed 512)
    exemplars: int = 6  # static poses (seed 6)
    frames: int = 100  # video frames (seed 100)
    spp: int = 16  # exemplar renders
    video_spp: int = 16  # video renders
    texture_res: int = 512  # the subject's textures
    subject_seed: int = 0  # identity
    motion_seed: int = 1  # the performance
    fps: float = 24.0  # video rate
    max_rotation_deg: float = 20.0  # head rotation bound
    stage: str = "ndt-931"  # the dome
    rig: str = "ndt-50"  # the camcorders
    camera: int = 24  # index into the rig (24 faces the subject)
    crop_m: float = 0.36  # crop side at the head, m
    g1: float = 2.4  # dual gamma, dark end (hidden from the method)
    g2: float = 1.9  # dual gamma, bright end
    full_well: float = 4000.0  # electrons
    read_noise: float = 3.0  # electrons
    exposure_percentile: float = 99.5  # of exemplar 0's foreground ...
    exposure_level: float = 0.85  # ... maps to this signal level
    probe_res: int = 512  # mirror-ball probe render
    probe_spp: int = 16  # mirror-ball probe render
    seed: int = 0  # renderer seeds
    independent_interview: bool = True  # interview images from a second render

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


# -- cameras ---------------------------------------------------------------------------------
def crop_camera(camera, center_world, crop_px: int, size: int, name: str | None = None):
    """The camera of a square crop of ``camera``: ``crop_px`` native pixels around the
    projection of ``center_world``, resized to ``size`` x ``size`` (exact for a pinhole)."""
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
    cams = load_rig(cfg.rig)
    check(0 <= cfg.camera < len(cams), "head_camera()", "camera", f"in [0, {len(cams) - 1}]", cfg.camera)
    cam = cams[cfg.camera]
    dist = float(np.linalg.norm(cam.center - np.array([0.0, -0.04, 0.0])))
    crop_px = max(8, int(round(cfg.crop_m / dist * cam.K[0, 0])))
    return crop_camera(cam, [0.0, -0.04, 0.0], crop_px, cfg.size, name=f"{cam.name}-head")


# -- rendering -------------------------------------------------------------------------------
def _camcorder(linear_raw: np.ndarray, exposure: float, cfg: DataConfig, rng) -> np.ndarray:
    """Raw radiance -> uint8 codes: exposure, shot + read noise, dual gamma (eq. 5.1), 8 bits."""
    sig = np.asarray(linear_raw, np.float64) * exposure
    sig = SensorNoise(cfg.full_well, cfg.read_noise).apply(sig, rng=rng)
    enc = DualGammaCurve(cfg.g1, cfg.g2).apply(np.clip(sig, 0.0, 1.0))
    return Quantize(8).codes(enc)


def _pose_parts(cfg: DataConfig, pose):
    angles, expr = pose
    s = make_subject(cfg.subject_seed, expr, texture_res=cfg.texture_res)
    s = s.transformed(rotation_matrix(angles), np.zeros(3))
    return s.render_parts()


def _render_pose(parts, dome, cam, cond_weights, spp, seed, independent: bool = True):
    """OLAT set (C, H, W, 3), its interview-lit image, alpha and normals of one pose.

    The interview-lit image is an OLAT set relit with the interview pattern's
    per-condition weights (light is linear; the bank means of the pattern): a direct
    Mitsuba render of the 931-LED pattern with the ``direct`` integrator is far noisier
    at the same samples per pixel.
    ``independent``: that OLAT set is a second render with another seed, so the
    interview image's render noise is independent of the returned OLAT set's, as two
    captures are (otherwise a method that passes the input frame through would share the
    ground truth's noise).
    """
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
    seq = make_sequence(cfg.motion_seed, cfg.frames, fps=cfg.fps, max_rotation_deg=cfg.max_rotation_deg)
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
