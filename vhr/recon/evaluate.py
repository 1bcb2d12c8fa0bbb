"""``vhr recon evaluate``: simulated captures, reconstruction, scores against exact geometry.

The template is the base identity (seed 0, neutral) with its own multi-view images; the
targets are other identities (seeds 1, 2, 3 ...) with the expressions neutral, smile and
jaw-open (:data:`vhr.subject.PRESETS`), rendered by :func:`vhr.recon.captures.write_captures`
(the ``mvs-12`` rig, flat blue light in its uniform-environment limit for low Monte Carlo
noise, see :func:`vhr.recon.captures.render_views`; monochrome). Scores, in millimetres
(:mod:`vhr.recon.metrics`), per stage: after the landmarks only, after coarse warping
(seed 3.3.1 and 3.4), after the inverse-rendering refinement (:mod:`vhr.recon.inverse`):

- geometric error: distance from each reconstructed skin vertex to the ground-truth skin
  surface (exact point-triangle distance), median and 90th percentile;
- correspondence error: ``|x_i - x_i^gt|`` for the same vertex i (one topology);
- a baseline: Mitsuba inverse rendering with LargeSteps alone from the landmark fit for the
  same wall time (:func:`vhr.recon.inverse.largesteps_baseline`, stage "baseline-ls"; with the
  gradient capture's normal fit, the same fit from the landmark fit, stage "baseline-nf");
- both on the visible face (skin vertices seen by >= 2 cameras in the ground truth and in
  front of the ears, ``z > 0``) and on the back of the head (skin vertices seen by no
  camera).

``capture="gradients"`` (``--capture gradients``, issue 17) also renders each frame's polarized
spherical-gradient capture (:func:`vhr.render.polarized.write_polarized_captures`, the same
cameras, cached in ``<frame>/polarized-<arrangement>``) and refines the warped mesh against its
cross-polarized images: by default (``gradient_method="normals"``) by fitting the mesh to the
capture's photometric normals (:func:`vhr.recon.inverse.refine_normals`, :data:`NORMAL_FIT`),
or (``"render"``) by differentiable rendering (:func:`vhr.recon.inverse.refine_gradients`,
:data:`GRADIENT_REFINE`); the baseline gets the same capture and the same refinement from the
landmark fit. With
``final_stage="refined"`` a refinement that fails is an error (no fallback to the warped
stage) and the last line gains ``warped_median_mm=<x> warped_p90_mm=<y>``.

The last printed line is ``median_err_mm=<x> p90_err_mm=<y> corr_err_mm=<z>
landmark_only_mm=<w> seconds=<s>``: the visible-face numbers of the final stage (median
over all vertices of all frames; corr is the median correspondence error), the median
visible-face geometric error after the landmarks only, and the mean reconstruction time
per frame. Before it the run writes ``results.json``, its section of ``docs/results.md``
(:func:`vhr.io.results.write_results`; ``recon``, ``recon-fast``, with a suffix per
changed setting) and ``report.html`` (:mod:`vhr.recon.report`). Landmarks come from dlib
when it is installed; frames where dlib finds no face in two views use the ground-truth
landmark vertices projected with 1 px (at 512 px) of seeded Gaussian noise, written to
the capture's landmarks.json (reported per frame).
"""

from __future__ import annotations

import json
import logging
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from vhr.errors import check
from vhr.io.results import write_results
from vhr.recon.inverse import (
    NormalFitConfig,
    RefineConfig,
    largesteps_baseline,
    refine,
    refine_gradients,
    refine_normals,
    region_masks,
)
from vhr.recon.metrics import vertex_errors_mm

log = logging.getLogger(__name__)

FULL = dict(seeds=(1, 2, 3), expressions=("neutral", "smile", "jaw-open"), width=512, views=None, spp=64)
FAST = dict(seeds=(3,), expressions=("smile",), width=256, views=(1, 2, 3, 4, 8, 9), spp=64)


@dataclass(frozen=True, eq=False)
class FrameScore:
    """Scores of one stage of one frame, millimetres: face_median, face_p90, face_corr (median),
    back_median, back_corr; plus the per-vertex arrays face_err, face_corr_all (N,)."""

    face_median: float
    face_p90: float
    face_corr: float
    back_median: float
    back_corr: float
    face_err: np.ndarray = field(repr=False)
    face_corr_all: np.ndarray = field(repr=False)


def regions(gt: np.ndarray, cameras) -> tuple[np.ndarray, np.ndarray]:
    """(face ids, back ids) of skin vertices: seen by >= 2 cameras with z > 0 / seen by none."""
    from vhr.recon.update import view_states
    from vhr.subject.template import PARTS, load_template

    tpl = load_template()
    skin = tpl.vertex_part == PARTS.index("skin")
    sf = tpl.faces[tpl.face_part <= PARTS.index("mouth")]
    st = view_states(cameras, gt, tpl.faces, sf)
    seen = np.sum([s.facing > 0 for s in st], axis=0)
    face = np.flatnonzero(skin & (seen >= 2) & (gt[:, 2] > 0))
    back = np.flatnonzero(skin & (seen == 0))
    return face, back


def score(X: np.ndarray, gt: np.ndarray, face: np.ndarray, back: np.ndarray) -> FrameScore:
    """:class:`FrameScore` of the estimate X (V, 3) against the ground truth gt (V, 3): the
    template's skin surface, the ``face`` and ``back`` vertex ids of :func:`regions`."""
    from vhr.subject.template import PARTS, load_template

    tpl = load_template()
    sf = tpl.faces[tpl.face_part == PARTS.index("skin")]
    ef, cf = vertex_errors_mm(X, gt, sf, face)
    eb, cb = vertex_errors_mm(X, gt, sf, back) if len(back) else (np.array([np.nan]), np.array([np.nan]))
    return FrameScore(float(np.median(ef)), float(np.percentile(ef, 90)), float(np.median(cf)),
                      float(np.median(eb)), float(np.median(cb)), ef, cf)


def face_masks(vertices: np.ndarray, cameras) -> list[np.ndarray]:
    """:func:`vhr.recon.inverse.region_masks` of the estimate's own face (:func:`regions` of
    ``vertices``: skin seen by >= 2 views, in front of the ears)."""
    from vhr.subject.template import load_template

    face, _ = regions(vertices, cameras)
    reg = np.zeros(len(vertices), bool)
    reg[face] = True
    return region_masks(vertices, load_template().faces, cameras, reg)


def write_stages(path: Path, stages: dict, gt: np.ndarray, face: np.ndarray, back: np.ndarray,
                 scores: dict) -> None:
    """Keep a frame's meshes (nothing lost): ``recon.npz`` with every stage's (V, 3) vertices
    in metres (``stage_<name>``), the ground truth, the template's faces, the face / back
    vertex ids and each stage's per-vertex face errors (mm: ``err_<name>``, ``corr_<name>``,
    in the order of ``face``); written atomically."""
    from vhr.io.atomic import atomic_path
    from vhr.subject.template import load_template

    arrays = {f"stage_{k}": np.asarray(v, np.float64) for k, v in stages.items()}
    arrays.update({f"err_{k}": v.face_err for k, v in scores.items()})
    arrays.update({f"corr_{k}": v.face_corr_all for k, v in scores.items()})
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, ground_truth=np.asarray(gt, np.float64), faces=load_template().faces,
                                face_ids=face, back_ids=back, **arrays)


def oracle_landmarks(gt: np.ndarray, cameras, rng: np.random.Generator, noise_px_512: float = 1.0) -> np.ndarray:
    """(C, 68, 2) ground-truth landmark vertices projected into each view plus Gaussian noise."""
    from vhr.subject.landmarks import landmark_ids

    L = gt[landmark_ids()]
    out = []
    for c in cameras:
        p = c.project(L)
        out.append(p + rng.normal(0.0, noise_px_512 * c.sensor_size[0] / 512.0, p.shape))
    return np.stack(out)


DEFAULTS = dict(refine_budget_s=60.0, landmarks="auto", iterations=5, polish=4, dense_grid=0, baseline=True,
                final_stage="warped", refine_mask=True, capture="flat", polarization="ghosh2011",
                gradient_method="normals")
CAPTURES = ("flat", "gradients")
#: How ``--capture gradients`` refines: "normals" (:func:`vhr.recon.inverse.refine_normals`) or
#: "render" (:func:`vhr.recon.inverse.refine_gradients`, differentiable rendering).
GRADIENT_METHODS = ("normals", "render")
#: LED polarizer arrangements of the gradient capture (of :data:`vhr.render.polarized.ARRANGEMENTS`)
POLARIZATIONS = ("ghosh2011", "ma2007")
#: The gradient refinement's settings (``--capture gradients``), chosen on the development frames
#: (seeds 8 and 9, smile and jaw-open, ``--fast`` rig; docs/recon.md), never on scored frames.
GRADIENT_REFINE = RefineConfig(iterations=400, lr=1e-4, lambda_=5.0, spp=16, adam_uniform=True, integrator="prb",
                               views_per_iter=None, max_width=128, pyramid=None, gradient_loss="ratio")
#: The normal fit's settings (``--capture gradients``, the default ``--gradient-refine normals``):
#: :class:`vhr.recon.inverse.NormalFitConfig`'s defaults, chosen on the same development frames.
NORMAL_FIT = NormalFitConfig()
#: Samples per pixel and sampler of the polarized gradient capture (as ``vhr recon scan-evaluate``'s).
GRADIENT_SPP = 16
GRADIENT_SAMPLER = "multijitter"
_FLAGS = dict(seeds="--seeds", expressions="--expressions", width="--width", views="--views", spp="--spp",
              refine_budget_s="--refine-budget", landmarks="--landmarks", iterations="--iterations",
              polish="--polish", dense_grid="--dense-grid", final_stage="--final", capture="--capture",
              polarization="--polarization", gradient_method="--gradient-refine")


def _as_list(v):
    return list(v) if isinstance(v, (list, tuple)) else v


def gradient_capture(folder: Path, subject, cameras, seed: int, arrangement: str = "ghosh2011",
                     show_progress: bool = True) -> tuple[dict, float]:
    """(cross/parallel pairs of :func:`vhr.render.polarized.read_polarized_pairs`, render seconds
    (0 when reused)): the subject's polarized gradient capture with ``cameras`` and the LED
    polarizer ``arrangement`` (:data:`vhr.render.polarized.ARRANGEMENTS`: "ghosh2011", one
    lighting state per pattern for all cameras; "ma2007", each camera under its own polarizer
    pattern, i.e. one capture per camera on a real stage), rendered into ``folder`` unless its
    capture.json records the same cameras, samples, seed and arrangement."""
    from vhr.recon.captures import DEFAULT_STAGE
    from vhr.render.polarized import (
        PolarizedSettings,
        read_polarized_pairs,
        write_polarized_captures,
    )
    from vhr.stage.presets import load_stage

    key = {"views": [c.name for c in cameras], "size": [[int(c.width), int(c.height)] for c in cameras],
           "spp": GRADIENT_SPP, "sampler": GRADIENT_SAMPLER, "seed": int(seed), "stage": DEFAULT_STAGE,
           "arrangement": arrangement}
    man = folder / "capture.json"
    if man.is_file():
        try:
            if json.loads(man.read_text()).get("subject", {}).get("recon_eval_key") == key:
                return read_polarized_pairs(folder), 0.0
        except (OSError, ValueError) as exc:    # a damaged manifest: the capture is rendered again
            log.warning("%s: capture.json unreadable (%s); rendering the gradient capture again", folder, exc)
    t0 = time.perf_counter()
    write_polarized_captures(folder, subject.render_parts(), load_stage(DEFAULT_STAGE), cameras,
                             PolarizedSettings(spp=GRADIENT_SPP, seed=int(seed), sampler=GRADIENT_SAMPLER,
                                               arrangement=arrangement),
                             subject_info={"recon_eval_key": key}, show_progress=show_progress)
    return read_polarized_pairs(folder), time.perf_counter() - t0


def _refine_stage(v0: np.ndarray, budget: float | None, cap, pairs: dict | None, tmpl, dome, still: np.ndarray,
                  refine_mask: bool, show_progress: bool, unbounded: bool = False, gradient_method: str = "normals"):
    """One refinement of ``v0``: against the gradient capture's ``pairs``, by the normal fit
    (``gradient_method="normals"``: :func:`vhr.recon.inverse.refine_normals`, :data:`NORMAL_FIT`,
    its own iterations, no budget) or for ``budget`` seconds by differentiable rendering
    (``"render"``: :func:`vhr.recon.inverse.refine_gradients`, :data:`GRADIENT_REFINE`;
    ``unbounded``: as many iterations as the budget allows, the baseline), or, when ``pairs`` is
    None, against the flat-lit images (:func:`vhr.recon.inverse.refine`)."""
    from vhr.stage import patterns as P

    if pairs is not None and gradient_method == "normals":
        return refine_normals(v0, tmpl.faces, cap.cameras, pairs, NORMAL_FIT, fixed=still, region=~still,
                              progress=show_progress)

    m = face_masks(v0, cap.cameras) if refine_mask else None
    if pairs is not None:
        cfg = replace(GRADIENT_REFINE, time_budget_s=budget)
        if unbounded:
            cfg = replace(cfg, iterations=100000)
        return refine_gradients(v0, tmpl.faces, cap.cameras, pairs, dome, cfg, fixed=still, masks=m,
                                progress=show_progress)
    return refine(v0, tmpl.faces, cap.cameras, cap.images, dome, P.flat(dome, "blue"),
                  RefineConfig(time_budget_s=budget), fixed=still, progress=show_progress, masks=m)


def _flag_value(v) -> str:
    return ",".join(str(x) for x in v) if isinstance(v, (list, tuple)) else f"{v:g}" if isinstance(v, float) else str(v)


def run_identity(fast: bool, changed: dict) -> tuple[str, str]:
    """(results section name, reproducing command line) of a run with the settings ``changed``
    (name -> value, those that differ from ``--fast``'s or the default configuration)."""
    name = "recon-fast" if fast else "recon"
    cmd = ["vhr recon evaluate"] + (["--fast"] if fast else [])
    for k, v in changed.items():
        if k == "baseline":
            name += "-no-baseline"
            cmd.append("--no-baseline")
        elif k == "refine_mask":
            name += "-unmasked"
            cmd.append("--refine-unmasked")
        else:
            val = _flag_value(v)
            name += "-" + _FLAGS[k][2:] + "-" + re.sub(r"[^A-Za-z0-9_.]+", "_", val)
            cmd.append(f"{_FLAGS[k]} {val}")
    return name, " ".join(cmd)


def run(out_dir: str | Path, *, fast: bool = False, seeds: Sequence[int] | None = None,
        expressions: Sequence[str] | None = None, width: int | None = None, views: Sequence[int] | None = None,
        spp: int | None = None, refine_budget_s: float | None = 60.0, landmarks: str = "auto",
        iterations: int = 5, polish: int = 4, dense_grid: int = 0, baseline: bool = True, final_stage: str = "warped",
        refine_mask: bool = True, capture: str = "flat", polarization: str = "ghosh2011",
        gradient_method: str = "normals", show_progress: bool = True, printer=print) -> dict:
    """Render, reconstruct and score; returns the results dict (``summary``, ``frames``).

    Writes ``<out>/results.json`` and the run's section of ``docs/results.md``
    (:func:`vhr.io.results.write_results`), each frame's meshes to
    ``<out>/seed<s>-<expression>-<width>/recon.npz`` (:func:`write_stages`) and error maps to
    ``<out>/report.html`` (:func:`vhr.recon.report.write_report`); prints a line per frame,
    the table, and the ``key=value`` line last.

    final_stage: the stage the last line reports, "warped" (default) or "refined". The
    refinement is scored as its own row either way; it is not the default output because on
    the pipeline's frames it makes the visible face worse (docs/recon.md, docs/results.md).

    landmarks: "auto" (dlib, falling back to the noisy ground-truth points where dlib finds
    a face in fewer than 2 views), "dlib", or "oracle" (always the noisy ground truth).

    refine_mask: the refinement and the baseline score only the pixels of the estimate's
    own well-seen face, away from silhouettes (:func:`vhr.recon.inverse.region_masks`;
    no ground truth involved). Without it the loss is the silhouettes' and the face
    follows them.

    capture: "flat" (the refinement and the baseline use the flat-lit images) or
    "gradients" (both use the polarized gradient capture, module docstring).
    polarization: the gradient capture's LED polarizers, "ghosh2011" (multi-view, one lighting
    state per pattern; its cross images keep part of the specular reflection away from the
    camera's horizon and vertical plane) or "ma2007" (exact for each camera: each camera's
    pairs under its own polarizer pattern, one capture per camera on a real stage).
    gradient_method: how ``capture="gradients"`` refines, "normals" (the mesh fitted to the
    capture's photometric normals, seconds) or "render" (differentiable rendering for
    ``refine_budget_s``); the baseline uses the same method from the landmark fit.
    """
    import vhr.subject as S
    from vhr.recon.captures import read_captures, read_template, write_captures
    from vhr.recon.pipeline import PipelineConfig, reconstruct
    from vhr.recon.report import write_report
    from vhr.stage import patterns as P
    from vhr.stage.presets import load_rig, load_stage
    from vhr.subject.template import load_template

    t_run = time.perf_counter()
    check(final_stage in ("warped", "refined"), "recon.evaluate.run()", "final_stage", "'warped' or 'refined'",
          final_stage)
    check(capture in CAPTURES, "recon evaluate", "capture", f"one of {CAPTURES}", capture)
    check(polarization in POLARIZATIONS, "recon evaluate", "polarization", f"one of {POLARIZATIONS}", polarization)
    check(gradient_method in GRADIENT_METHODS, "recon evaluate", "gradient_refine", f"one of {GRADIENT_METHODS}",
          gradient_method)
    check(gradient_method == "normals" or capture == "gradients", "recon evaluate", "gradient_refine",
          "'normals' unless --capture gradients (it picks the gradient capture's refinement)", gradient_method)
    check(refine_mask or capture == "flat" or gradient_method == "render", "recon evaluate", "refine_unmasked",
          "off with the normal fit (it keeps away from silhouettes by its own z-buffers); use it with "
          "--gradient-refine render", "on")
    check(polarization == "ghosh2011" or capture == "gradients", "recon evaluate", "polarization",
          "'ghosh2011' unless --capture gradients (only the gradient capture is polarized)", polarization)
    check(capture == "flat" or refine_budget_s is None or refine_budget_s > 0, "recon evaluate", "refine_budget",
          "> 0 with --capture gradients (the gradient capture is only used by the refinement)", refine_budget_s)
    check(final_stage == "warped" or refine_budget_s is None or refine_budget_s > 0, "recon evaluate",
          "refine_budget", "> 0 with --final refined", refine_budget_s)
    base = dict(FAST if fast else FULL)
    changed = {}
    for k, v in (("seeds", seeds), ("expressions", expressions), ("width", width), ("views", views), ("spp", spp)):
        if v is not None:
            if _as_list(v) != _as_list(base[k]):
                changed[k] = v
            base[k] = v
    settings = dict(refine_budget_s=refine_budget_s, landmarks=landmarks, iterations=iterations, polish=polish,
                    dense_grid=dense_grid, baseline=baseline, final_stage=final_stage, refine_mask=refine_mask,
                    capture=capture, polarization=polarization, gradient_method=gradient_method)
    changed.update({k: v for k, v in settings.items() if v != DEFAULTS[k]})
    check(landmarks in ("auto", "dlib", "oracle"), "recon evaluate", "landmarks", "'auto', 'dlib' or 'oracle'",
          landmarks)
    pcfg = PipelineConfig(iterations=int(iterations), polish=int(polish), dense_grid=int(dense_grid),
                          landmarks="file" if landmarks == "oracle" else landmarks)
    for e in base["expressions"]:
        check(e in S.PRESETS, "recon evaluate", "expressions", f"names in {sorted(S.PRESETS)}", e)
    check(all(int(s) >= 1 for s in base["seeds"]), "recon evaluate", "seeds",
          "target seeds >= 1 (seed 0 is the template)", list(base["seeds"]))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    W = int(base["width"])
    tdir = out / f"template-{W}"
    if not (tdir / "template.npz").is_file():
        write_captures(tdir, S.make(0, "neutral", 1024), width=W, views=base["views"], spp=base["spp"],
                       template=True, seed=100, light="uniform", show_progress=show_progress)
    template = read_template(tdir)
    rows = []
    capture_secs: list[float] = []
    for s in base["seeds"]:
        for e in base["expressions"]:
            subj = S.make(int(s), e, 1024)
            cdir = out / f"seed{s}-{e}-{W}"
            cams = [c for c in load_rig("mvs-12", width=W)]
            if base["views"] is not None:
                cams = [cams[i] for i in base["views"]]
            rng = np.random.default_rng([int(s), sum(map(ord, e)), W])
            if not (cdir / "ground_truth.npz").is_file():
                write_captures(cdir, subj, width=W, views=base["views"], spp=base["spp"], seed=1000 + int(s),
                               landmarks2d=oracle_landmarks(subj.vertices, cams, rng), light="uniform",
                               show_progress=show_progress)
            cap = read_captures(cdir)
            t = time.perf_counter()
            res = reconstruct(cap, template, pcfg, show_progress=show_progress)
            secs = time.perf_counter() - t
            secs_pipe = secs
            stages = {"landmarks": res.stages["landmarks"], "warped": res.vertices}
            if refine_budget_s is None or refine_budget_s > 0:
                dome = load_stage("capture-sphere")
                tmpl = load_template()
                # only the skin moves: eyes, teeth and tongue keep the warped pose (seed 3.4.5
                # treats the eyes separately; the photometric loss has no hold on the mouth's inside)
                still = tmpl.non_skin
                pairs = None
                if capture == "gradients":
                    pairs, secs_cap = gradient_capture(cdir / f"polarized-{polarization}", subj, cap.cameras,
                                                       seed=2000 + int(s), arrangement=polarization,
                                                       show_progress=show_progress)
                    capture_secs.append(secs_cap)
                tr = time.perf_counter()
                try:
                    rr = _refine_stage(res.vertices, refine_budget_s, cap, pairs, tmpl, dome, still, refine_mask,
                                       show_progress, gradient_method=gradient_method)
                    stages["refined"] = np.asarray(rr.vertices, np.float64)
                except Exception as exc:  # noqa: BLE001 - scored as missing, unless it is the final stage
                    if final_stage == "refined":
                        raise RuntimeError(f"recon evaluate: the refinement of seed {s} {e} failed "
                                           f"({type(exc).__name__}: {exc}); --final refined does not fall back "
                                           "to the warped stage") from exc
                    printer(f"# refine failed: {type(exc).__name__}: {exc}")
                secs += time.perf_counter() - tr
                if baseline:
                    try:   # the same refinement alone from the landmark fit, for the pipeline's whole time
                        if pairs is not None:
                            rb = _refine_stage(res.stages["landmarks"], max(secs, 1.0), cap, pairs, tmpl, dome,
                                               still, refine_mask, show_progress, unbounded=True,
                                               gradient_method=gradient_method)
                        else:
                            lm_masks = face_masks(res.stages["landmarks"], cap.cameras) if refine_mask else None
                            rb = largesteps_baseline(res.stages["landmarks"], tmpl.faces, cap.cameras,
                                                     cap.images, dome, P.flat(dome, "blue"), max(secs, 1.0),
                                                     RefineConfig(), fixed=still, progress=show_progress,
                                                     masks=lm_masks)
                        # the normal fit alone from the landmarks is no LargeSteps run: its own name
                        bname = "baseline-nf" if pairs is not None and gradient_method == "normals" else "baseline-ls"
                        stages[bname] = np.asarray(rb.vertices, np.float64)
                    except Exception as exc:  # noqa: BLE001
                        printer(f"# largesteps baseline failed: {type(exc).__name__}: {exc}")
            gt = cap.ground_truth
            face, back = regions(gt, cap.cameras)
            sc = {k: score(v, gt, face, back) for k, v in stages.items()}
            write_stages(cdir / "recon.npz", stages, gt, face, back, sc)
            rows.append(dict(seed=int(s), expression=e, seconds=secs, seconds_pipeline=secs_pipe,
                             seconds_refine=secs - secs_pipe, landmark_source=res.landmark_source,
                             timings=res.timings, scores=sc))
            printer(f"# seed {s} {e}: " + " ".join(f"{k}={v.face_median:.3f}/{v.face_corr:.3f}" for k, v in sc.items())
                    + f" ({secs:.0f} s, landmarks {res.landmark_source})")
    if final_stage == "refined" and not all("refined" in r["scores"] for r in rows):
        raise RuntimeError("recon evaluate: --final refined but a frame has no refined stage")
    final = final_stage if all(final_stage in r["scores"] for r in rows) else "warped"
    # seconds: the reconstruction per frame up to the final stage (not the baseline)
    for r in rows:
        r["seconds"] = r["seconds_pipeline"] + (r["seconds_refine"] if final == "refined" else 0.0)
    hdr = f"{'frame':<22}{'stage':<11}{'face med':>9}{'face p90':>9}{'face corr':>10}{'back med':>9}{'back corr':>10}"
    printer(hdr)
    table = []
    for r in rows:
        for k, v in r["scores"].items():
            printer(f"{'seed%d %s' % (r['seed'], r['expression']):<22}{k:<11}{v.face_median:>9.3f}{v.face_p90:>9.3f}"
                    f"{v.face_corr:>10.3f}{v.back_median:>9.3f}{v.back_corr:>10.3f}")
            table.append({"frame": f"seed{r['seed']} {r['expression']}", "stage": k, "face med": v.face_median,
                          "face p90": v.face_p90, "face corr": v.face_corr, "back med": v.back_median,
                          "back corr": v.back_corr})

    def pooled(stage):
        e = np.concatenate([r["scores"][stage].face_err for r in rows])
        c = np.concatenate([r["scores"][stage].face_corr_all for r in rows])
        return float(np.median(e)), float(np.percentile(e, 90)), float(np.median(c))

    med, p90, corr = pooled(final)
    lm = pooled("landmarks")[0]
    secs = float(np.mean([r["seconds"] for r in rows]))
    config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in base.items()}
    summary = dict(median_err_mm=med, p90_err_mm=p90, corr_err_mm=corr, landmark_only_mm=lm, seconds=secs,
                   final_stage=final, landmarks=landmarks, config=config)
    frames = [dict(seed=r["seed"], expression=r["expression"], seconds=r["seconds"],
                   landmark_source=r["landmark_source"], timings=r["timings"],
                   scores={k: {a: getattr(v, a) for a in ("face_median", "face_p90", "face_corr", "back_median",
                                                          "back_corr")} for k, v in r["scores"].items()})
              for r in rows]
    results = dict(summary=summary, frames=frames)
    report = write_report(out, results)
    line = (f"median_err_mm={med:.3f} p90_err_mm={p90:.3f} corr_err_mm={corr:.3f} landmark_only_mm={lm:.3f} "
            f"seconds={secs:.1f}")
    key = dict(median_err_mm=round(med, 3), p90_err_mm=round(p90, 3), corr_err_mm=round(corr, 3),
               landmark_only_mm=round(lm, 3), seconds=round(secs, 1))
    better = None
    if all("refined" in r["scores"] for r in rows):
        better = sum(1 for r in rows if r["scores"]["refined"].face_median < r["scores"]["warped"].face_median
                     and r["scores"]["refined"].face_p90 < r["scores"]["warped"].face_p90)
        summary.update(refined_better_frames=better, frames_scored=len(rows),
                       refine_seconds=float(np.mean([r["seconds_refine"] for r in rows])))
        printer(f"# refined better than warped in face median and p90 on {better} of {len(rows)} frames; "
                f"refinement {summary['refine_seconds']:.0f} s per frame"
                + (f", gradient capture {np.mean(capture_secs):.0f} s per frame"
                   + (" (reused from the work folder where 0)" if min(capture_secs) == 0 else "")
                   if capture_secs else ""))
    if final == "refined":
        wm, wp, _ = pooled("warped")
        line += f" warped_median_mm={wm:.3f} warped_p90_mm={wp:.3f}"
        key.update(warped_median_mm=round(wm, 3), warped_p90_mm=round(wp, 3))
    name, command = run_identity(fast, changed)
    # the key line's values at its printed precision (its format is older than vhr.io.results.key_line)
    write_results(name, out, command=command, split=_split(base), table=table,
                  summary=key,
                  config=dict(config, **settings, final_stage_scored=final,
                              **({("normal_fit" if gradient_method == "normals" else "gradient_refine"):
                                  repr(NORMAL_FIT if gradient_method == "normals" else GRADIENT_REFINE),
                                  "gradient_spp": GRADIENT_SPP,
                                  "gradient_sampler": GRADIENT_SAMPLER} if capture == "gradients" else {})), seconds=time.perf_counter() - t_run,
                  notes="Millimetres on the visible face (skin seen by >= 2 cameras, in front of the ears); "
                        "back: skin seen by no camera. Per-vertex error maps: report.html in the work folder.",
                  extra=dict(frames=frames, final_stage=final, landmarks=landmarks, refined_better_frames=better,
                             capture_seconds=capture_secs))
    printer(f"report: {report}  results: {out / 'results.json'}")
    printer(line)
    return results


def _split(base: dict) -> str:
    """The evaluation's split: nothing is trained; the reference, the frames the settings were
    chosen on (:mod:`vhr.recon.pipeline`), and the scored frames."""
    views = "all 12" if base["views"] is None else ",".join(str(v) for v in base["views"])
    return (f"reference: seed 0 neutral (its own views); settings chosen on development frames seeds 8 and 9 "
            f"(smile, jaw-open), not scored; scored: seeds {','.join(str(s) for s in base['seeds'])} x "
            f"{','.join(base['expressions'])}, mvs-12 views {views}, {int(base['width'])} px")
