"""The dual gamma curve of the seed's eq. 5.1 and its fit (section 5.2.1).

The interview camcorders applied a weaker gamma to dark pixel values than to bright
ones, so the seed linearizes an encoded value I in [0, 1] with

    I' = (1 - I) I^g1 + I I^g2                                         (eq. 5.1)

(g1 for the lower, g2 for the upper part of the curve, blended by the brightness I).
g1, g2 are chosen so that the OLAT exemplars relit with the measured interview
lighting match the linearized first frame of the interview video. The exposure of the
video is not the OLAT session's, so the fit allows one unknown global scale s
(fitted in closed form inside every residual evaluation):

    s * linearize(frame; g1, g2)  ~=  sum_c w_c OLAT_c    on the masked pixels.

NumPy / SciPy only (cheap to import).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import InputError, check

__all__ = ["linearize", "encode_dual_gamma", "fit_dual_gamma", "DualGammaFit"]


def linearize(encoded: np.ndarray, g1: float, g2: float) -> np.ndarray:
    """Eq. 5.1: linear ``I' = (1 - I) I^g1 + I I^g2`` of encoded values ``I`` in [0, 1].

    Values are clipped to [0, 1] first. Any shape; returns float64 of the same shape.
    """
    i = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return (1.0 - i) * i ** g1 + i * i ** g2


def encode_dual_gamma(linear: np.ndarray, g1: float, g2: float, iters: int = 60) -> np.ndarray:
    """Inverse of :func:`linearize` (what the simulated camcorder writes), by bisection.

    ``linear`` is clipped to [0, 1] (eq. 5.1 maps [0, 1] onto [0, 1]); the curve must be
    increasing on [0, 1], which holds for g1, g2 >= 1 (checked numerically).
    60 bisection steps resolve the code value to 2^-60.
    """
    check(g1 > 0 and g2 > 0, "encode_dual_gamma()", "g1, g2", "> 0", (g1, g2))
    grid = linearize(np.linspace(0.0, 1.0, 1025), g1, g2)
    check(bool(np.all(np.diff(grid) >= 0)), "encode_dual_gamma()", "g1, g2",
          "such that eq. 5.1 is increasing on [0, 1]", (g1, g2))
    y = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    lo = np.zeros_like(y)
    hi = np.ones_like(y)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        below = linearize(mid, g1, g2) < y
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class DualGammaFit:
    """Result of :func:`fit_dual_gamma`; unpacks as ``g1, g2 = fit``.

    Attributes
    ----------
    g1, g2: the lower / upper gamma of eq. 5.1.
    scale: the global exposure factor s with ``s * linearize(frame) ~= relit``.
    rms: root-mean-square of the final residuals (relative or absolute, per ``weighting``).
    n_pixels: number of (pixel, channel) samples used.
    """

    g1: float
    g2: float
    scale: float
    rms: float
    n_pixels: int

    def __iter__(self):
        return iter((self.g1, self.g2))


def _relight_np(olat: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(C, H, W, 3) stack and (C,) or (C, 3) weights -> (H, W, 3), eq. 5.3."""
    if weights.ndim == 1:
        return np.tensordot(weights, olat, axes=(0, 0))
    return np.einsum("ck,chwk->hwk", weights, olat, optimize=True)


def fit_dual_gamma(olat_stack_linear: np.ndarray, weights: np.ndarray,
                   frame_encoded: np.ndarray, mask: np.ndarray | None = None, *,
                   x0: tuple[float, float] = (2.2, 2.2),
                   bounds: tuple[float, float] = (0.2, 8.0),
                   weighting: str = "relative", loss: str = "linear",
                   clip: tuple[float, float] = (1.0 / 255.0, 254.0 / 255.0)) -> DualGammaFit:
    """Fit g1, g2 of eq. 5.1 so that the relit exemplar matches the first video frame (5.2.1).

    Parameters
    ----------
    olat_stack_linear: (C, H, W, 3) linear OLAT exemplar of one pose.
    weights: (C,) or (C, 3) interview-lighting weights (the light-probe projection).
    frame_encoded: (H, W, 3) first interview frame, camera-encoded, in [0, 1].
    mask: (H, W) foreground mask (bool or float > 0.5); None uses every pixel.
    x0: start values of (g1, g2).
    bounds: common lower / upper bound of g1 and g2.
    weighting: ``"relative"`` minimizes ``(s I' - R) / R`` (every pixel counts alike, so the
        dark pixels that determine g1 are not drowned by the bright ones), ``"absolute"``
        minimizes ``s I' - R``.
    loss: passed to :func:`scipy.optimize.least_squares` (``"soft_l1"`` for outliers).
    clip: encoded values outside [lo, hi] (black or saturated code values) are left out.

    Returns
    -------
    :class:`DualGammaFit` (unpacks as ``g1, g2``); ``scale`` is the exposure factor s.
    """
    # scipy.optimize here: at module level it would double the cost of `import vhr.relight`
    from scipy.optimize import least_squares

    where = "fit_dual_gamma()"
    olat = np.asarray(olat_stack_linear, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    frame = np.asarray(frame_encoded, dtype=np.float64)
    check(olat.ndim == 4 and olat.shape[-1] == 3, where, "olat_stack_linear",
          "of shape (C, H, W, 3)", olat.shape)
    c, h, wd, _ = olat.shape
    check(w.shape in ((c,), (c, 3)), where, "weights", f"of shape ({c},) or ({c}, 3)", w.shape)
    check(frame.shape == (h, wd, 3), where, "frame_encoded", f"of shape ({h}, {wd}, 3)",
          frame.shape)
    check(weighting in ("relative", "absolute"), where, "weighting",
          "'relative' or 'absolute'", weighting)
    if mask is None:
        m = np.ones((h, wd), dtype=bool)
    else:
        m = np.asarray(mask)
        check(m.shape == (h, wd), where, "mask", f"of shape ({h}, {wd})", m.shape)
        m = m > 0.5
    relit = _relight_np(olat, w)
    sel = m[..., None] & (relit > 0) & (frame >= clip[0]) & (frame <= clip[1])
    sel &= np.isfinite(relit) & np.isfinite(frame)
    r = relit[sel]
    i = frame[sel]
    if r.size < 3:
        raise InputError(f"{where}: 'mask' must select at least 3 unclipped foreground samples "
                         f"with positive relit values, got {r.size}")
    inv = 1.0 / r if weighting == "relative" else np.ones_like(r)

    def scale_of(lin: np.ndarray) -> float:
        a = lin * inv
        b = r * inv
        den = float(a @ a)
        return float(a @ b) / den if den > 0 else 0.0

    def residual(g: np.ndarray) -> np.ndarray:
        lin = linearize(i, g[0], g[1])
        s = scale_of(lin)
        return (s * lin - r) * inv

    res = least_squares(residual, np.asarray(x0, dtype=np.float64), bounds=bounds, loss=loss,
                        x_scale=1.0, xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=500)
    g1, g2 = (float(v) for v in res.x)
    s = scale_of(linearize(i, g1, g2))
    rms = float(np.sqrt(np.mean(residual(res.x) ** 2)))
    return DualGammaFit(g1=g1, g2=g2, scale=s, rms=rms, n_pixels=int(r.size))
