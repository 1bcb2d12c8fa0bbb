"""The method's camera linearization of chapter 5 (section 5.2.1, eq. 5.1).

The camcorder's response is unknown to the method; it is fitted on the exemplars: their
interview-lit frames (camcorder values) against their OLAT sets relit with the light
probe's per-condition weights (eq. 5.3), on the GrabCut foreground less its border and
the darkest pixels. ``"dual"`` fits g1, g2 of eq. 5.1 and a scale
(:func:`vhr.relight.dual_gamma.fit_dual_gamma`); ``"single"`` (the ablation) keeps
g1 = g2 = 2.2 and fits the scale alone in closed form. :class:`Calibration` is saved as
``calibration.json`` beside a trained network.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from vhr.errors import InputError, check
from vhr.relight.dataset import RelightDataset
from vhr.relight.dual_gamma import fit_dual_gamma, linearize

__all__ = ["Calibration", "fit_calibration", "linearize_frames", "FIT_CLIP"]

FIT_CLIP = (3.0 / 255.0, 250.0 / 255.0)   # code values near black / white left out of the gamma fit


@dataclass(frozen=True)
class Calibration:
    """The method's camera linearization: linear = scale * eq. 5.1(encoded; g1, g2).

    mode: ``"dual"`` (g1, g2 fitted, 5.2.1) or ``"single"`` (g1 = g2 = 2.2, scale fitted).
    rms: relative rms of the fit; interview_weights: (C, 3) the calibrated interview lighting.
    """

    g1: float
    g2: float
    scale: float
    mode: str = "dual"
    rms: float = float("nan")
    interview_weights: tuple = ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["interview_weights"] = [list(map(float, r)) for r in self.interview_weights]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Calibration":
        try:
            return cls(float(d["g1"]), float(d["g2"]), float(d["scale"]), str(d.get("mode", "dual")),
                       float(d.get("rms", float("nan"))), tuple(tuple(r) for r in d["interview_weights"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"Calibration.from_dict(): 'calibration' must hold g1, g2, scale and "
                             f"interview_weights, got keys {sorted(d) if isinstance(d, dict) else d!r}") from exc

    @property
    def weights(self) -> np.ndarray:
        return np.asarray(self.interview_weights, dtype=np.float32)


def _fit_pixels(ds: RelightDataset):
    """Exemplars side by side: OLAT (C, H, E*W, 3), encoded (H, E*W, 3) and the fit mask."""
    o = np.concatenate(list(ds.exemplar_olat), axis=2)
    f = np.concatenate(list(ds.exemplar_encoded), axis=1)
    m = np.concatenate([cv2.erode((g > 0.5).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                        for g in ds.exemplar_grabcut], axis=1)
    relit = np.einsum("ck,chwk->hwk", ds.interview_weights, o, optimize=True)
    if m.any():   # pixels darker than 0.5 % of the bright end are dominated by noise and clipping at 0
        m &= relit.min(-1) > 0.005 * np.percentile(relit.mean(-1)[m], 99)
    return o, f, m, relit


def fit_calibration(ds: RelightDataset, mode: str = "dual") -> Calibration:
    """Fit the camcorder linearization on the exemplars (their interview-lit frames against
    their OLAT sets relit with the light probe's weights; GrabCut masks)."""
    check(mode in ("dual", "single"), "fit_calibration()", "mode", "'dual' or 'single'", mode)
    o, f, m, relit = _fit_pixels(ds)
    if mode == "dual":
        fit = fit_dual_gamma(o, ds.interview_weights, f, m, loss="soft_l1", clip=FIT_CLIP)
        return Calibration(fit.g1, fit.g2, fit.scale, "dual", fit.rms, tuple(map(tuple, ds.interview_weights)))
    sel = m[..., None] & (relit > 0) & (f >= FIT_CLIP[0]) & (f <= FIT_CLIP[1])
    lin = linearize(f[sel], 2.2, 2.2)
    r = relit[sel]
    a, b = lin / r, np.ones_like(r)
    s = float(a @ b / (a @ a))
    rms = float(np.sqrt(np.mean((s * a - b) ** 2)))
    return Calibration(2.2, 2.2, s, "single", rms, tuple(map(tuple, ds.interview_weights)))


def linearize_frames(encoded, calib: Calibration) -> np.ndarray:
    """(..., 3) float32 linear frames (normalized units) of camcorder values in [0, 1]."""
    return (calib.scale * linearize(encoded, calib.g1, calib.g2)).astype(np.float32)
