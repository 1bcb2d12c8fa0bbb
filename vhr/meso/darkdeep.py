"""Shading-heuristic baselines: "dark is deep" (Beeler et al. 2010) and "darker is deeper" (seed 3.3.6).

"Dark is deep" (the comparison of seed 4.7, Fig. 4.5/4.6): the displacement is a scaled
high-pass of the texture's luminance, ``D = scale * (Y - Gaussian(Y))``; darker texels
(negative high-pass) become deeper for ``scale > 0``. :func:`fit_scale` fits the scale
(and the high-pass size stays fixed) by least squares on texture/displacement pairs.

"Darker is deeper" (seed 3.3.6): "we compute the difference between the texture of each
frame and the texture of the personalized template, and then filter it with an
orientation-sensitive filter to remove fine pores but retain wrinkles. We call this the
wrinkle map, and we employ it as a medium-frequency displacement, in addition to the
high-frequency displacement obtained from a high-pass filter of all texture details."

The orientation-sensitive filter implemented here (:func:`orientation_filter`): a bank
of ``n_orient`` anisotropic Gaussian kernels, each elongated along one orientation theta
(standard deviations ``sigma_along`` along theta and ``sigma_across`` across it,
normalized to sum 1). At every texel the response of the orientation with the largest
magnitude is kept. A wrinkle (a dark line, long compared with ``sigma_along``, at least
``sigma_across`` wide) lies along one of the kernels and keeps nearly its full contrast;
a pore (a dark dot much smaller than ``sigma_along``) is averaged with its surroundings
by every kernel and drops to about ``r / sigma_along`` of its contrast, so the filter
removes pores and keeps wrinkles, with the sign (darker = negative) preserved.

Fitted on the evaluation's validation split (:func:`vhr.meso.dataset.load_split`) as its
baselines, given the method's advantages (4.7): every fit takes the networks' atlas prior
``prior`` (the low-passed training mean or median, :attr:`vhr.meso.model.Model.prior`), fits the
residual ``D - prior`` and predicts ``prior + heuristic``. :func:`fit_dark_is_deep` picks
the high-pass size and fits the scale exactly for the evaluation's own metric (the L1 at
the output resolution after the same bicubic upsampling; the L1-optimal scale is the
:func:`weighted_median` of ``(D - prior) / h`` with weights ``|h|``);
:func:`fit_dark_is_deep_rms` sets the scale the way the heuristic's users set it: the
high-passed luminance gets the RMS amplitude of the true detail's high band, darker deeper;
:func:`fit_darker_is_deeper` fits both scales by least squares against the identity's own
neutral texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.io.images import luminance
from vhr.meso.resample import area_down, resize
from vhr.meso.separation import gaussian


def highpass(img: np.ndarray, size: int) -> np.ndarray:
    """``img - Gaussian(img)`` with an odd kernel width ``size`` (sigma = size / 6)."""
    img = np.asarray(img, dtype=np.float64)
    return img - gaussian(img, size)


def dark_is_deep(texture: np.ndarray, scale: float, size: int) -> np.ndarray:
    """Beeler et al.'s displacement (mm): ``scale * highpass(luminance(texture), size)``."""
    return (scale * highpass(luminance(texture), size)).astype(np.float32)


@dataclass(frozen=True)
class DarkIsDeepFit:
    """A fit of :func:`dark_is_deep`'s scale and high-pass size.

    Attributes
    ----------
    scale: mm per unit of high-passed luminance.
    size: the high-pass kernel width (texels).
    rms_mm: the residual over the fitted texels (RMS for least squares, mean absolute for
        the L1 fit, the RMS of ``prior + D_dd - D`` for the RMS-matched one).
    criterion: how the scale was set: "ls", "l1" or "rms".
    """

    scale: float
    size: int
    rms_mm: float
    criterion: str = "ls"


def fit_scale(textures, disps_mm, size: int, masks=None) -> DarkIsDeepFit:
    """Fit ``scale`` minimizing sum |scale * highpass(Y) - D|^2 over all pairs (closed form).

    textures: sequence of (H, W, 3) textures; disps_mm: matching (H, W) displacements (mm);
    masks: optional (H, W) booleans selecting the texels that count.
    """
    textures = list(textures)
    disps = list(disps_mm)
    check(len(textures) == len(disps) and len(textures) >= 1, "fit_scale()", "textures/disps_mm",
          "two sequences of one non-zero length", (len(textures), len(disps)))
    masks = [None] * len(textures) if masks is None else list(masks)
    num = den = 0.0
    hs, ds, ms = [], [], []
    for t, d, m in zip(textures, disps, masks):
        h = highpass(luminance(t), size)
        d = np.asarray(d, dtype=np.float64)
        check(d.shape == h.shape, "fit_scale()", "disps_mm", f"maps of the textures' shape {h.shape}", d.shape)
        m = np.ones(h.shape, bool) if m is None else np.asarray(m, dtype=bool)
        num += float(np.sum(h[m] * d[m]))
        den += float(np.sum(h[m] * h[m]))
        hs.append(h)
        ds.append(d)
        ms.append(m)
    check(den > 1e-20 * max(1, sum(int(m.sum()) for m in ms)), "fit_scale()", "textures", "not constant (the high-pass is all zero)", den)
    scale = num / den
    sq = sum(float(np.sum((scale * h[m] - d[m]) ** 2)) for h, d, m in zip(hs, ds, ms))
    n = sum(int(m.sum()) for m in ms)
    return DarkIsDeepFit(scale=scale, size=int(size), rms_mm=float(np.sqrt(sq / max(n, 1))))


def oriented_kernels(n_orient: int = 12, sigma_along: float = 4.0, sigma_across: float = 1.0) -> np.ndarray:
    """(n_orient, k, k) anisotropic Gaussians along theta = pi i / n_orient, each summing to 1."""
    check(n_orient >= 2, "oriented_kernels()", "n_orient", ">= 2", n_orient)
    check(sigma_along >= sigma_across > 0, "oriented_kernels()", "sigma_along", ">= sigma_across > 0",
          (sigma_along, sigma_across))
    r = int(np.ceil(3 * sigma_along))
    y, x = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64)
    out = []
    for i in range(n_orient):
        th = np.pi * i / n_orient
        u = x * np.cos(th) + y * np.sin(th)
        v = -x * np.sin(th) + y * np.cos(th)
        k = np.exp(-0.5 * (u / sigma_along) ** 2 - 0.5 * (v / sigma_across) ** 2)
        out.append(k / k.sum())
    return np.stack(out)


def orientation_filter(img: np.ndarray, n_orient: int = 12, sigma_along: float = 4.0,
                       sigma_across: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Per texel, the oriented-kernel response of largest magnitude (see the module docstring).

    Returns (response (H, W), orientation index (H, W)).
    """
    import cv2  # lazy, as everywhere in vhr.meso: keeps the package import light

    img = np.asarray(img, dtype=np.float64)
    check(img.ndim == 2, "orientation_filter()", "img", "an (H, W) map", img.shape)
    ks = oriented_kernels(n_orient, sigma_along, sigma_across)
    resp = np.stack([cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT_101) for k in ks])
    idx = np.argmax(np.abs(resp), axis=0)
    return np.take_along_axis(resp, idx[None], axis=0)[0], idx


@dataclass(frozen=True)
class DarkerIsDeeper:
    """Parameters of :func:`darker_is_deeper`.

    Attributes
    ----------
    scale_medium: mm per unit of wrinkle map (luminance difference, orientation-filtered).
    scale_high: mm per unit of high-passed luminance.
    highpass_size: kernel width of the high-pass (texels).
    n_orient, sigma_along, sigma_across: the orientation filter (texels).
    """

    scale_medium: float = 1.0
    scale_high: float = 1.0
    highpass_size: int = 7
    n_orient: int = 12
    sigma_along: float = 4.0
    sigma_across: float = 1.0


def darker_is_deeper(texture: np.ndarray, neutral: np.ndarray, p: DarkerIsDeeper = DarkerIsDeeper()) -> dict:
    """Seed 3.3.6: wrinkle map (medium) from the difference to the neutral texture, plus a
    high-pass of the texture (high). Returns dict of (H, W) float32 ``medium``, ``high``,
    ``total`` (mm) and the unscaled ``wrinkle_map``."""
    y = luminance(texture)
    y0 = luminance(neutral)
    check(y.shape == y0.shape, "darker_is_deeper()", "neutral", f"a texture of shape {y.shape[:2]}", y0.shape)
    wrinkle, _ = orientation_filter(y - y0, p.n_orient, p.sigma_along, p.sigma_across)
    medium = p.scale_medium * wrinkle
    high = p.scale_high * highpass(y, p.highpass_size)
    return {"medium": medium.astype(np.float32), "high": high.astype(np.float32),
            "total": (medium + high).astype(np.float32), "wrinkle_map": wrinkle.astype(np.float32)}


# ----------------------------------------------------------------------------- fitted on a training split
def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The weighted median: argmin_s sum_i w_i |s - v_i| (w >= 0, not all 0)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    w = np.asarray(weights, dtype=np.float64).ravel()
    check(v.shape == w.shape and v.size > 0 and bool((w >= 0).all()) and w.sum() > 0, "weighted_median()",
          "values/weights", "equal-length, non-empty, weights >= 0 and not all 0", (v.shape, w.shape))
    o = np.argsort(v)
    c = np.cumsum(w[o])
    return float(v[o][np.searchsorted(c, 0.5 * c[-1])])


def _at_input(data: dict, sc: int) -> tuple[np.ndarray, np.ndarray]:
    """(displacement, ``eval`` mask) of a split box-downsampled to the input grid (a texel
    counts where all of its ``sc`` x ``sc`` window texels do)."""
    d_in = area_down(data["total"].transpose(1, 2, 0), sc).transpose(2, 0, 1)
    m_in = area_down(data["eval"].astype(np.float32).transpose(1, 2, 0), sc).transpose(2, 0, 1) > 0.99
    return d_in, m_in


def _prior(data: dict, prior, where: str) -> np.ndarray:
    """(side, side) float64 atlas prior (zeros for None), checked against the split's maps."""
    side = data["total"].shape[1]
    p = np.zeros((side, side)) if prior is None else np.asarray(prior, dtype=np.float64)
    check(p.shape == (side, side), where, "prior", f"a ({side}, {side}) map", p.shape)
    return p


def _upsampled_highpass(data: dict, size: int, prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(h, r): unit-scale dark-is-deep at the output resolution and the residual ``D - prior``
    on the split's ``eval`` texels, concatenated over its samples (float64)."""
    side = data["total"].shape[1]
    h = np.concatenate([resize(dark_is_deep(x, 1.0, size), side)[m]
                        for x, m in zip(data["tex_in"], data["eval"])]).astype(np.float64)
    r = np.concatenate([t[m] - prior[m] for t, m in zip(data["total"], data["eval"])]).astype(np.float64)
    return h, r


def fit_dark_is_deep(data: dict, sizes=(3, 5, 7, 9, 11, 15), criterion: str = "l1",
                     prior: np.ndarray | None = None) -> DarkIsDeepFit:
    """Beeler's dark-is-deep on the input textures of a split (module docstring), on top of
    the atlas ``prior`` ((side, side) mm, None: no prior).

    For each high-pass size the scale is fitted exactly for the evaluation's own metric
    (``criterion="l1"``: the L1 of ``prior + scale * h`` over the split's ``eval`` texels at the
    output resolution, after the same bicubic upsampling as at test time), and the size with
    the lowest L1 is kept. ``criterion="ls"``: least squares of the residual at the input
    resolution (:func:`fit_scale`)."""
    check(criterion in ("l1", "ls"), "fit_dark_is_deep()", "criterion", "'l1' or 'ls'", criterion)
    side = data["total"].shape[1]
    sc = int(round(side / data["tex_in"].shape[1]))
    p = _prior(data, prior, "fit_dark_is_deep()")
    best = None
    if criterion == "ls":
        d_in, m_in = _at_input(data, sc)
        p_in = area_down(p, sc)
        for s in sizes:
            fit = fit_scale(list(data["tex_in"]), list(d_in - p_in[None]), s, masks=list(m_in))
            if best is None or fit.rms_mm < best.rms_mm:
                best = fit
        return best
    for s in sizes:
        h, r = _upsampled_highpass(data, s, p)
        ok = np.abs(h) > 1e-12
        if not ok.any():
            continue
        scale = weighted_median(r[ok] / h[ok], np.abs(h[ok]))
        l1 = float(np.mean(np.abs(scale * h - r)))
        if best is None or l1 < best.rms_mm:
            best = DarkIsDeepFit(scale=scale, size=int(s), rms_mm=l1, criterion="l1")
    check(best is not None, "fit_dark_is_deep()", "data", "textures that are not constant", "constant")
    return best


def fit_dark_is_deep_rms(data: dict, size: int, prior: np.ndarray | None = None) -> DarkIsDeepFit:
    """Dark-is-deep as its users set it: the scale (> 0: darker is deeper) that gives the
    upsampled high-passed luminance the RMS of the true detail's high band (``data["high"]``,
    the subject's own split) over the split's ``eval`` texels; the high-pass ``size`` is given."""
    h, r = _upsampled_highpass(data, size, _prior(data, prior, "fit_dark_is_deep_rms()"))
    hb = np.concatenate([t[m] for t, m in zip(data["high"], data["eval"])]).astype(np.float64)
    den = float(np.sqrt(np.mean(h * h))) if h.size else 0.0
    check(den > 1e-12, "fit_dark_is_deep_rms()", "data", "textures that are not constant", "constant")
    scale = float(np.sqrt(np.mean(hb * hb))) / den
    return DarkIsDeepFit(scale=scale, size=int(size), rms_mm=float(np.sqrt(np.mean((scale * h - r) ** 2))),
                         criterion="rms")


def fit_darker_is_deeper(data: dict, neutral_of, highpass_size: int,
                         prior: np.ndarray | None = None) -> DarkerIsDeeper:
    """Seed 3.3.6 with both scales fitted by least squares on a split, at the input
    resolution, to the residual from the atlas ``prior`` ((side, side) mm or None).
    neutral_of: seed -> that identity's own neutral input texture."""
    sc = int(round(data["total"].shape[1] / data["tex_in"].shape[1]))
    d_in, m_in = _at_input(data, sc)
    d_in = d_in - area_down(_prior(data, prior, "fit_darker_is_deeper()"), sc)[None]
    A, b = [], []
    unit = DarkerIsDeeper(scale_medium=1.0, scale_high=1.0, highpass_size=highpass_size)
    for tex, d, m, seed in zip(data["tex_in"], d_in, m_in, data["seed"]):
        r = darker_is_deeper(tex, neutral_of(seed), unit)
        A.append(np.stack([r["wrinkle_map"][m], r["high"][m]], 1))
        b.append(d[m])
    A = np.concatenate(A).astype(np.float64)
    b = np.concatenate(b).astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    return DarkerIsDeeper(scale_medium=float(coef[0]), scale_high=float(coef[1]), highpass_size=highpass_size)
