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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.meso.separation import gaussian

REC709 = np.array([0.2126, 0.7152, 0.0722])


def luminance(texture: np.ndarray) -> np.ndarray:
    """(H, W) Rec. 709 luminance of a linear (H, W, 3) texture (an (H, W) input is returned as is)."""
    t = np.asarray(texture, dtype=np.float64)
    if t.ndim == 2:
        return t
    check(t.ndim == 3 and t.shape[2] == 3, "luminance()", "texture", "(H, W, 3) or (H, W)", t.shape)
    return t @ REC709


def highpass(img: np.ndarray, size: int) -> np.ndarray:
    """``img - Gaussian(img)`` with an odd kernel width ``size`` (sigma = size / 6)."""
    img = np.asarray(img, dtype=np.float64)
    return img - gaussian(img, size)


def dark_is_deep(texture: np.ndarray, scale: float, size: int) -> np.ndarray:
    """Beeler et al.'s displacement (mm): ``scale * highpass(luminance(texture), size)``."""
    return (scale * highpass(luminance(texture), size)).astype(np.float32)


@dataclass(frozen=True)
class DarkIsDeepFit:
    """Least-squares fit of :func:`dark_is_deep`.

    Attributes
    ----------
    scale: mm per unit of high-passed luminance.
    size: the high-pass kernel width (texels).
    rms_mm: RMS residual over the fitted texels.
    """

    scale: float
    size: int
    rms_mm: float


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
    import cv2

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
