"""Video files in and out of ``vhr relight video`` (seed 5.2.4) through PyAV (``vhr[video]``).

:func:`read_video` decodes the first video stream of a file (MP4, MOV, MKV, ...) frame by
frame to display-encoded RGB in [0, 1], the camcorder's encoded frames that the
calibration linearizes; :class:`VideoWriter` encodes 8-bit sRGB frames as H.264 (yuv420p,
``crf`` 18) into an MP4, atomically (the file appears only when it is complete). PyAV is
imported on first use; without it :func:`require_av` raises a one-line InputError naming
the extra.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from vhr.errors import InputError
from vhr.io.atomic import atomic_path

__all__ = ["VIDEO_EXTS", "VideoInfo", "require_av", "is_video_path", "probe_video", "read_video", "VideoWriter"]

VIDEO_EXTS = (".mp4", ".m4v", ".mov", ".mkv", ".avi", ".webm")
AV_HINT = "video files need PyAV: pip install 'vhr[video]'"


def require_av(where: str = "vhr relight video"):
    """Import and return ``av``; InputError naming the ``vhr[video]`` extra if it is missing."""
    try:
        import av
    except ImportError:
        raise InputError(f"{where}: {AV_HINT}") from None
    return av


def is_video_path(path) -> bool:
    """True for a path whose extension is one of :data:`VIDEO_EXTS`."""
    return Path(path).suffix.lower() in VIDEO_EXTS


@dataclass(frozen=True)
class VideoInfo:
    """A video file's first video stream: frame count (None when the container does not say), rate, size."""

    frames: int | None
    fps: float
    width: int
    height: int


@contextlib.contextmanager
def _open(path, where: str, param: str):
    av = require_av(where)
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{where}: '{param}' must be a directory of frames or a video file, "
                         f"got {str(path)!r} (no such file)")
    try:
        c = av.open(str(p))
    except (av.FFmpegError, OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{where}: '{param}' must be a video file ({'/'.join(VIDEO_EXTS)}), "
                         f"got {str(path)!r}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    try:
        if not c.streams.video:
            raise InputError(f"{where}: '{param}' must be a video file with a video stream, got {str(path)!r} "
                             f"(no video stream)")
        yield c, c.streams.video[0]
    finally:
        c.close()


def probe_video(path, where: str = "vhr relight video", param: str = "--frames") -> VideoInfo:
    """The :class:`VideoInfo` of a video file; InputError for a missing file or one that is not a video."""
    with _open(path, where, param) as (_, s):
        rate = s.average_rate or s.guessed_rate
        return VideoInfo(int(s.frames) or None, float(rate) if rate else 30.0, int(s.codec_context.width),
                         int(s.codec_context.height))


def read_video(path, where: str = "vhr relight video", param: str = "--frames") -> Iterator[np.ndarray]:
    """Yield the frames of a video file's first video stream, (H, W, 3) float32 RGB in [0, 1] (display-encoded)."""
    av = require_av(where)
    with _open(path, where, param) as (c, s):
        s.thread_type = "AUTO"
        try:
            for frame in c.decode(s):
                yield frame.to_ndarray(format="rgb24").astype(np.float32) / 255.0
        except av.FFmpegError as exc:
            raise InputError(f"{where}: '{param}' {str(path)!r} could not be decoded: {exc}") from None


class VideoWriter:
    """Write 8-bit RGB frames (H, W, 3) to an MP4 (H.264, yuv420p) at ``fps``; use as a context manager.

    The file is written beside ``path`` under a temporary name and renamed onto it on a
    clean exit. H and W must be even (yuv420p)."""

    def __init__(self, path, fps: float = 30.0, crf: int = 18, where: str = "vhr relight video"):
        self.av = require_av(where)
        self.path, self.fps, self.crf, self.where = Path(path), float(fps), int(crf), where
        if not self.fps > 0:
            raise InputError(f"{where}: '--fps' must be > 0, got {fps!r}")
        self.frames = 0
        self._ctx = self._container = self._stream = None

    def __enter__(self) -> VideoWriter:
        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        self._container = self.av.open(str(tmp), mode="w", format="mp4")
        return self

    def write(self, rgb8: np.ndarray) -> None:
        a = np.ascontiguousarray(rgb8)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise InputError(f"VideoWriter.write(): 'rgb8' must be (H, W, 3) uint8, got {a.dtype} {a.shape}")
        if self._stream is None:
            h, w = a.shape[:2]
            if h % 2 or w % 2:
                raise InputError(f"{self.where}: MP4 output needs frames of even height and width, got {h}x{w}")
            codec = "libx264" if "libx264" in self.av.codecs_available else "mpeg4"
            self._stream = self._container.add_stream(codec, rate=Fraction(self.fps).limit_denominator(1001))
            self._stream.width, self._stream.height, self._stream.pix_fmt = w, h, "yuv420p"
            if codec == "libx264":
                self._stream.options = {"crf": str(self.crf)}
            self._size = (h, w)
        elif a.shape[:2] != self._size:
            raise InputError(f"{self.where}: MP4 output frames must all be {self._size}, got {a.shape[:2]}")
        for packet in self._stream.encode(self.av.VideoFrame.from_ndarray(a, format="rgb24")):
            self._container.mux(packet)
        self.frames += 1

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None and self._stream is not None:
                for packet in self._stream.encode():
                    self._container.mux(packet)
        finally:
            self._container.close()
        if exc_type is None and self._stream is None:
            exc_type, exc = InputError, InputError(f"{self.where}: no frames to write to {str(self.path)!r}")
            self._ctx.__exit__(exc_type, exc, None)
            raise exc
        return bool(self._ctx.__exit__(exc_type, exc, tb))
