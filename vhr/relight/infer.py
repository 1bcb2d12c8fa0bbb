"""Relighting a video with a trained network (``vhr relight video``, seed 5.2.4).

A model directory holds ``final.pt`` (:func:`vhr.relight.unet.save_unet`) and
``calibration.json`` (the camera linearization and the interview lighting of
:class:`vhr.relight.calibration.Calibration`, plus the stage name), as written by
``vhr relight train`` / ``evaluate``. Frames: a directory of camcorder images
(PNG/JPEG, encoded; linearized with the calibration) or linear EXRs, all S x S with S
the network's training size (or any size divisible by ``2^(depth-1)``). Every frame
is masked with GrabCut, its OLAT set predicted batch by batch, and relit with an HDRI
(optionally rotating by ``rotate_per_frame`` degrees per frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import read_json
from vhr.io.images import read_image, write_exr, write_png
from vhr.progress import progress
from vhr.relight import require_torch
from vhr.relight.calibration import Calibration, linearize_frames
from vhr.relight.masks import grabcut_mask
from vhr.render.envmap import downsample, env_weights
from vhr.stage.presets import load_stage

torch = require_torch()

from vhr.relight.unet import load_unet  # noqa: E402

__all__ = ["Relighter", "load_relighter", "predict_olat", "read_frames", "list_frames", "relight_video",
           "hdri_condition_weights", "FRAME_EXTS"]

FRAME_EXTS = (".png", ".jpg", ".jpeg", ".exr")


@dataclass(eq=False)
class Relighter:
    """A trained network with its calibration; ``size``: the training size (H, W) or None."""

    model: object
    calibration: object
    stage: str = "ndt-931"
    size: tuple | None = None

    def linearize(self, encoded) -> np.ndarray:
        return linearize_frames(encoded, self.calibration)

    def predict(self, frames_linear, masks, batch: int = 4) -> np.ndarray:
        """(T, C, H, W, 3) OLAT sets of (T, H, W, 3) linear frames."""
        f = np.asarray(frames_linear, np.float32)
        check(f.ndim == 4 and f.shape[-1] == 3, "Relighter.predict()", "frames_linear", "of shape (T, H, W, 3)",
              f.shape)
        self._check_size(f.shape[1:3], "frames_linear")
        return predict_olat(self.model, f, masks, batch=batch)

    def _check_size(self, hw, param):
        cfg = self.model.config
        if self.size is not None:
            check(tuple(hw) == tuple(self.size), "vhr relight video", param,
                  f"frames of the network's size {tuple(self.size)}", tuple(hw))
        check(hw[0] % cfg.multiple == 0 and hw[1] % cfg.multiple == 0, "vhr relight video", param,
              f"frames of H, W divisible by {cfg.multiple}", tuple(hw))


def load_relighter(model_path, expect=None) -> Relighter:
    """Load ``final.pt`` (or a directory holding it) and its ``calibration.json``.

    ``expect``: a :class:`~vhr.relight.unet.UNetConfig`; a checkpoint of another
    architecture raises InputError.
    """
    p = Path(model_path)
    if p.is_dir():
        p = p / "final.pt"
    if not p.is_file():
        raise InputError(f"load_relighter(): 'model' must be a checkpoint file (final.pt) or a directory "
                         f"holding one, got {str(model_path)!r}")
    model = load_unet(p, config=expect)
    cj = p.parent / "calibration.json"
    if not cj.is_file():
        raise InputError(f"load_relighter(): 'model' needs calibration.json beside {p.name} "
                         f"(written by 'vhr relight train'), missing in {str(p.parent)!r}")
    d = read_json(cj, "load_relighter()")
    cal = Calibration.from_dict(d)
    check(len(cal.interview_weights) == model.config.out_conditions, "load_relighter()", "calibration.json",
          f"interview weights for {model.config.out_conditions} conditions", len(cal.interview_weights))
    size = tuple(d["size"]) if d.get("size") else None
    model.eval()
    return Relighter(model, cal, str(d.get("stage", "ndt-931")), size)


def predict_olat(model, frames_linear, masks, batch: int = 4) -> np.ndarray:
    """(T, C, H, W, 3) predicted OLAT sets of (T, H, W, 3) linear frames with (T, H, W) masks."""
    out = []
    model.eval()
    with torch.no_grad():
        for s in range(0, len(frames_linear), batch):
            x = torch.as_tensor(np.transpose(frames_linear[s:s + batch], (0, 3, 1, 2))).float()
            m = torch.as_tensor(np.asarray(masks[s:s + batch], np.float32))[:, None]
            out.append(model(x * m).numpy())
    return np.transpose(np.concatenate(out), (0, 1, 3, 4, 2))


def list_frames(frames_dir) -> list[Path]:
    d = Path(frames_dir)
    if not d.is_dir():
        raise InputError(f"vhr relight video: '--frames' must be a directory of frames, got {str(frames_dir)!r}")
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in FRAME_EXTS and not p.name.startswith("."))
    if not files:
        raise InputError(f"vhr relight video: '--frames' must hold {'/'.join(FRAME_EXTS)} images, none in {str(d)!r}")
    return files


def read_frames(files, relighter: Relighter) -> tuple[np.ndarray, np.ndarray]:
    """(T, H, W, 3) linear frames and (T, H, W, 3) display-encoded versions (for GrabCut)."""
    lin, enc = [], []
    shape = None
    for f in files:
        if f.suffix.lower() == ".exr":
            x = read_image(f)
            e = np.clip(x / max(float(np.percentile(x, 99.5)), 1e-12), 0, 1) ** (1 / 2.2)
        else:
            e = read_image(f, linear=False)
            x = relighter.linearize(e)
        if shape is None:
            shape = x.shape
        check(x.shape == shape, "vhr relight video", "--frames", f"frames of one size {shape[:2]}",
              f"{f.name}: {x.shape[:2]}")
        lin.append(x.astype(np.float32))
        enc.append(e.astype(np.float32))
    return np.stack(lin), np.stack(enc)


def hdri_condition_weights(stage: str, hdri, rotate_deg: float = 0.0) -> np.ndarray:
    """(C, 3) an HDRI's per-condition weights divided by the condition powers (eq. 5.3 weights)."""
    dome = load_stage(stage)
    small = _small_hdri(str(hdri)) if not isinstance(hdri, np.ndarray) else hdri
    return env_weights(dome, small, rotate_deg=rotate_deg) / np.asarray(dome.condition_power)[:, None]


@lru_cache(maxsize=8)
def _small_hdri(name: str, height: int = 128) -> np.ndarray:
    """The map area-downsampled to ``height`` rows (keeps its integral; the 41 conditions'
    regions are far larger than its cells)."""
    return downsample(name, height)


def relight_video(relighter: Relighter, frames_dir, hdri, out_dir, rotate_per_frame: float = 0.0,
                  batch: int = 4, show_progress: bool = True) -> list[Path]:
    """Relight every frame of ``frames_dir``; write ``relit_<t>.exr`` / ``.png`` to ``out_dir``.

    The HDRI's weights are scaled once (on the first frame: its relit foreground's 99.5th
    percentile maps to 0.7), so a rotating environment changes brightness naturally.
    """
    files = list_frames(frames_dir)
    check(batch >= 1, "vhr relight video", "--batch", ">= 1", batch)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    scale = None
    batches = [files[s:s + batch] for s in range(0, len(files), batch)]
    t = 0
    for fb in progress(batches, desc="relight video", total=len(batches), disable=not show_progress):
        lin, enc = read_frames(fb, relighter)
        relighter._check_size(lin.shape[1:3], "--frames")
        masks = np.stack([grabcut_mask(e) for e in enc]).astype(np.float32)
        olat = relighter.predict(lin, masks, batch=batch)
        for i in range(len(fb)):
            w = hdri_condition_weights(relighter.stage, hdri, rotate_per_frame * t)
            img = np.einsum("ck,chwk->hwk", w, olat[i], optimize=True) * masks[i][..., None]
            if scale is None:
                v = img[masks[i] > 0.5]
                scale = 0.7 / max(float(np.percentile(v, 99.5)) if v.size else float(img.max()), 1e-20)
            img = (img * scale).astype(np.float32)
            stem = f"relit_{t:04d}"
            written.append(write_exr(out / f"{stem}.exr", img))
            write_png(out / f"{stem}.png", img)
            t += 1
    return written
