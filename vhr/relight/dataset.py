"""The simulated capture of chapter 5 as the method sees it, and reading it from disk (5.2.1).

:func:`vhr.relight.capture.build_dataset` writes one directory per configuration (named
by a hash of the config, written atomically; the manifest is written last, so a
directory with ``manifest.json`` is complete)::

    <root>/<key>/manifest.json     config, shapes, probe, scales, GrabCut IoU, hidden camera
                 exemplars.npz     olat (E,C,H,W,3) f16, interview (E,H,W,3) u8 codes,
                                   interview_linear (E,H,W,3) f32 (noise-free, normalized),
                                   alpha, grabcut (E,H,W), normals (E,H,W,3), poses
                 video.npz         frames (T,H,W,3) u8 codes, alpha, grabcut, normals,
                                   linear (T,H,W,3) f32 (noise-free, normalized; evaluation)
                 probe.npz         latlong (h,2h,3) f32 the light probe's map
                 heldout/frame_<t>.npz   olat (C,H,W,3) f16 of video frame t (evaluation only)

:func:`load_dataset` reads what the method may use (:class:`RelightDataset`); the
held-out OLAT sets of the video frames are read only by :func:`load_heldout`.
Units are those of :mod:`vhr.relight.capture` ("normalized").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import read_json

__all__ = ["RelightDataset", "load_dataset", "load_heldout", "check_olat", "DATA_FORMAT", "N_CONDITIONS"]

DATA_FORMAT = 1
N_CONDITIONS = 41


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
