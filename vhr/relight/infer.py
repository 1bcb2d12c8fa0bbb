"""Relighting a video with a trained network (``vhr relight video``, seed 5.2.4).

A model directory holds ``final.pt`` (:func:`vhr.relight.unet.save_unet`) and
``calibration.json`` (the camera linearization and the interview lighting of
:class:`vhr.relight.calibration.Calibration`, plus the stage name), as written by
``vhr relight train`` / ``evaluate``. Frames: a directory of camcorder images
(PNG/JPEG, encoded; linearized with the calibration) or linear EXRs, or a video file
(MP4 and the other containers of :mod:`vhr.relight.video_io`, decoded through PyAV,
``vhr[video]``; its frames are encoded like the PNGs), all S x S with S the network's
training size (or any size divisible by ``2^(depth-1)``). Every frame is masked with
GrabCut and relit with an HDRI (optionally rotating by ``rotate_per_frame`` degrees per
frame) batch by batch: the network's predicted OLAT set weighted by the HDRI's condition
weights (:meth:`Relighter.relit_frames`, the set itself is not formed); the output is a
directory of EXR/PNG frames or an MP4.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import read_json
from vhr.io.images import read_image, to_srgb8, write_exr, write_png
from vhr.progress import progress
from vhr.relight import require_torch
from vhr.relight.calibration import Calibration, linearize_frames
from vhr.relight.masks import grabcut_mask
from vhr.render.envmap import downsample, env_weights
from vhr.stage.presets import load_stage

torch = require_torch()

from vhr.relight.unet import inference_copy, load_unet  # noqa: E402

__all__ = ["Relighter", "load_relighter", "predict_olat", "read_frames", "list_frames", "relight_video",
           "hdri_condition_weights", "FRAME_EXTS", "FrameSource", "frame_source", "RelitVideo", "OnnxRelit",
           "require_onnxruntime", "BACKENDS"]

FRAME_EXTS = (".png", ".jpg", ".jpeg", ".exr")


@dataclass(eq=False)
class Relighter:
    """A trained network with its calibration; ``size``: the training size (H, W) or None."""

    model: object
    calibration: object
    stage: str = "ndt-931"
    size: tuple | None = None
    _fast: object = field(default=None, repr=False, compare=False)
    _onnx: dict | None = field(default=None, repr=False, compare=False)

    def linearize(self, encoded) -> np.ndarray:
        return linearize_frames(encoded, self.calibration)

    def predict(self, frames_linear, masks, batch: int = 4) -> np.ndarray:
        """(T, C, H, W, 3) OLAT sets of (T, H, W, 3) linear frames."""
        f = np.asarray(frames_linear, np.float32)
        check(f.ndim == 4 and f.shape[-1] == 3, "Relighter.predict()", "frames_linear", "of shape (T, H, W, 3)",
              f.shape)
        self._check_size(f.shape[1:3], "frames_linear")
        return predict_olat(self.model, f, masks, batch=batch)

    def relit_frames(self, frames_linear, masks, weights, bf16: bool = False, backend: str = "torch") -> np.ndarray:
        """(T, H, W, 3) frames relit by the network (eq. 5.3 of the predicted OLAT sets, seed 5.2.4).

        frames_linear (T, H, W, 3) and masks (T, H, W) as in :meth:`predict`; weights
        (C, 3) or (T, C, 3) per frame. Runs :meth:`UNet.relit` on an inference copy of the
        network (:func:`~vhr.relight.unet.inference_copy`, made once) with channels-last
        input under ``torch.inference_mode``; the OLAT sets are never formed. ``bf16``:
        under ``torch.autocast`` in bfloat16 (faster where the CPU has bfloat16 matrix
        units; the result differs from float32 by bfloat16's rounding). ``backend``:
        ``"torch"``, or ``"onnx"``: the same computation exported to ONNX once per frame
        size and run in ONNX Runtime (``vhr[onnx]``; float32 only) with torch's thread count."""
        f = np.asarray(frames_linear, np.float32)
        check(f.ndim == 4 and f.shape[-1] == 3, "Relighter.relit_frames()", "frames_linear",
              "of shape (T, H, W, 3)", f.shape)
        check(backend in BACKENDS, "Relighter.relit_frames()", "backend", f"one of {BACKENDS}", backend)
        check(not (bf16 and backend == "onnx"), "vhr relight video", "--bf16", "used with the torch backend only",
              backend)
        self._check_size(f.shape[1:3], "frames_linear")
        if self._fast is None:
            self._fast = inference_copy(self.model)
        m = torch.as_tensor(np.asarray(masks, np.float32))[:, None]
        x = torch.as_tensor(f).permute(0, 3, 1, 2) * m          # channels-last memory, NCHW shape
        w = torch.as_tensor(np.asarray(weights, np.float32))
        w = w.expand(len(f), *w.shape[-2:])
        if backend == "onnx":
            if self._onnx is None:
                self._onnx = {}
            key = tuple(f.shape[1:3])
            if key not in self._onnx:
                self._onnx[key] = OnnxRelit(self._fast, x[:1], w[:1])
            return np.ascontiguousarray(np.transpose(self._onnx[key](x.numpy(), w.numpy()), (0, 2, 3, 1)))
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bool(bf16)):
            out = self._fast.relit(x.contiguous(memory_format=torch.channels_last), w)
        return np.ascontiguousarray(out.float().permute(0, 2, 3, 1).numpy())

    def _check_size(self, hw, param):
        cfg = self.model.config
        if self.size is not None:
            check(tuple(hw) == tuple(self.size), "vhr relight video", param,
                  f"frames of the network's size {tuple(self.size)}", tuple(hw))
        check(hw[0] % cfg.multiple == 0 and hw[1] % cfg.multiple == 0, "vhr relight video", param,
              f"frames of H, W divisible by {cfg.multiple}", tuple(hw))


BACKENDS = ("torch", "onnx")
ONNX_HINT = "the onnx backend needs ONNX Runtime and onnx: pip install 'vhr[onnx]'"


def require_onnxruntime(where: str = "vhr relight video"):
    """Import and return ``onnxruntime`` (and check ``onnx``, which the export needs); InputError naming
    the ``vhr[onnx]`` extra if either is missing."""
    try:
        import onnx  # noqa: F401
        import onnxruntime
    except ImportError:
        raise InputError(f"{where}: {ONNX_HINT}") from None
    return onnxruntime


class OnnxRelit:
    """:meth:`UNet.relit` of a network exported to ONNX (inputs x (B, 3, H, W) and weights (B, C, 3),
    B dynamic, H and W those of the example) and run by ONNX Runtime's CPU provider with
    ``torch.get_num_threads()`` threads (seed 5.2.4)."""

    def __init__(self, model, x_example, w_example):
        import io
        import warnings

        ort = require_onnxruntime()

        class _Relit(torch.nn.Module):
            def __init__(self, m):
                super().__init__()
                self.m = m

            def forward(self, x, w):
                return self.m.relit(x, w)

        buf = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(_Relit(model), (x_example.contiguous(), w_example), buf, input_names=["x", "w"],
                              output_names=["relit"], dynamo=False, opset_version=17,
                              dynamic_axes={"x": {0: "b"}, "w": {0: "b"}, "relit": {0: "b"}})
        so = ort.SessionOptions()
        so.intra_op_num_threads = torch.get_num_threads()
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        self.session = ort.InferenceSession(buf.getvalue(), so, providers=["CPUExecutionProvider"])

    def __call__(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(B, 3, H, W) float32 relit frames of (B, 3, H, W) frames and (B, C, 3) weights."""
        return self.session.run(None, {"x": np.ascontiguousarray(x, np.float32),
                                       "w": np.ascontiguousarray(w, np.float32)})[0]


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


def _encoded_to_pair(e: np.ndarray, relighter: Relighter) -> tuple[np.ndarray, np.ndarray]:
    return relighter.linearize(e).astype(np.float32), e.astype(np.float32)


def read_frames(files, relighter: Relighter) -> tuple[np.ndarray, np.ndarray]:
    """(T, H, W, 3) linear frames and (T, H, W, 3) display-encoded versions (for GrabCut)."""
    lin, enc = [], []
    shape = None
    for f in files:
        if f.suffix.lower() == ".exr":
            x = read_image(f).astype(np.float32)
            e = (np.clip(x / max(float(np.percentile(x, 99.5)), 1e-12), 0, 1) ** (1 / 2.2)).astype(np.float32)
        else:
            x, e = _encoded_to_pair(read_image(f, linear=False), relighter)
        if shape is None:
            shape = x.shape
        check(x.shape == shape, "vhr relight video", "--frames", f"frames of one size {shape[:2]}",
              f"{f.name}: {x.shape[:2]}")
        lin.append(x)
        enc.append(e)
    return np.stack(lin), np.stack(enc)


@dataclass(frozen=True)
class FrameSource:
    """The frames of ``vhr relight video``: a frame directory or a video file (``vhr[video]``).

    frames: the count (None when a video container does not say); fps: the video's rate
    (None for a directory)."""

    path: Path
    video: bool
    frames: int | None
    fps: float | None

    def batches(self, relighter: Relighter, batch: int):
        """Yield (linear, encoded) (T, H, W, 3) float32 batches of at most ``batch`` frames, in order."""
        if not self.video:
            files = list_frames(self.path)
            for s in range(0, len(files), batch):
                yield read_frames(files[s:s + batch], relighter)
            return
        from vhr.relight.video_io import read_video

        lin, enc = [], []
        for e in read_video(self.path):
            if enc:
                check(e.shape == enc[0].shape, "vhr relight video", "--frames", f"frames of one size {enc[0].shape[:2]}",
                      e.shape[:2])
            x, e = _encoded_to_pair(e, relighter)
            lin.append(x)
            enc.append(e)
            if len(enc) == batch:
                yield np.stack(lin), np.stack(enc)
                lin, enc = [], []
        if enc:
            yield np.stack(lin), np.stack(enc)


def frame_source(frames) -> FrameSource:
    """A :class:`FrameSource` of a directory of frames or a video file; InputError for anything else."""
    p = Path(frames)
    if p.is_dir():
        return FrameSource(p, False, len(list_frames(p)), None)
    from vhr.relight.video_io import VIDEO_EXTS, is_video_path, probe_video

    if not p.exists():
        raise InputError(f"vhr relight video: '--frames' must be a directory of frames or a video file "
                         f"({'/'.join(VIDEO_EXTS)}), got {str(frames)!r} (no such file or directory)")
    if not is_video_path(p) and p.suffix.lower() in FRAME_EXTS:
        raise InputError(f"vhr relight video: '--frames' must be a directory of frames or a video file, "
                         f"got the image {str(frames)!r} (put it in a directory)")
    info = probe_video(p)
    return FrameSource(p, True, info.frames, info.fps)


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


@dataclass(frozen=True)
class RelitVideo:
    """What :func:`relight_video` wrote: the frame count and the files (EXRs, or the one MP4)."""

    frames: int
    files: tuple


def relight_video(relighter: Relighter, frames, hdri, out, rotate_per_frame: float = 0.0,
                  batch: int = 4, show_progress: bool = True, fps: float | None = None,
                  bf16: bool = False, backend: str = "torch", mask_size: int | None = 256) -> RelitVideo:
    """Relight every frame of ``frames`` (a directory of frames or a video file) with ``hdri``.

    ``out`` ending in ``.mp4``: one H.264 MP4 (:class:`vhr.relight.video_io.VideoWriter`) at
    ``fps`` (default: the input video's rate, else 30); otherwise a directory of
    ``relit_<t>.exr`` / ``.png``. The HDRI's weights are scaled once (on the first frame:
    its relit foreground's 99.5th percentile maps to 0.7), so a rotating environment
    changes brightness naturally. ``bf16``, ``backend``: see :meth:`Relighter.relit_frames`.
    ``mask_size``: GrabCut runs on frames shrunk to this longer side
    (:func:`~vhr.relight.masks.grabcut_mask`'s ``max_size``; None: full resolution).
    """
    check(batch >= 1, "vhr relight video", "--batch", ">= 1", batch)
    check(mask_size is None or int(mask_size) >= 16, "vhr relight video", "--mask-size",
          "0 (full resolution) or an int >= 16", mask_size)
    check(backend in BACKENDS, "vhr relight video", "--backend", f"one of {BACKENDS}", backend)
    if backend == "onnx":
        require_onnxruntime()
    src = frame_source(frames)
    to_mp4 = str(out).lower().endswith(".mp4")
    writer = None
    if to_mp4:
        from vhr.relight.video_io import VideoWriter

        writer = VideoWriter(out, fps=fps or src.fps or 30.0)
    else:
        Path(out).mkdir(parents=True, exist_ok=True)
    written = []
    scale = None
    t = 0

    @lru_cache(maxsize=64)     # once per angle: a fixed HDRI costs one computation per video
    def weights_at(deg: float) -> np.ndarray:
        return hdri_condition_weights(relighter.stage, hdri, deg)

    with progress(total=src.frames, desc="relight video", unit="frame", disable=not show_progress) as bar, \
            (writer if writer is not None else contextlib.nullcontext()):
        for lin, enc in src.batches(relighter, batch):
            relighter._check_size(lin.shape[1:3], "--frames")
            masks = np.stack([grabcut_mask(e, max_size=mask_size) for e in enc]).astype(np.float32)
            ws = np.stack([weights_at(rotate_per_frame * (t + i)) for i in range(len(lin))]).astype(np.float32)
            relit = relighter.relit_frames(lin, masks, ws, bf16=bf16, backend=backend)
            for i in range(len(lin)):
                img = relit[i] * masks[i][..., None]
                if scale is None:
                    v = img[masks[i] > 0.5]
                    scale = 0.7 / max(float(np.percentile(v, 99.5)) if v.size else float(img.max()), 1e-20)
                img = (img * scale).astype(np.float32)
                if writer is not None:
                    writer.write(to_srgb8(img))
                else:
                    stem = Path(out) / f"relit_{t:04d}"
                    written.append(write_exr(stem.with_suffix(".exr"), img))
                    write_png(stem.with_suffix(".png"), img)
                t += 1
                bar.update(1)
    return RelitVideo(t, (Path(out),) if to_mp4 else tuple(written))
