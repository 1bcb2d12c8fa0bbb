"""``vhr recon evaluate-sequence``: a simulated performance, phases 2-6, scored against exact ground truth.

Data: one simulated performance (:func:`vhr.recon.performance.write_performance`: subject
seed 3, the "default" sequence of :mod:`vhr.subject.sequence`, the generic template seed 0)
with exact poses, eye pivots, gaze and vertices. Split by frame: every fourth frame from
frame 1 (1, 5, 9, ...) *chooses* the settings (the gaze's source and filter sigma; phase 6's
high-pass width and scales, and the dark-is-deep baseline's); the other frames are only
*scored*. Phase 5's pose weights (:func:`vhr.recon.sequence.pose_weights`: all skin, the
seed's method, or the skin that faces at least k cameras in every frame, for each k of
:data:`POSE_MIN_VIEWS` that keeps :data:`MIN_POSE_VERTICES` skin vertices) and its
optional rigid cut (:func:`vhr.recon.sequence_pose.phase5`; None, the seed's method, is a
candidate) are chosen there too, by the rotation error; the Procrustes baseline gets the
same two options, chosen the same way. The PCA variances (95 % and 99 %) are the seed's and
are not tuned. No ground truth reaches the reconstruction: it is used to choose the
settings above and to score. Beside the scores, both alignments run on the exact meshes
show what each reaches without reconstruction error, and the rotation error the phase-4
and phase-2 meshes carry themselves on the pose vertices
(:func:`vhr.recon.sequence_metrics.mesh_rotation_error_deg`: each frame's best rigid fit to
its true mesh) how far their rigid part is turned before any alignment; an oracle row (``exact_template``)
runs phases 4-5 again from the personalized template frame's exact mesh (its eye pivots
exact too, the same frame, starting estimates and chosen phase-5 settings): what the method
reaches when the template's own correspondence is exact. The generic template is another
identity, and nothing in one subject's photographs fixes where its vertices sit on that
subject's skin where the face has no feature, so the correspondence that every frame
inherits from the personalized template is set there.

Methods and baselines, on the same performance and the same per-frame reconstructions:

* phase 2 (per frame from the shared template), phase 3 (PCA at 95 %), phase 4 (from the
  personalized template), phase 5 (final: registration, PCA at 99 %, smoothed gaze), with its
  settings chosen here, and "phase5, defaults", phase 5 with ``SequenceConfig()``'s settings
  (what ``vhr recon sequence`` gives without options; its gaze settings are not chosen);
* **Procrustes**: the rigid pose of each phase-2 mesh by Procrustes to the template (the
  seed's fig. 3.9 comparison for the pose), with phase 5's pose weights and robust
  re-weighting as options chosen on the same frames (:func:`robust_procrustes`);
* **sequential tracking**: each frame warped from the previous frame's result and
  photographs (:func:`vhr.recon.sequence.track_sequence`), the drift the seed avoids;
* phase 6: "darker is deeper" against "dark is deep" and the zero map
  (:mod:`vhr.meso.sequence_detail`, passed in by the command: recon does not import meso).

Scores (mm, degrees; :mod:`vhr.recon.sequence_metrics`) over the scored frames: rigid
rotation and translation error after the unknown fixed head-frame transform is removed;
eye-pivot drift; jitter (the second difference in time of the error, on the visible face,
at the scored frames); visible-face surface and correspondence medians
(:func:`vhr.recon.evaluate.score`); the consistency with the personalized template's
frame (the correspondence error less that frame's own: how far vertices move off the
material points they sat on there, :func:`vhr.recon.sequence_metrics.consistency_errors_mm`);
the correspondence drift (slope over the scored frames, mm per 100 frames); seconds per
frame: one worker's compute for phases 2-5 per frame (the mean phase-2 and phase-4 time of
a frame, as each frame's completion marker keeps it, plus phases 3 and 5 over the frame
count; the wall time with the run's workers is in the table).

The last line: ``rot_err_deg= rot_err_procrustes_deg= trans_err_mm= jitter_mm=
jitter_phase2_mm= corr_err_mm= drift_mm_per_100= drift_tracking_mm_per_100=
seconds_per_frame=``. Before it, ``results.json``, the run's section of
``docs/results.md`` (``recon-sequence`` / ``recon-sequence-fast``) and ``report.html``.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from vhr.errors import check
from vhr.recon.sequence import MIN_POSE_VERTICES, POSE_MIN_VIEWS, pose_view_options  # noqa: F401 (re-exported)

FULL = dict(seed=3, sequence="default", frames=40, width=512, views=None, spp=64, texture_res=1024)
FAST = dict(seed=3, sequence="default", frames=12, width=256, views=(1, 2, 3, 4, 8, 9), spp=64, texture_res=1024)
GAZE_SIGMAS = (0.0, 0.5, 1.0, 2.0, 3.0)
RIGID_CUTS = (None, 0.002, 0.003, 0.005)
TEXTURE_RES = 512
EXACT = "exact-template"         # the work folder of the exact-template oracle
EXACT_ROW = "phase5, exact template"
DEFAULTS_ROW = "phase5, defaults"     # SequenceConfig()'s phase 5, the settings not chosen here


def split(n_frames: int) -> tuple[tuple, tuple]:
    """(choose, score) frame indices: every fourth frame from 1 chooses, the rest is scored."""
    choose = tuple(i for i in range(n_frames) if i % 4 == 1)
    return choose, tuple(i for i in range(n_frames) if i % 4 != 1)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def gaze_errors_deg(world_dirs: np.ndarray, perf) -> np.ndarray:
    """(T, 2) angle between estimated world gaze directions (T, 2, 3) and the truth."""
    from vhr.subject.eyes import gaze_direction

    gt = np.stack([[perf.rotations[t] @ gaze_direction(*perf.gaze_deg[t, e]) for e in (0, 1)]
                   for t in range(perf.n_frames)])
    return _angle_deg(world_dirs, gt)


def straight_gaze_deg(perf) -> np.ndarray:
    """(T, 2) angle of the true gaze from the head's forward axis (+Z of the head frame): the
    error an estimate that always looks straight ahead would make."""
    from vhr.subject.eyes import gaze_direction

    g = np.stack([[gaze_direction(*perf.gaze_deg[t, e]) for e in (0, 1)] for t in range(perf.n_frames)])
    return np.degrees(np.arccos(np.clip(g[..., 2], -1.0, 1.0)))


def _marker_seconds(folder: Path) -> float:
    """The sum of the ``seconds`` that each frame's ``report.json`` under ``folder`` keeps
    (:func:`vhr.recon.pipeline.write_result`): a resumed run's cached frames included."""
    from vhr.io.atomic import read_json

    return float(sum(float(read_json(f, "recon evaluate-sequence").get("seconds", 0.0))
                     for f in sorted(Path(folder).glob("*/report.json"))))


def _jitter_at(est, gt, ids, frames) -> float:
    from vhr.recon.sequence_metrics import jitter_mm

    vals = [jitter_mm(est[t - 1:t + 2], gt[t - 1:t + 2], ids) for t in frames if 1 <= t <= len(est) - 2]
    return float(np.mean(vals)) if vals else float("nan")


def score_meshes(X: np.ndarray, gt: np.ndarray, face_ids: list, score_frames, ref: int) -> dict:
    """One row of the table: visible-face surface / correspondence medians over the scored
    frames, the per-frame series, jitter, the correspondence drift and the consistency with
    frame ``ref`` (:func:`vhr.recon.sequence_metrics.consistency_errors_mm` on the face seen
    in every frame, the template's skin as the true surface)."""
    from vhr.recon.evaluate import score
    from vhr.recon.sequence_metrics import consistency_errors_mm, drift_per_100
    from vhr.subject.template import PARTS, load_template

    sc = [score(X[t], gt[t], face_ids[t], np.zeros(0, int)) for t in range(len(X))]
    corr = np.array([s.face_corr for s in sc])
    surf = np.array([s.face_median for s in sc])
    ids = functools.reduce(np.intersect1d, face_ids)     # seen in every frame
    sf = list(score_frames)
    tpl = load_template()
    cons = consistency_errors_mm(X, gt, tpl.faces[tpl.face_part == PARTS.index("skin")], int(ref), ids)
    return {"surface_mm": float(np.median(surf[sf])), "corr_mm": float(np.median(corr[sf])),
            "consistency_mm": float(np.median(cons[sf])),
            "jitter_mm": _jitter_at(X, gt, ids, sf), "drift_mm_per_100": drift_per_100(corr[sf], frames=sf),
            "series_corr": corr, "series_surface": surf, "series_consistency": cons}


def robust_procrustes(meshes: np.ndarray, template: np.ndarray, weights: np.ndarray, cut: float | None,
                      rounds: int = 3):
    """The Procrustes baseline (:func:`vhr.recon.sequence_pose.procrustes_baseline`) with the
    option phase 5 has: ``cut`` (m) re-weights the vertices by a Tukey biweight of their RMS
    distance from the mean head-frame shape, ``rounds`` times (None: plain Procrustes)."""
    from vhr.recon.pca import tukey_biweight
    from vhr.recon.sequence_pose import procrustes_baseline

    p = procrustes_baseline(meshes, template, weights)
    if cut is None:
        return p
    for _ in range(rounds - 1):
        H = p.to_head(meshes)
        dev = np.sqrt(np.square(H - H.mean(0)).sum(2).mean(0))
        _, rw = tukey_biweight(dev, cut)
        if np.count_nonzero(weights * rw) < 3:
            break
        p = procrustes_baseline(meshes, template, weights * rw)
    return p


def run(out_dir: str | Path, *, fast: bool = False, seed: int | None = None, sequence: str | None = None,
        frames: int | None = None, width: int | None = None, views: Sequence[int] | None = None,
        spp: int | None = None, cluster: str = "local", workers: int | None = None, retries: int = 2,
        tracking: bool = True, exact_template: bool = True,
        detail: Callable | None = None, show_progress: bool = True, printer=print) -> dict:
    """Simulate, reconstruct and score a performance (module docstring); returns the results.

    detail: phase 6, ``detail(textures (T, H, W, 3), template_index, gt_mm (T, H, W), mask
    (T, H, W), choose=, score=)`` returning an object with ``l1`` {"darker_is_deeper",
    "dark_is_deep", "zero"} (:func:`vhr.meso.sequence_detail.detail_sequence`); None skips it.
    exact_template: the oracle row (module docstring; one more phase-4 pass, kept under
    ``recon-<tag>/exact-template``).
    """
    from vhr.io.results import write_results
    from vhr.io.run_clock import RunClock
    from vhr.recon import sequence_metrics as sm
    from vhr.recon import sequence_pose as sp
    from vhr.recon.evaluate import regions
    from vhr.recon.performance import read_performance, write_performance
    from vhr.recon.sequence import (
        PHASE2,
        PHASE4,
        SequenceConfig,
        _save_npz,
        eye_directions,
        finish,
        from_template,
        pose_weights,
        run_sequence,
        track_sequence,
        views_in_every_frame,
    )
    from vhr.subject.template import PARTS, load_template

    base = dict(FAST if fast else FULL)
    changed = {}
    for k, v in (("seed", seed), ("sequence", sequence), ("frames", frames), ("width", width), ("views", views),
                 ("spp", spp)):
        if v is not None:
            if (tuple(v) if isinstance(v, (list, tuple)) else v) != base[k]:
                changed[k] = v
            base[k] = tuple(v) if isinstance(v, (list, tuple)) else v
    check(int(base["frames"]) >= 6, "recon evaluate-sequence", "frames", ">= 6 (choosing and scored frames)",
          base["frames"])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"seed{base['seed']}-{base['sequence']}-{base['frames']}f-{base['width']}"
    with RunClock(out / f"clock-{tag}.json") as clock:  # the time of every invocation, resumed ones too
        perf_dir = out / f"perf-{tag}"
        par = dict(cluster=cluster, workers=workers, retries=retries, show_progress=show_progress)
        printer(f"# performance {perf_dir}: {base['frames']} frames, {base['width']} px, "
                f"{'all 12' if base['views'] is None else len(base['views'])} views")
        t = time.perf_counter()
        write_performance(perf_dir, int(base["seed"]), base["sequence"], int(base["frames"]), width=int(base["width"]),
                          views=base["views"], spp=int(base["spp"]), texture_res=int(base["texture_res"]), **par)
        t_capture = time.perf_counter() - t
        perf = read_performance(perf_dir)
        T = perf.n_frames
        choose, score_f = split(T)
        rec = out / f"recon-{tag}"
        cfg = SequenceConfig()
        res = run_sequence(perf_dir, rec, cfg, **par)

        tpl = load_template()
        skin = tpl.vertex_part == PARTS.index("skin")
        gt = perf.ground_truth_vertices()
        face_ids = [regions(gt[i], perf.cameras)[0] for i in range(T)]

        # the gaze filter's sigma, chosen on the choosing frames
        X4, P4 = res.stages[PHASE4], res.stage_pivots[PHASE4]
        choice_rows = []
        fin = {}

        # pose weights (skin seen by >= k cameras in every frame, from the estimated meshes)
        views4 = res.phase4_views if res.phase4_views is not None else views_in_every_frame(X4, perf.cameras)
        views2 = res.phase2_views if res.phase2_views is not None else views_in_every_frame(res.stages[PHASE2],
                                                                                            perf.cameras)
        # the options both alignments reach (the phase-2 meshes the baseline aligns see no more cameras)
        k_options = tuple(sorted(set(pose_view_options(views4)) & set(pose_view_options(views2))))
        wts4 = {k: pose_weights(X4, perf.cameras, k, views=views4) for k in k_options}

        gaze_in = {PHASE4: None, PHASE2: eye_directions(res.stages[PHASE2], res.stage_pivots[PHASE2])}

        def attempt(k, cut, sigma, source=PHASE4):
            if (k, cut, sigma, source) not in fin:
                Xs, p5, _ = finish(X4, P4, res.personalized_head, SequenceConfig(
                    gaze_sigma_frames=sigma, rigid_cut=cut, pose_min_views=k, gaze_source=source), weights=wts4[k],
                    gaze=gaze_in[source])
                wd = eye_directions(Xs, p5.world_pivots if p5.world_pivots is not None else P4)
                pe = sm.pose_errors(p5.rotations, p5.translations, perf.rotations, perf.translations)
                fin[(k, cut, sigma, source)] = (Xs, p5, gaze_errors_deg(wd, perf), pe.rotation_deg)
            return fin[(k, cut, sigma, source)]

        ch = list(choose)
        pose_choice = {}
        for k in k_options:             # phase 5's pose weights and rigid cut by the rotation error on the choosing frames
            for cut in RIGID_CUTS:
                e = float(attempt(k, cut, 1.0)[3][ch].mean())
                pose_choice[(k, cut)] = e
                choice_rows.append({"setting": "pose_min_views, rigid_cut_m", "value": f"{k}, {cut}", "choose_error": e,
                                    "unit": "deg"})
        min_views, cut = min(pose_choice, key=pose_choice.get)
        gaze_choice = {}
        for src in (PHASE4, PHASE2):    # then the gaze's source and filter by the gaze error
            for s in GAZE_SIGMAS:
                e = float(attempt(min_views, cut, s, src)[2][ch].mean())
                gaze_choice[(src, s)] = e
                choice_rows.append({"setting": "gaze_source, gaze_sigma_frames", "value": f"{src}, {s}",
                                    "choose_error": e, "unit": "deg"})
        source, sigma = min(gaze_choice, key=gaze_choice.get)
        Xf, p5, gaze_err, _ = attempt(min_views, cut, sigma, source)
        gaze_rows = choice_rows
        printer(f"# phase 5: pose weights on skin seen by >= {min_views} cameras, rigid_cut {cut} m, gaze from {source}, "
                f"sigma {sigma} frames (chosen on frames {ch})")

        # baselines
        X2 = res.stages[PHASE2]
        w = skin.astype(np.float64)
        Yt = np.asarray(perf.template().vertices, np.float64)
        pro, pro_views, pro_w, pro_cut, best_e = None, None, None, None, np.inf
        for k in k_options:             # the baseline gets the same options, chosen the same way
            wk = pose_weights(X2, perf.cameras, k, views=views2)
            for c in RIGID_CUTS:
                p = robust_procrustes(X2, Yt, wk, c)
                e = float(sm.pose_errors(p.rotations, p.translations, perf.rotations,
                                         perf.translations).rotation_deg[ch].mean())
                choice_rows.append({"setting": "procrustes pose_min_views, rigid_cut_m", "value": f"{k}, {c}",
                                    "choose_error": e, "unit": "deg"})
                if e < best_e:
                    pro, pro_views, pro_w, pro_cut, best_e = p, k, wk, c, e
        # the rotation the meshes carry themselves (each frame's best rigid fit to the truth on the
        # pose vertices): how far their rigid part is turned before any alignment
        carried4 = float(sm.mesh_rotation_error_deg(X4, gt, perf.rotations, perf.translations,
                                                  wts4[min_views])[list(score_f)].mean())
        carried2 = float(sm.mesh_rotation_error_deg(X2, gt, perf.rotations, perf.translations,
                                                  pro_w)[list(score_f)].mean())
        # the alignments on the exact meshes: what the method reaches without reconstruction error
        exact = {}
        for c in (None, 0.003):
            ra = sp.phase3(gt, tpl.faces, Yt, weights=w, rigid_cut=c)
            pe = robust_procrustes(gt, Yt, w, c)
            exact[c] = (float(sm.pose_errors(ra.rotations, ra.translations, perf.rotations,
                                             perf.translations).rotation_deg[list(score_f)].mean()),
                        float(sm.pose_errors(pe.rotations, pe.translations, perf.rotations,
                                             perf.translations).rotation_deg[list(score_f)].mean()))
        # the floor the personalized template sets: phases 4-5 again from frame k's exact mesh
        exact_tpl = None
        if exact_template:
            k = int(res.template_index)
            em = _save_npz(rec / f"{EXACT}.npz", vertices=gt[k], eye_pivots=perf.eye_pivots[k], frame=k)
            Xe4, Pe4, sec_e = from_template(perf_dir, rec / EXACT, cfg.frame, k, em, rec / "phase3.npz", T,
                                            desc="oracle: frames from the exact personalized template", **par)
            Xe, pe5, _ = finish(Xe4, Pe4, res.personalized_head, SequenceConfig(
                gaze_sigma_frames=sigma, rigid_cut=cut, pose_min_views=min_views, gaze_source=source),
                cameras=perf.cameras, gaze=gaze_in[source])
            exact_tpl = (Xe, pe5, float(sec_e.sum() / max(T - 1, 1)))
        tracked = None
        t_track, t_track_frames = float("nan"), float("nan")
        if tracking:
            t = time.perf_counter()
            tracked = track_sequence(perf_dir, rec / "tracking", cfg.frame, first=rec / PHASE2 / perf.keys[0],
                                     show_progress=show_progress)
            t_track = time.perf_counter() - t
            t_track_frames = _marker_seconds(rec / "tracking")

        sf = list(score_f)

        def pose_row(R, Tt):
            pe = sm.pose_errors(R, Tt, perf.rotations, perf.translations)
            return {"rot_err_deg": float(pe.rotation_deg[sf].mean()), "trans_err_mm": float(pe.translation_mm[sf].mean()),
                    "series_rot": pe.rotation_deg}

        p3R, p3T = res.stage_poses["phase3"]
        poses = {"procrustes": pose_row(pro.rotations, pro.translations),
                 "phase3": pose_row(p3R, p3T), "phase5": pose_row(p5.rotations, p5.translations)}
        meshes = {"phase2": X2, "phase3": res.stages["phase3"], "phase4": X4, "phase5": Xf}
        if tracked is not None:
            meshes["tracking"] = tracked
        meshes[DEFAULTS_ROW] = res.vertices      # what vhr recon sequence gives without options
        poses[DEFAULTS_ROW] = pose_row(res.rotations, res.translations)
        if exact_tpl is not None:
            meshes[EXACT_ROW] = exact_tpl[0]
            poses[EXACT_ROW] = pose_row(exact_tpl[1].rotations, exact_tpl[1].translations)
        rows = {k: score_meshes(v, gt, face_ids, sf, res.template_index) for k, v in meshes.items()}
        pivots = p5.world_pivots if p5.world_pivots is not None else P4
        piv_drift = sm.pivot_drift_mm(pivots, perf.rotations, perf.translations)
        piv_drift2 = sm.pivot_drift_mm(res.stage_pivots[PHASE2], perf.rotations, perf.translations)

        # phase 6
        detail_row = None
        if detail is not None:
            detail_row = _phase6(perf, perf_dir, rec, Xf, pivots, res.template_index, choose, score_f, detail, par)

        sec2, sec4 = res.frame_seconds[PHASE2], res.frame_seconds[PHASE4]
        # one worker's compute per frame, from the seconds each frame's marker keeps (a resumed
        # run keeps its frames' own times; its wall time would count only what was left)
        seconds_per_frame = float(sec2.mean() + sec4.sum() / max(T - 1, 1)
                                  + (res.timings["phase3"] + res.timings["phase5"]) / T)
        wall = sum(res.timings.values()) / T
        summary = sm.SequenceScore(
            rot_err_deg=poses["phase5"]["rot_err_deg"], rot_err_procrustes_deg=poses["procrustes"]["rot_err_deg"],
            trans_err_mm=poses["phase5"]["trans_err_mm"], jitter_mm=rows["phase5"]["jitter_mm"],
            jitter_phase2_mm=rows["phase2"]["jitter_mm"], corr_err_mm=rows["phase5"]["corr_mm"],
            drift_mm_per_100=rows["phase5"]["drift_mm_per_100"],
            drift_tracking_mm_per_100=rows["tracking"]["drift_mm_per_100"] if tracked is not None else float("nan"),
            seconds_per_frame=seconds_per_frame, pivot_drift_mm=piv_drift)
        table = []
        for k, r in rows.items():
            p = poses.get(k, {})
            table.append({"method": k, "rot err (deg)": p.get("rot_err_deg", ""), "trans err (mm)": p.get("trans_err_mm", ""),
                          "surface (mm)": r["surface_mm"], "corr (mm)": r["corr_mm"],
                          "consistency (mm)": r["consistency_mm"], "jitter (mm)": r["jitter_mm"],
                          "corr drift (mm/100 f)": r["drift_mm_per_100"]})
        table.append({"method": "procrustes (phase-2 meshes)", "rot err (deg)": poses["procrustes"]["rot_err_deg"],
                      "trans err (mm)": poses["procrustes"]["trans_err_mm"], "surface (mm)": "", "corr (mm)": "",
                      "consistency (mm)": "", "jitter (mm)": "", "corr drift (mm/100 f)": ""})
        extra_rows = [{"quantity": "corr drift, phase 5: standard error of the slope (mm/100 f)",
                       "value": sm.drift_stderr_per_100(rows["phase5"]["series_corr"][sf], frames=sf)},
                      {"quantity": "eye-pivot drift, phase 5 (mm)", "value": piv_drift},
                      {"quantity": "eye-pivot drift, phase 2 (mm)", "value": piv_drift2},
                      {"quantity": "gaze error, phase 5, scored frames (deg)", "value": float(gaze_err[sf].mean())},
                      {"quantity": "true gaze angle from the head's forward axis, scored frames (deg; the error of "
                                   "'looking straight ahead')", "value": float(straight_gaze_deg(perf)[sf].mean())},
                      {"quantity": "gaze sigma chosen (frames)", "value": sigma},
                      {"quantity": "gaze source chosen", "value": source},
                      {"quantity": "gaze error, phase 2 eyes unsmoothed, scored frames (deg)",
                       "value": float(gaze_errors_deg(gaze_in[PHASE2], perf)[sf].mean())},
                      {"quantity": "phase-5 rigid cut chosen (m)", "value": cut},
                      {"quantity": "phase-5 pose weights chosen (skin seen by >= k cameras; 0: all skin)",
                       "value": min_views},
                      {"quantity": "pose-weight options tried (k)", "value": ", ".join(map(str, k_options))},
                      {"quantity": f"{DEFAULTS_ROW}: pose weights (k, 'auto') and rigid cut (m) of SequenceConfig()",
                       "value": f"{res.pose_min_views}, {cfg.rigid_cut}"},
                      {"quantity": "Procrustes rigid cut chosen (m)", "value": pro_cut},
                      {"quantity": "Procrustes pose weights chosen (k)", "value": pro_views},
                      {"quantity": "rotation error the phase-4 meshes carry (each frame's best rigid fit to its "
                                   "true mesh on phase 5's pose vertices, scored frames; deg)", "value": carried4},
                      {"quantity": "rotation error the phase-2 meshes carry (likewise, on Procrustes' pose vertices; "
                                   "deg)", "value": carried2},
                      {"quantity": "rotation error on the exact meshes, rotation alignment, no cut (deg)",
                       "value": exact[None][0]},
                      {"quantity": "rotation error on the exact meshes, Procrustes, no cut (deg)", "value": exact[None][1]},
                      {"quantity": "rotation error on the exact meshes, rotation alignment, 3 mm cut (deg)",
                       "value": exact[0.003][0]},
                      {"quantity": "rotation error on the exact meshes, Procrustes, 3 mm cut (deg)",
                       "value": exact[0.003][1]},
                      {"quantity": "personalized template frame", "value": int(res.template_index)},
                      {"quantity": "phase 2 seconds per frame (one worker, mean)", "value": float(sec2.mean())},
                      {"quantity": "phase 4 seconds per frame (one worker, mean)",
                       "value": float(sec4.sum() / max(T - 1, 1))},
                      {"quantity": "phases 2-5 seconds per frame (one worker)", "value": seconds_per_frame},
                      {"quantity": "phases 2-5 wall seconds per frame, this run's workers (resumed: only the rest)",
                       "value": wall},
                      {"quantity": "tracking baseline wall seconds (this run)", "value": t_track},
                      {"quantity": "tracking baseline seconds, its frames' own (from their markers; kept when "
                                   "resumed)", "value": t_track_frames},
                      {"quantity": "capture seconds (this run; 0 when resumed)", "value": t_capture}]
        if exact_tpl is not None:
            extra_rows.append({"quantity": f"{EXACT_ROW}: phase 4 seconds per frame (one worker, mean)",
                               "value": exact_tpl[2]})
        if detail_row is not None:
            extra_rows += [{"quantity": f"phase 6 L1 {k}, scored frames (mm)", "value": v}
                           for k, v in detail_row["l1"].items()]
        for r in table:
            printer("  ".join(f"{k}={_f(v)}" for k, v in r.items()))
        for r in extra_rows:
            printer(f"  {r['quantity']}: {_f(r['value'])}")
        name = "recon-sequence" + ("-fast" if fast else "") + "".join(f"-{k}" for k in sorted(changed))
        cmd = "vhr recon evaluate-sequence" + (" --fast" if fast else "") + "".join(
            f" --{k} {','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in sorted(changed.items()))
        split_txt = (f"subject seed {base['seed']}, sequence {base['sequence']!r}, {T} frames at {base['width']} px, "
                     f"{len(perf.cameras)} views, template seed 0; settings (phase-5 and Procrustes pose weights and rigid cuts, "
                     f"gaze source and sigma, phase-6 scales and the dark-is-deep baseline's) chosen on frames "
                     f"{list(choose)}, scored on the other {len(sf)} frames; landmarks: dlib, else the ground-truth "
                     "landmarks with 1 px noise (landmarks.json)")
        results = {"summary": summary.to_dict(), "table": table, "extra": extra_rows, "gaze_sigma": gaze_rows,
                   "choose": list(choose), "score": sf}
        notes = ("Rotation and translation: mean over the scored frames after the fixed head-frame transform is "
                 "removed; surface and correspondence: medians over the scored frames on the visible face; consistency: the "
                 "median distance of each vertex from the material point it sat on in the personalized template's "
                 "frame, followed on the true surface (a fixed sliding every frame inherits does not count); jitter: the "
                 "second difference in time of the error at the scored frames. More: "
                 + "; ".join(f"{r['quantity']} {_f(r['value'])}" for r in extra_rows) + ". Per-frame plots and a "
                 "looping side-by-side: report.html in the work folder.")
        write_results(name, out, command=cmd, split=split_txt, table=table, summary=summary.to_dict(),
                      config={**base, "cluster": cluster, "workers": workers, "tracking": tracking,
                              "exact_template": exact_template},
                      clock=clock, notes=notes,
                      extra={"more": extra_rows, "choices": gaze_rows,
                             "detail_params": None if detail_row is None else detail_row["params"]})
        _report(out, perf, rows, poses, Xf, p5, gt, table, extra_rows, choose)
        printer(summary.line())
        return results


def _f(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _phase6(perf, perf_dir, rec, Xf, pivots, k, choose, score_f, detail, par) -> dict:
    """Textures of every frame from the final meshes, the exact displacement of each frame's
    expression, and ``detail`` (phase 6) fitted on ``choose``, scored on ``score_f``."""
    from vhr.recon.frames_parallel import map_frames
    from vhr.recon.sequence import TextureJob, _digest, _fresh, _save_npz, read_texture
    from vhr.subject import make
    from vhr.subject.skin import surface_maps

    final = _save_npz(rec / "final-meshes.npz", vertices=Xf, eye_pivots=pivots)
    _fresh(rec / "textures", f"{_digest(final)} {TEXTURE_RES}")
    T = perf.n_frames
    map_frames(TextureJob(str(perf_dir), str(rec / "textures"), str(final), TEXTURE_RES), range(T),
               out_dir=rec / "textures", desc="phase 6: textures", **par)
    tex, seen = zip(*[read_texture(rec / "textures" / key) for key in perf.keys])
    sm = surface_maps(TEXTURE_RES)
    face = (sm.regions["face"] > 0.5) & sm.mask
    gt = np.stack([make(int(perf.seed), perf.expressions[i], TEXTURE_RES).skin.displacement_mm for i in range(T)])
    mask = np.stack(seen) & face[None]
    r = detail(np.stack(tex), int(k), gt, mask, choose=choose, score=score_f)
    return {"l1": dict(r.l1), "params": dict(vars(r.params))}


def _report(out: Path, perf, rows, poses, Xf, p5, gt, table, extra_rows, choose) -> None:
    from vhr.recon.sequence_report import series_figure, side_by_side_gif, write_page
    from vhr.subject.template import load_template

    img = out / "img"
    img.mkdir(exist_ok=True)
    t = perf.times
    marks = np.isin(np.arange(perf.n_frames), choose)
    figs = [series_figure(img / "corr.png", t, {k: r["series_corr"] for k, r in rows.items()},
                          "correspondence error, visible face (median)", "mm", marks),
            series_figure(img / "consistency.png", t, {k: r["series_consistency"] for k, r in rows.items()},
                          "consistency with the personalized template's frame (median)", "mm", marks),
            series_figure(img / "surface.png", t, {k: r["series_surface"] for k, r in rows.items()},
                          "surface error, visible face (median)", "mm", marks),
            series_figure(img / "rotation.png", t, {k: p["series_rot"] for k, p in poses.items()},
                          "rigid rotation error", "degrees", marks)]
    corr = np.linalg.norm(Xf - gt, axis=-1) * 1e3
    figs.append(side_by_side_gif(img / "loop.gif", Xf, load_template().faces, p5.rotations, p5.translations,
                                 ground_truth=gt, corr_mm=corr))
    write_page(out, "vhr recon evaluate-sequence", {"methods (scored frames)": table, "more": extra_rows}, figs,
               notes="Dots mark the frames that chose the settings; the others are only scored.")
