"""The per-frame reconstruction pipeline (seed ch. 3, phases 1-2: 3.3.1 and 3.4).

:func:`reconstruct` warps the template (the reference Y with its photographs) onto one
captured frame:

1. landmarks (3.3.1): 68 dlib points per view (:func:`vhr.subject.landmarks.detect`), or
   the capture's ``landmarks.json`` when dlib is missing or ``landmarks="file"`` (the
   documented fallback: any 2D detector's points in dlib order); triangulated robustly
   over views (:func:`vhr.recon.triangulation.triangulate_robust`); the jaw contour (points
   0-16, silhouette points that slide on the skin) is left out by default;
2. rigid (similarity) registration of the template's landmark vertices to them
   (:func:`vhr.recon.landmarks.similarity_register`);
3. Laplacian deformation of the registered template onto the 3D landmarks
   (:class:`vhr.recon.regularize.Regularizer`, eq 3.3 with the landmarks as constraints);
4. ``iterations`` (5) warping iterations (3.4): rasterised correspondences and complete flows
   (:mod:`vhr.recon.correspond`), computed from the landmark fit and recomputed after
   iteration 2; the flow update of eq 3.2 with gamma from 0 to 1 (:mod:`vhr.recon.update`);
   Laplacian regularisation (:mod:`vhr.recon.regularize`); the eyeballs
   (:mod:`vhr.recon.eyefit`);
5. ``polish`` (4) stereo-only iterations (gamma = 1), each with the flows recomputed on the
   current estimate (vhr's addition, below).

vhr's additions, both weak quadratic pulls inside eq 3.3: ``anchor`` (each warping
iteration, towards the previous estimate) and ``landmark_anchor`` (the landmark fit, towards
the similarity-registered template). Their values were chosen on a development frame that
is not in the evaluation (seed 8, jaw-open, 512 px, 12 views, dlib landmarks): too strong an anchor holds the estimate back, none lets weakly constrained
vertices drift; the landmark anchor keeps the unseen back of the head from stretching.

The polish iterations continue the seed's fixed point: after its five iterations the
estimate still moves, and flows recomputed on it (warped images closer to the targets)
keep lowering the error until it levels off after a few iterations (chosen on development
frames not in the evaluation: seeds 8 and 9, smile and jaw-open, 512 px, 12 views). A polish iteration skips the template flows (gamma = 1 does not use
them). DIS is solved at full resolution (``UpdateConfig.dis_finest_scale = 0``) rather than
OpenCV's MEDIUM preset as it is (finest pyramid level 1), which follows the fine flows of
a face less well (``benchmarks/recon_flow.py``), with 3 variational refinement iterations
instead of the preset's 5 (``dis_refine_iterations``), and every field is computed only in
a window around the head (``flow_window_px``, 48 px at 512): both chosen on the development
frames (seeds 8 and 9), where they cost about half the time and do not lose accuracy
(``benchmarks/recon_frame.py``).

The dense UV-grid mesh of 3.4.3 (``dense_grid``, :func:`vhr.recon.dense_mesh.dense_targets`)
is in the loop but off by default: the same flows update the grid's vertices, a surface
Laplacian (weight ``dense_smooth`` times the mean cue weight) regularises their
displacement, and the artist vertices take it at their UVs. On the development frames it
made the surface worse, the less so the less it smooths, and it costs more time per frame.
A likely reason: DIS's variational refinement and the warp field's blur already make the
flows smooth, so the aliasing the seed guards against is small here, and the grid's extra
smoothing only costs accuracy. docs/recon.md has the method notes; docs/results.md the
evaluation's numbers.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from vhr.errors import InputError, check
from vhr.recon.captures import Captures, Template
from vhr.recon.dense_mesh import (
    artist_uvs,
    build_dense_mesh,
    dense_states,
    dense_targets,
    grid_laplacian,
)
from vhr.recon.eyefit import EyeConfig, eye_model, update_eyes
from vhr.recon.landmarks import similarity_register
from vhr.recon.regularize import RegularizeConfig, Regularizer
from vhr.recon.triangulation import gamma_schedule, triangulate_robust
from vhr.recon.update import (
    UpdateConfig,
    compute_flows,
    flow_update,
    median_eye_region,
    prepare_images,
    view_states,
)

log = logging.getLogger(__name__)
LANDMARK_SOURCES = ("auto", "dlib", "file")


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :func:`reconstruct`.

    iterations: warping iterations (5); recompute_after: iterations after which the flows are
    recomputed ((2,)); polish: stereo-only iterations after them, each on recomputed flows (4;
    none when ``iterations`` is 0);
    dense_grid: side of the dense UV-grid mesh of 3.4.3 (0: off; the seed's 512), whose
    update replaces the artist vertices' cues (:func:`vhr.recon.dense_mesh.dense_targets`);
    dense_smooth: its surface-Laplacian weight relative to the mean cue weight;
    landmarks: "auto" (dlib, else landmarks.json), "dlib" or "file";
    use_jaw: include the 17 jaw-contour landmarks; landmark_threshold_px: the robust
    triangulation's inlier threshold at 512 px (scaled with the width); eyes: run the eye
    step; anchor: weight (before sigma) pulling every skin vertex towards the previous
    estimate in eq 3.3, so that vertices with weak or no cues neither drift nor snap back to
    the template (vhr's addition: with weak cues eq 3.3 alone is nearly singular in the
    rigid motions); landmark_anchor: the same pull towards the similarity-registered
    template in the landmark fit (both Laplacians nearly annihilate affine fields, so 51
    face constraints alone stretch the unseen back of the head); update / regularize / eye:
    the steps' settings.
    """

    iterations: int = 5
    recompute_after: tuple = (2,)
    polish: int = 4
    dense_grid: int = 0
    dense_smooth: float = 4.0
    landmarks: str = "auto"
    use_jaw: bool = False
    landmark_threshold_px: float = 6.0
    eyes: bool = True
    anchor: float = 0.001
    landmark_anchor: float = 0.005
    update: UpdateConfig = field(default_factory=UpdateConfig)
    regularize: RegularizeConfig = field(default_factory=RegularizeConfig)
    eye: EyeConfig = field(default_factory=EyeConfig)

    def __post_init__(self) -> None:
        check(int(self.iterations) >= 0, "PipelineConfig()", "iterations", ">= 0", self.iterations)
        check(int(self.polish) >= 0, "PipelineConfig()", "polish", ">= 0", self.polish)
        check(int(self.dense_grid) == 0 or int(self.dense_grid) >= 16, "PipelineConfig()", "dense_grid",
              "0 (off) or a grid size >= 16", self.dense_grid)
        check(self.dense_smooth > 0, "PipelineConfig()", "dense_smooth", "> 0", self.dense_smooth)
        check(self.anchor >= 0 and self.landmark_anchor >= 0, "PipelineConfig()", "anchor/landmark_anchor", ">= 0",
              (self.anchor, self.landmark_anchor))
        check(self.landmarks in LANDMARK_SOURCES, "PipelineConfig()", "landmarks", f"one of {LANDMARK_SOURCES}",
              self.landmarks)


@dataclass(frozen=True, eq=False)
class ReconResult:
    """Result of :func:`reconstruct`.

    vertices: (V, 3) final mesh (template topology, metres); stages: {name: (V, 3)} the
    estimate after "registered", "landmarks", "warp-1" ... "warp-N", "polish-1" ... "polish-M";
    landmarks3d: (68, 3)
    triangulated landmarks (NaN: rejected); landmark_source: "dlib" or "file";
    eye_pivots: (2, 3); timings: {step: seconds}; seconds: total wall time; cues: per
    iteration (stereo pairs, reference cue pairs, constrained vertices).
    """

    vertices: np.ndarray
    stages: dict
    landmarks3d: np.ndarray
    landmark_source: str
    eye_pivots: np.ndarray
    timings: dict
    seconds: float
    cues: list


def detect_landmarks_2d(captures: Captures, source: str = "auto") -> tuple[np.ndarray, str]:
    """(C, 68, 2) landmarks per view (NaN where none) and the source used ("dlib" or "file")."""
    where = "reconstruct()"
    if source in ("auto", "dlib"):
        try:
            import dlib  # noqa: F401

            from vhr.subject.landmarks import detect
        except ImportError:
            if source == "dlib":
                raise InputError(f"{where}: 'landmarks' is 'dlib' but dlib is not installed "
                                 "(pip install 'vhr[landmarks]')") from None
        else:
            out = np.full((captures.n_views, 68, 2), np.nan)
            for i, img in enumerate(captures.images):
                a = np.asarray(img, np.float32)
                p = detect(np.repeat(a[..., None], 3, axis=2) if a.ndim == 2 else a)
                if p is not None:
                    out[i] = p
            if np.isfinite(out).all(2).any(1).sum() >= 2 or source == "dlib" or captures.landmarks2d is None:
                return out, "dlib"
            log.warning("dlib found a face in fewer than 2 views; using landmarks.json")
    if captures.landmarks2d is None:
        raise InputError(f"{where}: 'landmarks' needs dlib or a landmarks.json in the capture folder "
                         f"({captures.path}), found neither")
    return np.asarray(captures.landmarks2d, np.float64), "file"


def _check_inputs(captures: Captures, template: Template) -> None:
    where = "reconstruct()"
    check(captures.n_views >= 2, where, "captures", ">= 2 views", captures.n_views)
    check(template.captures.n_views >= 1, where, "template", ">= 1 template view", template.captures.n_views)
    s = captures.images[0].shape
    for img in template.captures.images:
        check(img.shape == s, where, "template", f"images of the capture's size {s[1]}x{s[0]}",
              f"{img.shape[1]}x{img.shape[0]}")


def reconstruct(captures: Captures, template: Template, config: PipelineConfig | None = None, *,
                show_progress: bool = True, init: np.ndarray | None = None,
                init_pivots: np.ndarray | None = None) -> ReconResult:
    """Reconstruct one frame in the template's topology (module docstring).

    init: (V, 3) metres, an estimate of this frame to start the warping from instead of steps
    1-3 (seed 3.3.4: the denoised estimate of 3.3.3, warped from the personalized template;
    or the previous frame's result for sequential tracking); the template is then
    similarity-registered to it on the skin for the Laplacian's rest shape; init_pivots: its
    eye pivots (2, 3) (default: the registered template's). The result's landmarks3d are NaN
    and landmark_source is "init"."""
    from vhr.progress import progress
    from vhr.subject.landmarks import INNER, landmark_ids
    from vhr.subject.template import PARTS, load_template

    cfg = PipelineConfig() if config is None else config
    _check_inputs(captures, template)
    if init is not None:
        V = len(template.vertices)
        check(np.shape(init) == (V, 3) and bool(np.isfinite(init).all()), "reconstruct()", "init",
              f"a finite ({V}, 3) array (template topology)", np.shape(init))
        check(init_pivots is None or (np.shape(init_pivots) == (2, 3) and bool(np.isfinite(init_pivots).all())),
              "reconstruct()", "init_pivots", "a finite (2, 3) array", np.shape(init_pivots))
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    tpl = load_template()
    faces = tpl.faces
    skin_faces = tpl.faces[tpl.face_part <= PARTS.index("mouth")]
    eye_faces = np.flatnonzero((tpl.face_part == PARTS.index("eye-l")) | (tpl.face_part == PARTS.index("eye-r")))
    skin_ids = np.flatnonzero(tpl.vertex_part == PARTS.index("skin"))
    cams = captures.cameras
    Y = np.asarray(template.vertices, np.float64)

    if init is None:
        # 1. landmarks
        t = time.perf_counter()
        lm2d, source = detect_landmarks_2d(captures, cfg.landmarks)
        thr = cfg.landmark_threshold_px * cams[0].sensor_size[0] / 512.0
        tri = triangulate_robust(cams, lm2d, threshold_px=max(thr, 1.0), min_inliers=2)
        tri_points = tri.points
        L3 = tri.points.copy()
        use = np.zeros(68, bool)
        use[INNER] = True
        if cfg.use_jaw:
            use[:] = True
        L3[~use] = np.nan
        ids = landmark_ids()
        ok = np.isfinite(L3).all(1)
        if int(ok.sum()) < 6:
            raise InputError(f"reconstruct(): 'captures' must show the face in >= 2 views with >= 6 consistent "
                             f"landmarks, got {int(ok.sum())}")
        timings["landmarks"] = time.perf_counter() - t

        # 2. rigid (similarity) registration
        t = time.perf_counter()
        T = similarity_register(Y[ids], L3)
        Yr = T.apply(Y)
        piv_r = T.apply(template.eye_pivots)
        stages = {"registered": Yr.copy()}

        # 3. Laplacian deformation onto the landmarks
        reg = Regularizer(Yr, faces, tpl.vertex_part, skin_faces, cfg.regularize)
        a = float(cfg.landmark_anchor)
        targets = Yr.copy()
        conf = np.full(len(Yr), a)
        targets[ids[ok]] = (L3[ok] + a * Yr[ids[ok]]) / (1.0 + a)
        conf[ids[ok]] = 1.0 + a
        if a == 0:
            targets[conf == 0] = np.nan
        X = reg.solve(targets, conf, Yr)
        eyes = eye_model(Yr, tpl.vertex_part, piv_r, cfg.eye)
        pivots = piv_r
        if cfg.eyes:
            X, pivots = update_eyes(eyes, Yr, X, np.full_like(X, np.nan), np.zeros(len(X)), cfg.eye)
        stages["landmarks"] = X.copy()
        timings["landmark_fit"] = time.perf_counter() - t

    else:   # 3.3.4: start from the given (denoised) estimate instead of the landmark fit
        t = time.perf_counter()
        X = np.asarray(init, np.float64).copy()
        T = similarity_register(Y[skin_ids], X[skin_ids])
        Yr = T.apply(Y)
        piv_r = T.apply(template.eye_pivots)
        pivots = piv_r if init_pivots is None else np.asarray(init_pivots, np.float64).copy()
        reg = Regularizer(Yr, faces, tpl.vertex_part, skin_faces, cfg.regularize)
        eyes = eye_model(Yr, tpl.vertex_part, piv_r, cfg.eye)
        tri_points, source = np.full((68, 3), np.nan), "init"
        stages = {"init": X.copy()}
        timings["init"] = time.perf_counter() - t

    # 4. warping iterations
    ucfg = cfg.update
    images = prepare_images(captures.images, ucfg.image_gamma)
    t_images = prepare_images(template.captures.images, ucfg.image_gamma)
    t_cams = template.captures.cameras
    t_states = view_states(t_cams, Y, faces, skin_faces, vis_tol_m=ucfg.vis_tol_m)
    t_images = median_eye_region(t_images, t_states, eye_faces)
    n_warp = int(cfg.iterations)
    n_polish = int(cfg.polish) if n_warp > 0 else 0
    # (gamma, stage name) per iteration: the seed's schedule, then the stereo-only polish
    steps = [(float(g), f"warp-{k + 1}") for k, g in enumerate(gamma_schedule(n_warp) if n_warp > 0 else [])]
    steps += [(1.0, f"polish-{k + 1}") for k in range(n_polish)]
    fs = None
    cues = []
    timings.update(flows=0.0, update=0.0, dense=0.0, regularize=0.0, eyes=0.0)
    dense = None
    if cfg.dense_grid > 0 and steps:
        t = time.perf_counter()
        sk = tpl.face_part == PARTS.index("skin")
        corner_uv = tpl.uvs[tpl.face_uvs[sk]]
        dense = build_dense_mesh(faces[sk], corner_uv, cfg.dense_grid)
        lap_d = grid_laplacian(dense)
        uv_a = artist_uvs(faces[sk], corner_uv, len(X))
        Yd = dense.positions(Y)
        t_states_d = dense_states(dense, t_states)
        timings["dense"] += time.perf_counter() - t
    for it in progress(range(len(steps)), desc="warp iterations", disable=not show_progress):
        gamma, name = steps[it]
        t = time.perf_counter()
        states = view_states(cams, X, faces, skin_faces, vis_tol_m=ucfg.vis_tol_m)
        if fs is None or it in cfg.recompute_after or it >= n_warp:
            imgs = median_eye_region(images, states, eye_faces)
            fs = compute_flows(imgs, cams, X, t_images, t_cams, Y, faces, skin_ids, states, t_states, ucfg,
                               reference=gamma < 1, show_progress=show_progress)
        timings["flows"] += time.perf_counter() - t
        t = time.perf_counter()
        up = flow_update(fs, cams, X, states, t_cams, Y, t_states, gamma, ucfg)
        timings["update"] += time.perf_counter() - t
        n_con = int((up.confidence > 0).sum())
        cues.append((up.n_stereo, up.n_reference, n_con))
        if n_con == 0:
            log.warning("iteration %d: no confident cue; keeping the estimate", it + 1)
            stages[name] = X.copy()
            continue
        t = time.perf_counter()
        cue_t, cue_c = up.targets, up.confidence
        if dense is not None:     # 3.4.3: the same flows at the dense vertices, read back at the artist UVs
            Xd = dense.positions(X)
            upd = flow_update(fs, cams, Xd, dense_states(dense, states), t_cams, Yd, t_states_d, gamma, ucfg)
            Td, cd = dense_targets(dense, lap_d, X, upd, uv_a, Xd, cfg.dense_smooth)
            on = cd > 0
            cue_t = np.where(on[:, None], Td, cue_t)
            cue_c = np.where(on, cd, cue_c)
        timings["dense"] += time.perf_counter() - t
        t = time.perf_counter()
        wf = np.where(np.isfinite(cue_t).all(1), cue_c, 0.0)
        tf = np.where(wf[:, None] > 0, cue_t, 0.0)
        wt = wf + cfg.anchor
        tgt = np.where(wt[:, None] > 0, (wf[:, None] * tf + cfg.anchor * X) / np.maximum(wt, 1e-300)[:, None],
                       np.nan)
        Xn = reg.solve(tgt, wt, X)
        timings["regularize"] += time.perf_counter() - t
        t = time.perf_counter()
        if cfg.eyes:
            Xn, pivots = update_eyes(eyes, Yr, Xn, up.targets, up.confidence, cfg.eye)
        timings["eyes"] += time.perf_counter() - t
        X = Xn
        stages[name] = X.copy()
    return ReconResult(X, stages, tri_points, source, pivots, timings, time.perf_counter() - t0, cues)


def write_result(out_dir, result: ReconResult) -> None:
    """Write ``mesh.obj`` (template topology), ``result.npz`` (every stage) and ``report.json``, atomically."""
    import json
    from pathlib import Path

    from vhr.io.atomic import atomic_path
    from vhr.subject.template import load_template

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    tpl = load_template()
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in result.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tpl.faces]
    with atomic_path(d / "mesh.obj") as tmp:
        tmp.write_text("# vhr recon frame: template topology, metres\n" + "\n".join(lines) + "\n")
    with atomic_path(d / "result.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, vertices=result.vertices, faces=tpl.faces, landmarks3d=result.landmarks3d,
                     eye_pivots=result.eye_pivots, **{f"stage_{k}": v for k, v in result.stages.items()})
    rep = {"landmark_source": result.landmark_source, "seconds": result.seconds, "timings": result.timings,
           "cues": [list(c) for c in result.cues], "stages": list(result.stages), "units": "m",
           "landmarks_triangulated": int(np.isfinite(result.landmarks3d).all(1).sum())}
    with atomic_path(d / "report.json") as tmp:
        tmp.write_text(json.dumps(rep, indent=1))
