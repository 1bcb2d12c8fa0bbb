"""Performance folders: a sequence of captured frames with exact ground truth (issue 16).

A performance folder holds one capture folder per frame (the format of
:mod:`vhr.recon.captures`) under one manifest::

    DIR/
      performance.json   format "vhr-performance": subject seed, sequence name and settings,
                         rig, width, views, spp, light, texture_res, template seed, and per
                         frame: its folder, time, ground-truth rigid pose (rotation (3, 3),
                         translation_m (3,), angles_deg yaw/pitch/roll), expression weights,
                         gaze (2, 2) yaw/pitch degrees per eye (head frame), eye_pivots (2, 3)
                         and eye_radii (2,) metres (posed, world frame)
      template/          a template folder (captures of the template subject + template.npz):
                         ``vhr recon frame --template DIR/template`` works on it
      frames/0000/ ...   capture folders: images/, calibration.yaml, capture.json,
                         ground_truth.npz (vertices (V, 3), eye_pivots (2, 3)), landmarks.json
                         (ground-truth landmarks projected with 1 px noise at 512 px, the
                         fallback for dlib as in ``vhr recon evaluate``), .vhr-done

- :func:`write_performance` simulates one: the frames of
  :func:`vhr.subject.sequence.make_named_sequence` (subject ``seed``, a named sequence),
  each frame's posed subject rendered by :func:`vhr.recon.captures.write_captures`
  (default: the ``mvs-12`` rig, the capture sphere's flat blue light in its uniform limit,
  as ``vhr recon evaluate`` renders). The template is the base identity (``template_seed``
  0, neutral; the generic template of ``vhr recon evaluate`` -- the seed's phase 3 builds
  the personalized template from the frames). It resumes: the manifest is written first,
  every frame folder is written under a temporary name and renamed when complete, finished
  frames (and the template) are skipped on a rerun, and a rerun with other settings is
  refused. Frames render through :func:`vhr.recon.frames_parallel.map_frames`
  (``cluster``: "none", "local" or a Ray address).
- :func:`read_performance` reads one back as a :class:`Performance` with one-line
  :class:`~vhr.errors.InputError` for a missing or invalid performance.json, fewer than two
  frames, missing frame folders, frames of different rigs (camera count, names, image
  sizes, calibration: the error names the frame) and a missing template.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_dir, atomic_path, read_json

FORMAT = "vhr-performance"
MANIFEST = "performance.json"
TEMPLATE_DIR = "template"
FRAMES_DIR = "frames"
#: the settings a rerun must repeat to resume (anything else: another performance)
_SETTINGS = ("subject", "sequence", "n_frames", "rig", "width", "views", "spp", "light", "stage", "texture_res",
             "template_seed", "landmarks", "crop", "render_seed")


def _key(index: int) -> str:
    return f"{int(index):04d}"


@dataclass(frozen=True, eq=False)
class Performance:
    """A performance folder read back (:func:`read_performance`).

    path: the folder; manifest: performance.json; frame_dirs: T capture folders in order;
    keys: their names ("0000", ...); cameras: the rig (frame 0's calibration, the same for
    every frame); template_dir: the template folder (None if absent).
    Ground truth (None for a performance without it, e.g. a real capture): times (T,) s;
    rotations (T, 3, 3) and translations (T, 3) m, the rigid head pose x' = R x + t about
    the neutral eye midpoint; angles_deg (T, 3) yaw/pitch/roll; gaze_deg (T, 2, 2) yaw/pitch
    per eye (head frame); eye_pivots (T, 2, 3) m and eye_radii (T, 2) m (posed, world);
    expressions: T dicts {name: weight}. Vertices: :meth:`ground_truth_vertices`.
    """

    path: Path
    manifest: dict
    frame_dirs: list
    keys: list
    cameras: list
    template_dir: Path | None
    times: np.ndarray | None
    rotations: np.ndarray | None
    translations: np.ndarray | None
    angles_deg: np.ndarray | None
    gaze_deg: np.ndarray | None
    eye_pivots: np.ndarray | None
    eye_radii: np.ndarray | None
    expressions: list | None

    @property
    def n_frames(self) -> int:
        return len(self.frame_dirs)

    @property
    def seed(self) -> int | None:
        return self.manifest.get("subject", {}).get("seed")

    def captures(self, i: int):
        """:class:`vhr.recon.captures.Captures` of frame ``i``."""
        from vhr.recon.captures import read_captures

        return read_captures(self.frame_dirs[i])

    def template(self):
        """:class:`vhr.recon.captures.Template` of the template folder."""
        from vhr.recon.captures import read_template

        check(self.template_dir is not None, "Performance.template()", "template",
              f"a template folder in {os.fspath(self.path)}", None)
        return read_template(self.template_dir)

    def ground_truth_vertices(self, i: int | None = None) -> np.ndarray:
        """(V, 3) ground-truth vertices (m) of frame ``i``, or (T, V, 3) of all frames."""
        def one(d):
            p = Path(d) / "ground_truth.npz"
            check(p.is_file(), "Performance.ground_truth_vertices()", "frame", "a frame with ground_truth.npz",
                  os.fspath(d))
            with np.load(p) as z:
                return np.asarray(z["vertices"], np.float64)

        if i is not None:
            return one(self.frame_dirs[i])
        return np.stack([one(d) for d in self.frame_dirs])


@dataclass(frozen=True)
class RenderFrame:
    """The per-frame job of :func:`write_performance` (picklable, for Ray workers): render
    frame ``index`` of the sequence into ``folder/frames/<index:04d>`` atomically."""

    folder: str
    seed: int
    sequence: object           # a name of SEQUENCES or SequenceSettings
    n_frames: int
    rig: str
    width: int
    views: tuple | None
    spp: int
    light: str
    stage: str
    texture_res: int
    landmarks: bool
    crop: object
    render_seed: int

    def __call__(self, index: int) -> dict:
        from vhr.recon.captures import select_cameras, write_captures
        from vhr.stage.presets import load_rig
        from vhr.subject.sequence import make_named_sequence

        t0 = time.perf_counter()
        fr = make_named_sequence(self.seed, self.sequence, self.n_frames)[int(index)]
        subj = fr.subject(self.seed, self.texture_res)
        lm = None
        if self.landmarks:
            from vhr.recon.evaluate import oracle_landmarks

            cams = select_cameras(load_rig(self.rig, width=self.width), self.views)
            lm = oracle_landmarks(subj.vertices, cams, np.random.default_rng([self.seed, int(index), self.width]))
        with atomic_dir(Path(self.folder) / FRAMES_DIR / _key(index)) as tmp:
            write_captures(tmp, subj, rig=self.rig, width=self.width, views=self.views, stage=self.stage,
                           spp=self.spp, seed=self.render_seed + 97 * int(index), landmarks2d=lm, light=self.light,
                           show_progress=False, crop=self.crop)
        return {"index": int(index), "seconds": time.perf_counter() - t0}


def _json(x):
    return json.loads(json.dumps(x))


def write_performance(folder: str | os.PathLike, seed: int, sequence="default", frames: int = 40, *,
                      width: int = 512, views: Sequence[int] | None = None, spp: int = 64, light: str = "uniform",
                      rig: str = "mvs-12", stage: str = "capture-sphere", texture_res: int = 1024,
                      template_seed: int = 0, landmarks: bool = True, crop=None, render_seed: int = 1000,
                      cluster: str = "none", workers: int | None = None, retries: int = 2,
                      show_progress: bool = True) -> Performance:
    """Simulate (or finish) the performance folder ``folder`` (module docstring).

    seed: the subject's identity; sequence: a name in :data:`vhr.subject.sequence.SEQUENCES`
    (or settings); frames: >= 2; width/views/spp/light/rig/stage/crop: as
    :func:`vhr.recon.captures.write_captures` (views: indices into the rig); texture_res:
    the subject's face map; template_seed: the template's identity (neutral);
    landmarks: write landmarks.json (ground truth + 1 px noise); cluster/workers/retries:
    :func:`vhr.recon.frames_parallel.map_frames`. Returns :func:`read_performance`.
    """
    from vhr.recon.captures import LIGHTS, select_cameras, write_captures
    from vhr.recon.frames_parallel import map_frames
    from vhr.stage.presets import load_rig
    from vhr.subject.sequence import make_named_sequence, sequence_settings
    from vhr.subject.subject import make

    where = "write_performance()"
    check(isinstance(seed, (int, np.integer)) and seed >= 0, where, "seed", "an int >= 0", seed)
    check(isinstance(frames, (int, np.integer)) and frames >= 2, where, "frames",
          "an int >= 2 (a performance is a sequence)", frames)
    check(isinstance(width, (int, np.integer)) and width >= 16, where, "width", "an int >= 16", width)
    check(isinstance(spp, (int, np.integer)) and spp >= 1, where, "spp", "an int >= 1", spp)
    check(light in LIGHTS, where, "light", f"one of {LIGHTS}", light)
    check(isinstance(template_seed, (int, np.integer)) and template_seed >= 0, where, "template_seed",
          "an int >= 0", template_seed)
    cfg = sequence_settings(sequence, where)
    name = sequence if isinstance(sequence, str) else "custom"
    views_t = None if views is None else tuple(int(v) for v in views)
    select_cameras(load_rig(rig, width=int(width)), views_t)    # bad views fail before anything is written
    d = Path(folder)
    seq = make_named_sequence(int(seed), cfg, int(frames))
    settings = _json({"subject": {"seed": int(seed)}, "sequence": {"name": name, "settings": cfg.to_dict()},
                      "n_frames": int(frames), "rig": rig, "width": int(width),
                      "views": None if views_t is None else list(views_t), "spp": int(spp), "light": light,
                      "stage": stage, "texture_res": int(texture_res), "template_seed": int(template_seed),
                      "landmarks": bool(landmarks), "crop": crop, "render_seed": int(render_seed)})
    mpath = d / MANIFEST
    if mpath.is_file():
        old = read_json(mpath, where)
        diff = [k for k in _SETTINGS if old.get(k) != settings.get(k)]
        if old.get("format") != FORMAT or diff:
            got = ", ".join(f"{k} {old.get(k)!r} (now {settings.get(k)!r})" for k in diff[:3]) or "another format"
            raise InputError(f"{where}: {os.fspath(d)} holds another performance ({got}); resume it with its own "
                             "settings, or write to another folder")
    else:
        check(not d.exists() or not any(d.iterdir()), where, "folder",
              "a new or empty folder, or a performance folder to resume", os.fspath(d))
        per_frame = []
        for fr in seq:
            _, piv, radii = fr.geometry(int(seed))
            e = fr.to_dict()
            e.update(key=_key(fr.index), folder=f"{FRAMES_DIR}/{_key(fr.index)}", eye_pivots=piv.tolist(),
                     eye_radii=radii.tolist())
            per_frame.append(e)
        manifest = {"format": FORMAT, "version": 1, **settings, "template": TEMPLATE_DIR,
                    "duration_s": float(cfg.duration_s),
                    "fps": float((int(frames) - 1) / cfg.duration_s),
                    "units": {"geometry": "m", "angles": "deg", "time": "s"},
                    "description": cfg.description, "frames": per_frame}
        d.mkdir(parents=True, exist_ok=True)
        with atomic_path(mpath) as tmp:
            tmp.write_text(json.dumps(manifest, indent=1))
    tdir = d / TEMPLATE_DIR
    if not (tdir / "template.npz").is_file():
        with atomic_dir(tdir) as tmp:
            write_captures(tmp, make(int(template_seed), "neutral", int(texture_res)), rig=rig, width=int(width),
                           views=views_t, stage=stage, spp=int(spp), seed=100, template=True, light=light,
                           show_progress=show_progress, crop=crop)
    job = RenderFrame(os.fspath(d.resolve()), int(seed), sequence if isinstance(sequence, str) else cfg,
                      int(frames), rig, int(width), views_t, int(spp), light, stage, int(texture_res),
                      bool(landmarks), crop, int(render_seed))
    map_frames(job, range(int(frames)), out_dir=d / FRAMES_DIR, cluster=cluster, workers=workers, retries=retries,
               desc="render frames", show_progress=show_progress)
    return read_performance(d)


def _frame_rig(d: Path, key: str, where: str):
    from vhr.recon.captures import IMAGE_EXTS, _calibration_path
    from vhr.stage.calibration import read_rig

    try:
        cams = read_rig(_calibration_path(d))
    except InputError as exc:
        raise InputError(f"{where}: frame {key!r}: {exc}") from None
    img = d / "images"
    n_img = len([p for p in img.iterdir() if p.suffix.lower() in IMAGE_EXTS]) if img.is_dir() else 0
    if n_img != len(cams):
        raise InputError(f"{where}: frame {key!r} ({os.fspath(d)}) has {n_img} images for {len(cams)} cameras")
    return cams


def _same_rig(cams, ref, key: str, key0: str, where: str) -> None:
    tail = "every frame of a performance must come from one rig"
    if len(cams) != len(ref):
        raise InputError(f"{where}: frame {key!r} has {len(cams)} cameras but frame {key0!r} has {len(ref)}; {tail}")
    for c, r in zip(cams, ref):
        if c.name != r.name:
            raise InputError(f"{where}: frame {key!r} has camera {c.name!r} where frame {key0!r} has {r.name!r}; "
                             f"{tail}")
        if (c.width, c.height) != (r.width, r.height):
            raise InputError(f"{where}: camera {c.name!r} of frame {key!r} is {c.width}x{c.height} but "
                             f"{r.width}x{r.height} in frame {key0!r}; {tail}")
        if not (np.allclose(c.K, r.K, atol=1e-6) and np.allclose(c.R, r.R, atol=1e-9)
                and np.allclose(c.t, r.t, atol=1e-9)):
            raise InputError(f"{where}: camera {c.name!r} of frame {key!r} has another calibration than in "
                             f"frame {key0!r}; {tail}")


def read_performance(folder: str | os.PathLike, *, need_template: bool = True) -> Performance:
    """Read and check a performance folder (module docstring); errors are one-line
    InputErrors. need_template: require ``template/template.npz`` (False when the template
    comes from elsewhere, e.g. ``--template DIR``)."""
    where = "read_performance()"
    d = Path(folder)
    check(d.is_dir(), where, "performance", "an existing folder", os.fspath(d))
    mpath = d / MANIFEST
    check(mpath.is_file(), where, "performance", f"a folder with {MANIFEST} (made by vhr recon capture-sequence)",
          os.fspath(d))
    m = read_json(mpath, where)
    check(isinstance(m, dict) and m.get("format") == FORMAT, where, MANIFEST, f"a {FORMAT!r} manifest",
          m.get("format") if isinstance(m, dict) else type(m).__name__)
    entries = m.get("frames")
    check(isinstance(entries, list) and all(isinstance(e, dict) for e in entries), where, "frames",
          f"a list of frame entries in {MANIFEST}", type(entries).__name__)
    if len(entries) < 2:
        raise InputError(f"{where}: a performance needs at least 2 frames, {os.fspath(d)} has {len(entries)}; "
                         "capture more with --frames")
    keys, dirs = [], []
    for i, e in enumerate(entries):
        key = str(e.get("key", _key(e.get("index", i))))
        fd = d / str(e.get("folder", f"{FRAMES_DIR}/{key}"))
        if not fd.is_dir():
            raise InputError(f"{where}: frame {key!r} is missing ({os.fspath(fd)}): an unfinished capture? rerun "
                             "the same vhr recon capture-sequence command to resume it")
        keys.append(key)
        dirs.append(fd)
    ref = _frame_rig(dirs[0], keys[0], where)
    for key, fd in zip(keys[1:], dirs[1:]):
        _same_rig(_frame_rig(fd, key, where), ref, key, keys[0], where)
    tdir = d / str(m.get("template", TEMPLATE_DIR))
    has_template = (tdir / "template.npz").is_file()
    if need_template and not has_template:
        raise InputError(f"{where}: the template {os.fspath(tdir / 'template.npz')} is missing; rerun the same vhr "
                         "recon capture-sequence command to finish the performance, or pass a template folder")

    def arr(name, shape):
        if not all(name in e for e in entries):
            return None
        a = np.asarray([e[name] for e in entries], np.float64)
        check(a.shape == (len(entries), *shape), where, f"frames[].{name}", f"shape {shape} per frame", a.shape)
        return a

    expr = [dict(e["expression"]) for e in entries] if all("expression" in e for e in entries) else None
    return Performance(d, m, dirs, keys, ref, tdir if has_template else None, arr("time", ()), arr("rotation", (3, 3)),
                       arr("translation_m", (3,)), arr("angles_deg", (3,)), arr("gaze_yaw_pitch_deg", (2, 2)),
                       arr("eye_pivots", (2, 3)), arr("eye_radii", (2,)), expr)
