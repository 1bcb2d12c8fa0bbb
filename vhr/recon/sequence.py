"""Whole performances: seed ch. 3 phases 2-5 over a sequence, frame-parallel and resumable.

:func:`run_sequence` reconstructs a performance folder (:mod:`vhr.recon.performance`):

* **phase 2** (3.3.1-3.3.2, 3.4): every frame from the shared template
  (:func:`vhr.recon.pipeline.reconstruct`), one job per frame;
* **phase 3** (3.3.3, 3.5.1-3.5.3): rotation alignment, translation alignment with one
  pair of eye pivots for the sequence, weighted PCA keeping 95 % of the variance, and the
  personalized template frame, the frame closest to the PCA mean
  (:func:`vhr.recon.sequence_pose.phase3`), with phase 5's pose weights and rigid cut
  (:class:`SequenceConfig`: the seed registers on all skin without a cut in both phases;
  vhr's defaults do neither in either: the seed's registration left phase 3's rotations
  2.3 deg off on the default evaluation, mostly for want of the cut, and the personalized
  template's head frame is phase 5's);
* **phase 4** (3.3.4): the shared template warped once more onto the personalized
  template frame, starting from that frame's denoised estimate; the result, with that
  frame's photographs, is the personalized template, warped onto every other frame from
  its denoised estimate (``reconstruct(..., init=)``);
* **phase 5** (3.3.5): final rigid registration and PCA at 99 %, gaze smoothed by a
  Gaussian in time (:func:`vhr.recon.sequence_pose.phase5`); the eyes of the final meshes
  are turned to the smoothed gaze.

Phases 2 and 4 run through :func:`vhr.recon.frames_parallel.map_frames` (``cluster``:
"none", "local" Ray, or a Ray address); each frame's result is kept on disk under
``out/phase2/<key>`` and ``out/phase4/<key>``, so a killed run resumes. Phases 3 and 5 are
a few seconds for the whole sequence and are recomputed on every run; phase 4's frames
(and the personalized template) are kept with the digest of the estimates and template
they were warped from, and redone when phase 3 gives others (another setting, a changed
phase 2).

The sequential-tracking baseline (:func:`track_sequence`, ``tracking=True``) initializes
each frame from the previous frame's result and warps it with the flows between the two
neighbouring frames (the previous frame's photographs and mesh as the template): the
approach whose drift the seed's phases avoid. It runs in order, one frame after another
(``out/tracking/<key>``, resumable too).

Outputs (``out/``): ``sequence.npz`` (final vertices (T, V, 3) m, rotations (T, 3, 3),
translations (T, 3) m, eye pivots (T, 2, 3) m, gaze directions (T, 2, 3) head frame, the
phase 2-4 meshes, the personalized template index), ``meshes/<key>.obj`` (template
topology), ``poses.json`` and ``timings.json``.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhr.errors import check
from vhr.io.atomic import atomic_dir, atomic_path
from vhr.recon.pipeline import PipelineConfig

log = logging.getLogger(__name__)

PHASE2, PHASE4, TRACKING = "phase2", "phase4", "tracking"
PERSONAL = "personal-template"
GAZE_SOURCES = (PHASE4, PHASE2)
POSE_MIN_VIEWS = (0, 2, 3, 4, 5, 6, 8, 10, 12)   # pose-weight options; a rig keeps those of pose_view_options
MIN_POSE_VERTICES = 200   # a pose-weight option must keep at least this many skin vertices
AUTO = "auto"
RIGID_CUT_M = 0.002       # phase 5's default Tukey cut (m): both evaluate-sequence configurations chose it


@dataclass(frozen=True)
class SequenceConfig:
    """Settings of :func:`run_sequence`.

    frame: the per-frame warping of phases 2 and 4 (and of the tracking baseline);
    variance_first / variance_final: the PCA variance kept in phases 3 (0.95) and 5 (0.99);
    gaze_sigma_frames: the Gaussian's sigma (frames) smoothing the gaze in phase 5;
    rigid_cut: the Tukey cut (m) of phases 3 and 5 down-weighting the vertices that move far
    from the mean shape in the rotation alignment (:func:`vhr.recon.sequence_pose.phase3`,
    :func:`~vhr.recon.sequence_pose.phase5`; default :data:`RIGID_CUT_M`; None: off, the
    seed's method);
    pose_min_views: the pose weights of phases 3 and 5 (:func:`pose_weights`): 0 weights all
    skin (the seed's method); k > 0 only the skin that faces at least k cameras in every
    frame; "auto" (default): :func:`auto_min_views` of the phase-2 meshes (phase 3) and of
    the phase-4 meshes (phase 5) and the rig. The seed's method is ``rigid_cut=None,
    pose_min_views=0``; the PCAs weight all skin either way;
    gaze_source: the eyes whose gaze phase 5 smooths: "phase4" (the seed's order) or
    "phase2" (each frame's own fit from the shared template: phase 4 warps every frame's
    eyes from the personalized template's, so an error in that one frame's gaze reaches
    them all).
    """

    frame: PipelineConfig = field(default_factory=PipelineConfig)
    variance_first: float = 0.95
    variance_final: float = 0.99
    gaze_sigma_frames: float = 1.0
    rigid_cut: float | None = RIGID_CUT_M
    pose_min_views: int | str = AUTO
    gaze_source: str = "phase4"

    def __post_init__(self) -> None:
        w = "SequenceConfig()"
        check(0 < self.variance_first <= 1 and 0 < self.variance_final <= 1, w, "variance_first/variance_final",
              "shares in (0, 1]", (self.variance_first, self.variance_final))
        check(self.gaze_sigma_frames >= 0, w, "gaze_sigma_frames", ">= 0", self.gaze_sigma_frames)
        check(self.rigid_cut is None or self.rigid_cut > 0, w, "rigid_cut", "None or > 0 (metres)", self.rigid_cut)
        check(self.pose_min_views == AUTO or (isinstance(self.pose_min_views, (int, np.integer))
                                              and not isinstance(self.pose_min_views, bool) and self.pose_min_views >= 0),
              w, "pose_min_views", f"an int >= 0 (0: all skin) or {AUTO!r}", self.pose_min_views)
        check(self.gaze_source in GAZE_SOURCES, w, "gaze_source", f"one of {GAZE_SOURCES}", self.gaze_source)


def _key(i: int) -> str:
    return f"{int(i):04d}"


def read_frame_result(folder) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), eye pivots (2, 3)) of a ``write_result`` folder."""
    with np.load(Path(folder) / "result.npz") as z:
        return np.asarray(z["vertices"], np.float64), np.asarray(z["eye_pivots"], np.float64)


@dataclass(frozen=True)
class FrameJob:
    """One frame's warping, picklable for Ray workers (:func:`map_frames`).

    performance: the performance folder; out_dir: results go to ``out_dir/<key>``;
    config: the warping settings; template_frame / template_mesh: a frame index and an npz
    (vertices (V, 3), eye_pivots (2, 3)) making that frame's photographs and mesh the
    template (None: the performance's shared template); init: an npz with ``vertices``
    (T, V, 3) and ``eye_pivots`` (T, 2, 3), the estimates to start from (None: the
    landmark initialization of phase 1); template_dir: a template folder used instead of the
    performance's own (with ``template_frame`` None).
    """

    performance: str
    out_dir: str
    config: PipelineConfig
    template_frame: int | None = None
    template_mesh: str | None = None
    init: str | None = None
    template_dir: str | None = None

    def template(self, perf):
        from vhr.recon.captures import Template, read_template

        if self.template_frame is None:
            return perf.template() if self.template_dir is None else read_template(self.template_dir)
        with np.load(self.template_mesh) as z:
            return Template(perf.captures(int(self.template_frame)), np.asarray(z["vertices"], np.float64),
                            np.asarray(z["eye_pivots"], np.float64))

    def __call__(self, i: int) -> dict:
        from vhr.recon.performance import read_performance
        from vhr.recon.pipeline import reconstruct, write_result

        perf = read_performance(self.performance,
                                need_template=self.template_frame is None and self.template_dir is None)
        init = pivots = None
        if self.init is not None:
            with np.load(self.init) as z:
                init, pivots = np.asarray(z["vertices"][i], np.float64), np.asarray(z["eye_pivots"][i], np.float64)
        res = reconstruct(perf.captures(int(i)), self.template(perf), self.config, show_progress=False, init=init,
                          init_pivots=pivots)
        with atomic_dir(Path(self.out_dir) / _key(i)) as d:
            write_result(d, res)
        return {"seconds": float(res.seconds), "timings": dict(res.timings), "landmark_source": res.landmark_source}


def _jsonable(obj):
    """A dataclass (nested) as plain JSON values."""
    from dataclasses import asdict

    return json.loads(json.dumps(asdict(obj), default=str))


def _claim(out: Path, settings: dict) -> None:
    """Record what ``out`` holds (``run.json``) on the first run; a rerun with another
    performance, template or per-frame setting would mix frames of two runs: refused."""
    from vhr.errors import InputError

    p = out / "run.json"
    if p.is_file():
        old = json.loads(p.read_text())
        diff = [k for k in settings if old.get(k) != settings[k]]
        if diff:
            raise InputError(f"run_sequence(): 'out_dir' {str(out)!r} holds a run with other {', '.join(diff)}; "
                             "use another output folder (or remove it) to start over")
        return
    with atomic_path(p) as tmp:
        tmp.write_text(json.dumps(settings, indent=1))


def _digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _fresh(folder: Path, digest: str) -> None:
    """Per-frame results in ``folder`` made from an input whose digest is not ``digest``
    (other meshes) are stale: the folder is emptied before the frames are redone. The
    digest is kept in ``folder/.input``; a folder without one (made before the digests were
    kept) is emptied too."""
    import shutil

    tag = folder / ".input"
    if folder.is_dir() and (not tag.is_file() or tag.read_text() != digest):
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tag.write_text(digest)


def _save_npz(path: Path, **arrays) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return path


def _collect(folder: Path, keys) -> tuple[np.ndarray, np.ndarray]:
    out = [read_frame_result(folder / k) for k in keys]
    return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])


# ----------------------------------------------------------------------------- eyes and gaze
def eye_directions(vertices: np.ndarray, pivots: np.ndarray) -> np.ndarray:
    """(T, 2, 3) unit world gaze directions of meshes (T, V, 3) with eye pivots (T, 2, 3):
    from each pivot to its iris vertices' centroid."""
    from vhr.recon.eyefit import iris_ids

    ids = iris_ids()
    d = np.stack([vertices[:, ids[e]].mean(1) - pivots[:, e] for e in (0, 1)], 1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector a to unit vector b (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def set_gaze(vertices: np.ndarray, pivots: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Meshes (T, V, 3) with each eyeball turned about its pivot (T, 2, 3) to the world
    directions (T, 2, 3)."""
    from vhr.subject.template import PARTS, load_template

    t = load_template()
    out = np.array(vertices, np.float64, copy=True)
    cur = eye_directions(out, pivots)
    for e, name in enumerate(("eye-l", "eye-r")):
        vid = np.flatnonzero(t.vertex_part == PARTS.index(name))
        for f in range(len(out)):
            R = _turn(cur[f, e], directions[f, e] / np.linalg.norm(directions[f, e]))
            out[f, vid] = (out[f, vid] - pivots[f, e]) @ R.T + pivots[f, e]
    return out


# ----------------------------------------------------------------------------- the pipeline
@dataclass(frozen=True, eq=False)
class SequenceResult:
    """The result of :func:`run_sequence`.

    vertices: (T, V, 3) final meshes (m); rotations (T, 3, 3), translations (T, 3): the
    rigid head poses of phase 5 (x_world = R x_head + t); eye_pivots (T, 2, 3) world;
    gaze (T, 2, 3) unit directions, head frame (smoothed); stages: {"phase2", "phase3",
    "phase4": (T, V, 3)}; template_index: the personalized template frame; timings:
    {phase: seconds}; frame_seconds: {"phase2", "phase4": (T,) seconds per frame};
    stage_pivots: {"phase2", "phase3", "phase4": (T, 2, 3)} eye pivots; stage_poses:
    {"phase3": (rotations (T, 3, 3), translations (T, 3))}; personalized_head: (V, 3) the
    personalized template's denoised shape in phase 3's head frame; pose_min_views: phase 5's
    pose weights as used (``SequenceConfig.pose_min_views``, "auto" resolved); phase2_views,
    phase4_views: (V,) :func:`views_in_every_frame` of the phase-2 meshes (phase 3's pose
    weights) and of the phase-4 meshes (phase 5's); None when pose_min_views is 0, which
    needs none.
    """

    vertices: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    eye_pivots: np.ndarray
    gaze: np.ndarray
    stages: dict
    template_index: int
    timings: dict
    frame_seconds: dict
    stage_pivots: dict = field(default_factory=dict)
    stage_poses: dict = field(default_factory=dict)
    personalized_head: np.ndarray | None = None
    pose_min_views: int | None = None
    phase4_views: np.ndarray | None = None
    phase2_views: np.ndarray | None = None


def _skin_weights() -> np.ndarray:
    from vhr.subject.template import PARTS, load_template

    t = load_template()
    return (t.vertex_part == PARTS.index("skin")).astype(np.float64)


def views_in_every_frame(meshes: np.ndarray, cameras) -> np.ndarray:
    """(V,) int: for each vertex of the meshes (T, V, 3), the fewest of ``cameras`` that
    face it in any frame (``vhr.recon.update.view_states``)."""
    from vhr.recon.update import view_states
    from vhr.subject.template import PARTS, load_template

    tpl = load_template()
    shell = tpl.faces[tpl.face_part <= PARTS.index("mouth")]
    return np.min([np.sum([s.facing > 0 for s in view_states(cameras, x, tpl.faces, shell)], axis=0)
                   for x in np.asarray(meshes, np.float64)], axis=0)


def pose_view_options(views: np.ndarray) -> tuple[int, ...]:
    """The :data:`POSE_MIN_VIEWS` (0: all skin; k: the skin that faces >= k cameras in every
    frame, :func:`pose_weights`) that keep at least :data:`MIN_POSE_VERTICES` skin vertices,
    given ``views`` (V,), the :func:`views_in_every_frame` of the meshes."""
    skin = _skin_weights() > 0
    v = np.asarray(views)
    return tuple(k for k in POSE_MIN_VIEWS if k == 0 or np.count_nonzero(skin & (v >= k)) >= MIN_POSE_VERTICES)


def auto_min_views(views: np.ndarray, n_cameras: int) -> int:
    """``pose_min_views="auto"``: the largest of :func:`pose_view_options` (``views`` (V,),
    :func:`views_in_every_frame`) that is at most two thirds of the rig's ``n_cameras``,
    rounded up. A vhr rule, not the seed's: it gives the option that the default evaluation
    (12 views) chose on its choosing frames (8); with 6 views it gives 4."""
    check(int(n_cameras) >= 1, "auto_min_views()", "n_cameras", ">= 1", n_cameras)
    cap = -(-2 * int(n_cameras) // 3)
    return max(k for k in pose_view_options(views) if k <= cap)


def pose_weights(meshes: np.ndarray, cameras, min_views: int, *, views: np.ndarray | None = None) -> np.ndarray:
    """(V,) rigid-pose weights for the meshes (T, V, 3) seen by ``cameras``: 1 on the skin
    that faces at least ``min_views`` of them in every frame, else 0; ``min_views`` 0: all
    skin. ``views``: :func:`views_in_every_frame` of the meshes, when the caller has it
    (several ``min_views`` of one sequence), else computed here.

    A vhr option, not the seed's: a vertex no camera sees is placed by the Laplacian
    regularization alone (seed 3.3.2), so its position says little about the skull's pose;
    the seed's PCA weights its vertices by flow confidence for the same reason (eq 3.3).
    Visibility is taken from the estimated meshes, never from ground truth.
    """
    check(isinstance(min_views, (int, np.integer)) and min_views >= 0, "pose_weights()", "min_views",
          "an int >= 0", min_views)
    w = _skin_weights()
    if min_views == 0:
        return w
    if views is None:
        views = views_in_every_frame(meshes, cameras)
    w = w * (np.asarray(views) >= min_views)
    check(np.count_nonzero(w) >= 3, "pose_weights()", "min_views",
          "a count of cameras that >= 3 skin vertices face in every frame", min_views)
    return w


def run_sequence(performance, out_dir, config: SequenceConfig | None = None, *, template=None,
                 cluster: str = "local", workers: int | None = None, retries: int = 2,
                 show_progress: bool = True) -> SequenceResult:
    """Phases 2-5 of seed ch. 3 over a performance folder (module docstring); ``template``:
    a template folder instead of the performance's ``template/``."""
    from vhr.recon import sequence_pose as sp
    from vhr.recon.captures import read_template
    from vhr.recon.frames_parallel import map_frames
    from vhr.recon.performance import read_performance
    from vhr.subject.template import load_template

    cfg = SequenceConfig() if config is None else config
    perf = read_performance(performance, need_template=template is None)
    tdir = None if template is None else str(Path(template))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    T = perf.n_frames
    keys = [_key(i) for i in range(T)]
    timings: dict[str, float] = {}
    par = dict(cluster=cluster, workers=workers, retries=retries, show_progress=show_progress)
    faces = load_template().faces
    w = _skin_weights()
    _claim(out, {"performance": str(perf.path.resolve()), "template": tdir, "frame": _jsonable(cfg.frame)})

    t = time.perf_counter()
    r2 = map_frames(FrameJob(str(perf.path), str(out / PHASE2), cfg.frame, template_dir=tdir), range(T),
                    out_dir=out / PHASE2,
                    desc="phase 2: frames from the template", **par)
    timings[PHASE2] = time.perf_counter() - t
    X2, P2 = _collect(out / PHASE2, keys)

    t = time.perf_counter()
    Y = np.asarray((perf.template() if tdir is None else read_template(tdir)).vertices, np.float64)
    # phase 3 registers as phase 5 does: the pose weights and the rigid cut of cfg (the seed's
    # registration: pose_min_views=0, rigid_cut=None); its PCA weights every skin vertex
    views2 = None if cfg.pose_min_views == 0 else views_in_every_frame(X2, perf.cameras)
    w3 = pose_weights(X2, perf.cameras, resolve_min_views(cfg, X2, perf.cameras, views=views2), views=views2)
    p3 = sp.phase3(X2, faces, Y, eye_pivots=P2, weights=w3, pca_weights=w, variance=cfg.variance_first,
                   rigid_cut=cfg.rigid_cut)
    k = int(p3.template_index)
    P3 = P2 if p3.world_pivots is None else p3.world_pivots
    init = _save_npz(out / "phase3.npz", vertices=p3.meshes, eye_pivots=P3, rotations=p3.rotations,
                     translations=p3.translations, template_index=k, personalized_head=p3.personalized_template)
    timings["phase3"] = time.perf_counter() - t

    t = time.perf_counter()
    # 3.3.4: the shared template onto the personalized frame, from its denoised estimate ...
    _fresh(out / PERSONAL, _digest(init))  # results warped from another phase 3 are stale
    map_frames(FrameJob(str(perf.path), str(out / PERSONAL), cfg.frame, init=str(init), template_dir=tdir), [k],
               out_dir=out / PERSONAL, desc="phase 4: personalized template", cluster="none",
               show_progress=show_progress)
    Xk, Pk = read_frame_result(out / PERSONAL / _key(k))
    tmesh = _save_npz(out / "personal-template.npz", vertices=Xk, eye_pivots=Pk, frame=k)
    # ... then the personalized template onto every other frame
    X4, P4, sec4 = from_template(perf.path, out / PHASE4, cfg.frame, k, tmesh, init, T,
                                 desc="phase 4: frames from the personalized template", **par)
    timings[PHASE4] = time.perf_counter() - t

    t = time.perf_counter()
    views4 = None if cfg.pose_min_views == 0 else views_in_every_frame(X4, perf.cameras)
    min_views = resolve_min_views(cfg, X4, perf.cameras, views=views4)
    Xf, p5, gaze = finish(X4, P4, p3.personalized_template, cfg,
                          weights=pose_weights(X4, perf.cameras, min_views, views=views4),
                          gaze=eye_directions(X2, P2) if cfg.gaze_source == PHASE2 else None)
    timings["phase5"] = time.perf_counter() - t

    sec2 = np.array([r["seconds"] for r in r2])
    res = SequenceResult(Xf, p5.rotations, p5.translations, _pivots(p5, P4), gaze,
                         {PHASE2: X2, "phase3": p3.meshes, PHASE4: X4}, k, timings,
                         {PHASE2: sec2, PHASE4: sec4}, {PHASE2: P2, "phase3": P3, PHASE4: P4},
                         {"phase3": (p3.rotations, p3.translations)}, p3.personalized_template, min_views, views4,
                         views2)
    write_sequence(out, res, keys)
    return res


def from_template(performance, out_dir, frame_config: PipelineConfig, k: int, template_mesh, init, n_frames: int, *,
                  desc: str, **par) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phase 4's second step (3.3.4): the template of frame ``k`` (``template_mesh``, an npz
    with ``vertices`` (V, 3) and ``eye_pivots`` (2, 3), world m, and frame ``k``'s
    photographs) warped onto every other frame from its ``init`` estimate (an npz of (T, V, 3)
    ``vertices`` and (T, 2, 3) ``eye_pivots``), one job per frame kept under ``out_dir``.
    ``par``: :func:`vhr.recon.frames_parallel.map_frames`'s cluster, workers, retries,
    show_progress. Returns the meshes (T, V, 3) with frame ``k`` the template itself, their
    eye pivots (T, 2, 3) and each frame's seconds (T,), 0 for frame ``k``."""
    from vhr.recon.frames_parallel import map_frames

    # frames warped from another template or other estimates are stale: redone
    _fresh(Path(out_dir), f"{_digest(Path(template_mesh))} {_digest(Path(init))} {int(k)}")
    others = [i for i in range(int(n_frames)) if i != int(k)]
    r = map_frames(FrameJob(str(performance), str(out_dir), frame_config, template_frame=int(k),
                            template_mesh=str(template_mesh), init=str(init)), others, out_dir=Path(out_dir),
                   desc=desc, **par)
    with np.load(template_mesh) as z:
        Xk, Pk = np.asarray(z["vertices"], np.float64), np.asarray(z["eye_pivots"], np.float64)
    X, P = zip(*[(Xk, Pk) if i == int(k) else read_frame_result(Path(out_dir) / _key(i)) for i in range(int(n_frames))])
    sec = np.array([0.0 if i == int(k) else r[others.index(i)]["seconds"] for i in range(int(n_frames))])
    return np.stack(X), np.stack(P), sec


def _pivots(p, fallback: np.ndarray) -> np.ndarray:
    return fallback if p.world_pivots is None else p.world_pivots


def resolve_min_views(cfg: SequenceConfig, meshes: np.ndarray, cameras, *, views: np.ndarray | None = None) -> int:
    """``cfg.pose_min_views`` as a count: "auto" is :func:`auto_min_views` of the meshes
    (T, V, 3) seen by ``cameras`` (``views``: their :func:`views_in_every_frame`, when the
    caller has it)."""
    if cfg.pose_min_views != AUTO:
        return int(cfg.pose_min_views)
    return auto_min_views(views_in_every_frame(meshes, cameras) if views is None else views, len(cameras))


def finish(X4: np.ndarray, P4: np.ndarray, template: np.ndarray, cfg: SequenceConfig, *, cameras=None,
           weights: np.ndarray | None = None, gaze: np.ndarray | None = None):
    """Phase 5 (3.3.5) on the phase-4 meshes (T, V, 3) and eye pivots (T, 2, 3): the final
    registration and PCA (:func:`vhr.recon.sequence_pose.phase5`, ``template``: the
    personalized template's head-frame shape, so phases 3 and 5 share a head frame; pose
    weights :func:`pose_weights` of ``cfg.pose_min_views`` and ``cameras``, or ``weights``
    (V,) when given, computed once by a caller that tries several settings; the PCA weights
    every skin vertex whatever the pose weights are), then
    the eyes: each eyeball of phase 4 moved onto the sequence's consistent pivots and turned
    to its gaze (or to ``gaze`` (T, 2, 3), world directions, e.g. phase 2's), smoothed by a
    Gaussian of ``cfg.gaze_sigma_frames`` in the head frame.
    Returns (final meshes (T, V, 3), the Phase5Result, the smoothed gaze (T, 2, 3) head
    frame)."""
    from vhr.recon import sequence_pose as sp
    from vhr.subject.template import PARTS, load_template

    tpl = load_template()
    if weights is None:
        check(cfg.pose_min_views == 0 or cameras is not None, "finish()", "cameras",
              "the rig's cameras when SequenceConfig.pose_min_views is not 0", None)
        weights = pose_weights(X4, cameras, resolve_min_views(cfg, X4, cameras))
    # the pose weights pick the vertices that carry the skull's pose; the PCA denoises all skin
    p5 = sp.phase5(X4, tpl.faces, template, eye_pivots=P4, weights=weights, pca_weights=_skin_weights(),
                   variance=cfg.variance_final, rigid_cut=cfg.rigid_cut)
    R = p5.rotations
    piv = _pivots(p5, P4)
    if gaze is None:
        gaze = eye_directions(X4, P4)
    g = np.asarray(gaze, np.float64)
    check(g.shape == (len(X4), 2, 3), "finish()", "gaze", f"({len(X4)}, 2, 3) world directions", g.shape)
    g_head = np.einsum("tji,tej->tei", R, g)
    g_head = sp.smooth_gaze(g_head, cfg.gaze_sigma_frames)
    X = np.array(p5.meshes, np.float64, copy=True)
    for e, name in enumerate(("eye-l", "eye-r")):
        vid = np.flatnonzero(tpl.vertex_part == PARTS.index(name))
        X[:, vid] = X4[:, vid] - P4[:, e:e + 1] + piv[:, e:e + 1]
    X = set_gaze(X, piv, np.einsum("tij,tej->tei", R, g_head))
    return X, p5, g_head


def write_sequence(out: Path, res: SequenceResult, keys) -> None:
    """``sequence.npz``, ``meshes/<key>.obj``, ``poses.json``, ``timings.json`` (atomically)."""
    from vhr.subject.template import load_template

    faces = load_template().faces
    _save_npz(out / "sequence.npz", vertices=res.vertices, rotations=res.rotations, translations=res.translations,
              eye_pivots=res.eye_pivots, gaze=res.gaze, template_index=res.template_index,
              **{f"stage_{k}": v for k, v in res.stages.items()})
    flines = "\n".join(f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces)
    with atomic_dir(out / "meshes") as d:
        for key, X in zip(keys, res.vertices):
            (d / f"{key}.obj").write_text("# vhr recon sequence: template topology, metres\n"
                                          + "\n".join(f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in X)
                                          + "\n" + flines + "\n")
    poses = [{"frame": k, "rotation": R.tolist(), "translation_m": t.tolist(), "eye_pivots_m": p.tolist(),
              "gaze_head": g.tolist()} for k, R, t, p, g in zip(keys, res.rotations, res.translations,
                                                               res.eye_pivots, res.gaze)]
    with atomic_path(out / "poses.json") as tmp:
        tmp.write_text(json.dumps({"template_index": res.template_index, "pose_min_views": res.pose_min_views,
                                   "frames": poses}, indent=1))
    with atomic_path(out / "timings.json") as tmp:
        tmp.write_text(json.dumps({"phases_s": res.timings,
                                   "frame_seconds": {k: v.tolist() for k, v in res.frame_seconds.items()}},
                                  indent=1))


# ----------------------------------------------------------------------------- baseline
@dataclass(frozen=True)
class TrackStep:
    """One step of sequential tracking: frame ``i`` from frame ``i - 1``'s photographs and
    result (``out_dir/<key of i-1>``), started from that result."""

    performance: str
    out_dir: str
    config: PipelineConfig

    def __call__(self, i: int) -> dict:
        from vhr.recon.captures import Template
        from vhr.recon.performance import read_performance
        from vhr.recon.pipeline import reconstruct, write_result

        perf = read_performance(self.performance, need_template=False)
        Xp, Pp = read_frame_result(Path(self.out_dir) / _key(i - 1))
        res = reconstruct(perf.captures(int(i)), Template(perf.captures(int(i) - 1), Xp, Pp), self.config,
                          show_progress=False, init=Xp, init_pivots=Pp)
        with atomic_dir(Path(self.out_dir) / _key(i)) as d:
            write_result(d, res)
        return {"seconds": float(res.seconds)}


def track_sequence(performance, out_dir, config: PipelineConfig | None = None, *, first=None,
                   show_progress: bool = True) -> np.ndarray:
    """The sequential-tracking baseline (module docstring): (T, V, 3) meshes. ``first``: the
    folder of frame 0's result to start from (default: frame 0 from the shared template,
    as phase 2 makes it)."""
    import shutil

    from vhr.progress import progress
    from vhr.recon.frames_parallel import map_frames, read_done
    from vhr.recon.performance import read_performance

    cfg = PipelineConfig() if config is None else config
    perf = read_performance(performance, need_template=first is None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    T = perf.n_frames
    if not (out / _key(0) / "result.npz").is_file():
        if first is not None:
            with atomic_dir(out / _key(0)) as d:
                shutil.copy2(Path(first) / "result.npz", d / "result.npz")
        else:
            map_frames(FrameJob(str(perf.path), str(out), cfg), [0], out_dir=out, cluster="none", show_progress=False)
    job = TrackStep(str(perf.path), str(out), cfg)
    bar = progress(total=T, initial=1, desc="tracking baseline", disable=not show_progress)
    for i in range(1, T):       # in order: each frame needs the one before
        if not read_done(out / _key(i))[0]:
            map_frames(job, [i], out_dir=out, cluster="none", show_progress=False)
        bar.update(1)
    bar.close()
    return _collect(out, [_key(i) for i in range(T)])[0]


# ----------------------------------------------------------------------------- textures (phase 6's input)
def mesh_parts(vertices: np.ndarray, eye_pivots: np.ndarray):
    """Render parts (:class:`vhr.mesh.RenderPart`) of a template-topology mesh (V, 3) with
    its eye pivots (2, 3): the face chart's UVs and geometry only (the materials are a plain
    stand-in; texture extraction reads the geometry)."""
    from dataclasses import replace

    from vhr.subject import make

    carrier = make(0, "neutral", 64)        # the template's topology, UVs and parts at the smallest maps
    return replace(carrier, vertices=np.asarray(vertices, np.float64),
                   eye_pivots=np.asarray(eye_pivots, np.float64)).render_parts()


@dataclass(frozen=True)
class TextureJob:
    """Frame ``i``'s face-chart texture from its photographs and a mesh (seed 3.3.6's
    "texture maps for each frame"), picklable for :func:`map_frames`: meshes: an npz with
    ``vertices`` (T, V, 3) and ``eye_pivots`` (T, 2, 3); writes ``out_dir/<key>/texture.npz``
    (texture (res, res, 3) float32 linear, seen (res, res) bool)."""

    performance: str
    out_dir: str
    meshes: str
    res: int = 512

    def __call__(self, i: int) -> dict:
        from vhr.recon.performance import read_performance
        from vhr.render.texture import extract_texture

        perf = read_performance(self.performance, need_template=False)
        cap = perf.captures(int(i))
        with np.load(self.meshes) as z:
            X, P = np.asarray(z["vertices"][i], np.float64), np.asarray(z["eye_pivots"][i], np.float64)
        parts = mesh_parts(X, P)
        face = next(p for p in parts if p.name == "face")
        imgs = [np.repeat(np.asarray(im, np.float32)[..., None], 3, axis=2) for im in cap.images]
        ex = extract_texture(imgs, cap.cameras, face, int(self.res), occluders=parts)
        with atomic_dir(Path(self.out_dir) / _key(i)) as d:
            _save_npz(d / "texture.npz", texture=ex.texture.astype(np.float32), seen=ex.seen)
        return {"seen_share": float(ex.seen[ex.covered].mean()) if ex.covered.any() else 0.0}


def read_texture(folder) -> tuple[np.ndarray, np.ndarray]:
    """(texture (res, res, 3), seen (res, res)) written by :class:`TextureJob`."""
    with np.load(Path(folder) / "texture.npz") as z:
        return np.asarray(z["texture"], np.float32), np.asarray(z["seen"], bool)


def write_detail(performance, out_dir, res: SequenceResult, detail, *, res_px: int = 512, cluster: str = "local",
                 workers: int | None = None, retries: int = 2, show_progress: bool = True) -> list:
    """Phase 6's maps for ``vhr recon sequence``: every frame's face-chart texture from the
    final meshes (:class:`TextureJob`), then ``detail(texture, template_texture)`` (a dict
    of (H, W) mm maps ``medium``, ``high``, ``total``: :func:`vhr.meso.darkdeep.
    darker_is_deeper` with its scales, passed in by the command) against the personalized
    template frame's texture; writes ``displacement/<key>.npz``. Returns the paths."""
    from vhr.recon.frames_parallel import map_frames

    out = Path(out_dir)
    T = len(res.vertices)
    final = _save_npz(out / "final-meshes.npz", vertices=res.vertices, eye_pivots=res.eye_pivots)
    _fresh(out / "textures", f"{_digest(final)} {int(res_px)}")
    map_frames(TextureJob(str(Path(performance)), str(out / "textures"), str(final), int(res_px)), range(T),
               out_dir=out / "textures", desc="phase 6: textures", cluster=cluster, workers=workers,
               retries=retries, show_progress=show_progress)
    ref, _ = read_texture(out / "textures" / _key(res.template_index))
    (out / "displacement").mkdir(exist_ok=True)
    paths = []
    for i in range(T):
        tex, seen = read_texture(out / "textures" / _key(i))
        d = detail(tex, ref)
        paths.append(_save_npz(out / "displacement" / f"{_key(i)}.npz", medium=d["medium"], high=d["high"],
                               total=d["total"], seen=seen))
    return paths
