"""Eyeball update of the warping loop (seed 3.4.5), on :mod:`vhr.recon.eyes`.

Per eye: the eyeball is rigid. Its rotation and a first position come from the closest
rigid transform onto the flow-updated eyeball vertices (:func:`vhr.recon.eyes.fit_eyeball`,
confidence-weighted) when enough of them have confident cues, otherwise from the rigid
motion of the surrounding socket (the eyelid ring of skin vertices). The pivot is then
refined by the socket distance constraints and the eyelid barrier
``f(a, b) = (a - b)^2 exp(10 (b - a))`` (:func:`vhr.recon.eyes.fit_eye_pivots`, nonlinear
least squares) against the regularised skin, and the eyeball is moved to that pivot.
Finally, as the seed does "after the eye pivots are computed", the eyeball turns about its
pivot so that the pupil points at the centroid of the flow-updated iris vertices
(:func:`vhr.recon.eyes.point_pupil`), when enough iris vertices have confident cues: the
white sclera gives flow little to hold, so the rigid fit alone leaves the gaze to the
sclera's noise. The 3 x 3 median filter of the eye region is applied to the images before
flow (:func:`vhr.recon.update.median_eye_region`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.recon.eyes import EyeConstraints, fit_eye_pivots, fit_eyeball, point_pupil
from vhr.recon.pca import procrustes


def iris_ids() -> tuple[np.ndarray, np.ndarray]:
    """Per eye (left, right), the template's iris vertex ids: the front of the eyeball, within
    about 37 degrees of +Z (its rest gaze) about the eyeball's centre."""
    from vhr.subject.template import PARTS, load_template

    t = load_template()
    out = []
    for name in ("eye-l", "eye-r"):
        vid = np.flatnonzero(t.vertex_part == PARTS.index(name))
        p = t.vertices[vid]
        d = p - p.mean(0)
        out.append(vid[d[:, 2] > 0.8 * np.abs(d).max()])
    return out[0], out[1]


@dataclass(frozen=True)
class EyeConfig:
    """min_cues: confident eyeball vertices needed for the flow-based rigid fit; min_conf:
    confidence that counts as confident; socket_margin_m: skin vertices within the eyeball
    radius plus this margin of the rest pivot form the socket; lid_clearance_m: minimum lid
    thickness in the barrier distance; min_iris_cues: confident iris vertices needed to
    point the pupil (0: never, the rigid fit's rotation is kept)."""

    min_cues: int = 30
    min_iris_cues: int = 8
    min_conf: float = 0.05
    socket_margin_m: float = 0.006
    lid_clearance_m: float = 0.0005


@dataclass(frozen=True, eq=False)
class EyeModel:
    """The rest (registered template) eyes: ids (2,) arrays of eyeball vertex ids (sorted);
    iris (2,) arrays of their iris vertex ids (:func:`iris_ids`); pivots (2, 3); radii (2,);
    socket (2,) arrays of skin vertex ids; socket_dist (2,) arrays of rest distances."""

    ids: tuple
    iris: tuple
    pivots: np.ndarray
    radii: np.ndarray
    socket: tuple
    socket_dist: tuple


def eye_model(rest: np.ndarray, vertex_part: np.ndarray, pivots: np.ndarray, config: EyeConfig | None = None) -> EyeModel:
    from vhr.subject.template import PARTS

    cfg = EyeConfig() if config is None else config
    R = np.asarray(rest, np.float64)
    part = np.asarray(vertex_part)
    skin = np.flatnonzero(part == PARTS.index("skin"))
    ids, radii, sockets, dists = [], [], [], []
    for e, name in enumerate(("eye-l", "eye-r")):
        vid = np.flatnonzero(part == PARTS.index(name))
        r = float(np.linalg.norm(R[vid] - pivots[e], axis=1).mean())
        d = np.linalg.norm(R[skin] - pivots[e], axis=1)
        sk = skin[d < r + cfg.socket_margin_m]
        ids.append(vid)
        radii.append(r)
        sockets.append(sk)
        dists.append(np.linalg.norm(R[sk] - pivots[e], axis=1))
    return EyeModel(tuple(ids), iris_ids(), np.asarray(pivots, np.float64).copy(), np.array(radii), tuple(sockets),
                    tuple(dists))


def update_eyes(model: EyeModel, rest: np.ndarray, X: np.ndarray, targets: np.ndarray, confidence: np.ndarray,
                config: EyeConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Place both rigid eyeballs in the estimate X (V, 3) (skin already regularised).

    targets, confidence: the flow update's (V, 3) / (V,). Returns (X with the eyeballs moved,
    pivots (2, 3)).
    """
    cfg = EyeConfig() if config is None else config
    R0 = np.asarray(rest, np.float64)
    out = np.asarray(X, np.float64).copy()
    pivots = []
    for e in range(2):
        vid, sk = model.ids[e], model.socket[e]
        soc = procrustes(R0[sk], out[sk])                      # socket's rigid motion from rest
        ok = np.isfinite(targets[vid]).all(1) & (confidence[vid] > cfg.min_conf)
        if int(ok.sum()) >= cfg.min_cues:
            T = fit_eyeball(out[vid][ok], targets[vid][ok], confidence[vid][ok])
            eye = T.apply(out[vid])
        else:
            eye = soc.apply(R0[vid])
        # pivot of the placed eyeball (rigid: the rest pivot carried by the same motion)
        rigid = procrustes(R0[vid], eye)
        piv0 = rigid.apply(model.pivots[e][None])[0]
        cons = EyeConstraints(out[sk], model.socket_dist[e], out[sk], np.full(len(sk), model.radii[e] + cfg.lid_clearance_m))
        fit = fit_eye_pivots(piv0[None], [cons])
        piv = fit.pivots[0] if fit.success and np.linalg.norm(fit.pivots[0] - piv0) < 0.01 else piv0
        eye = eye + (piv - piv0)
        iris = model.iris[e]
        okI = np.isfinite(targets[iris]).all(1) & (confidence[iris] > cfg.min_conf)
        if cfg.min_iris_cues > 0 and int(okI.sum()) >= cfg.min_iris_cues:
            # the same confident iris vertices on the placed eyeball and in the flow update
            pos = np.searchsorted(vid, iris[okI])
            w = confidence[iris[okI]][:, None]
            now = (w * eye[pos]).sum(0) / w.sum()
            want = (w * targets[iris[okI]]).sum(0) / w.sum()
            turn = point_pupil(piv, now - piv, want[None])
            eye = turn.apply(eye)
        out[vid] = eye
        pivots.append(piv)
    return out, np.stack(pivots)
