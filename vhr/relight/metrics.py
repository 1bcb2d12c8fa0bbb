"""Image metrics for relighting results, masked to the foreground (section 5.3).

- :func:`masked_psnr`: 10 log10(peak^2 / MSE) with the MSE over foreground pixels and
  channels;
- :func:`masked_ssim`: SSIM (Wang et al. 2004; Gaussian window 11, sigma 1.5,
  K1 = 0.01, K2 = 0.03) computed on the full image, its SSIM map averaged over the
  foreground pixels whose whole window lies inside the image;
- :func:`feature_distance`: the feature term of eq. 5.2 / 5.4 (mean squared difference
  of frozen ImageNet activations of the masked images), the same extractor as the loss.

Inputs: Torch tensors or NumPy arrays, images (B, 3, H, W) or (3, H, W), masks (B, H, W)
or (H, W) (bool or float; > 0.5 is foreground). Results: float per image, (B,) tensor.
"""

from __future__ import annotations

import math

from vhr.errors import check
from vhr.relight import require_torch

torch = require_torch()
F = torch.nn.functional

__all__ = ["masked_psnr", "masked_ssim", "feature_distance", "gaussian_window"]


def _prep(pred, target, mask, where):
    p = torch.as_tensor(pred)
    t = torch.as_tensor(target)
    dtype = torch.float64 if torch.float64 in (p.dtype, t.dtype) else torch.float32
    p, t = p.to(dtype), t.to(dtype)
    if p.ndim == 3:
        p, t = p[None], t[None]
    check(p.ndim == 4 and p.shape == t.shape, where, "pred, target",
          "equal shapes (B, C, H, W) or (C, H, W)", (tuple(p.shape), tuple(t.shape)))
    if mask is None:
        m = torch.ones(p.shape[0], 1, *p.shape[-2:], dtype=dtype)
    else:
        m = torch.as_tensor(mask).to(dtype)
        if m.ndim == 2:
            m = m[None]
        if m.ndim == 3:
            m = m[:, None]
        check(m.ndim == 4 and m.shape[1] == 1 and m.shape[-2:] == p.shape[-2:]
              and m.shape[0] in (1, p.shape[0]), where, "mask",
              f"of shape (B, H, W) or (H, W) with H, W = {tuple(p.shape[-2:])}", tuple(m.shape))
        m = (m > 0.5).to(dtype).expand(p.shape[0], 1, *p.shape[-2:])
    return p, t, m


def masked_psnr(pred, target, mask=None, peak: float = 1.0):
    """PSNR in dB over the foreground; ``inf`` where the foreground matches exactly. -> (B,)."""
    p, t, m = _prep(pred, target, mask, "masked_psnr()")
    n = (m.flatten(1).sum(1) * p.shape[1])
    check(bool((n > 0).all()), "masked_psnr()", "mask", "non-empty for every image", n.tolist())
    mse = (((p - t) ** 2) * m).flatten(1).sum(1) / n
    return 10.0 * torch.log10(peak ** 2 / mse)


def gaussian_window(size: int = 11, sigma: float = 1.5, dtype=torch.float64):
    """Normalized 1-D Gaussian of ``size`` taps."""
    x = torch.arange(size, dtype=dtype) - (size - 1) / 2.0
    g = torch.exp(-(x ** 2) / (2.0 * sigma ** 2))
    return g / g.sum()


def ssim_map(p, t, data_range: float = 1.0, size: int = 11, sigma: float = 1.5,
             k1: float = 0.01, k2: float = 0.03):
    """SSIM map (B, C, H - size + 1, W - size + 1) ('valid' windows), Gaussian-weighted."""
    c = p.shape[1]
    g = gaussian_window(size, sigma, p.dtype)
    wx = g.reshape(1, 1, 1, size).expand(c, 1, 1, size)
    wy = g.reshape(1, 1, size, 1).expand(c, 1, size, 1)

    def blur(x):
        return F.conv2d(F.conv2d(x, wx, groups=c), wy, groups=c)

    c1 = (k1 * data_range) ** 2
    c2 = (k2 * data_range) ** 2
    mu_p, mu_t = blur(p), blur(t)
    s_pp = blur(p * p) - mu_p ** 2
    s_tt = blur(t * t) - mu_t ** 2
    s_pt = blur(p * t) - mu_p * mu_t
    return ((2 * mu_p * mu_t + c1) * (2 * s_pt + c2)) / \
        ((mu_p ** 2 + mu_t ** 2 + c1) * (s_pp + s_tt + c2))


def masked_ssim(pred, target, mask=None, data_range: float = 1.0, window: int = 11,
                sigma: float = 1.5):
    """Mean SSIM over the foreground pixels (window centres) and channels. -> (B,).

    The SSIM map is computed on the unmasked images (the window sees the silhouette's
    surroundings) and averaged over window centres that are foreground; windows that
    would leave the image are skipped ('valid' convolution).
    """
    p, t, m = _prep(pred, target, mask, "masked_ssim()")
    check(min(p.shape[-2:]) >= window, "masked_ssim()", "pred", f"at least {window}x{window}",
          tuple(p.shape))
    s = ssim_map(p, t, data_range, window, sigma)
    r = window // 2
    mc = m[..., r: m.shape[-2] - r, r: m.shape[-1] - r]
    n = mc.flatten(1).sum(1) * s.shape[1]
    check(bool((n > 0).all()), "masked_ssim()", "mask",
          f"foreground at least {r} pixels inside the border for every image", n.tolist())
    return (s * mc).flatten(1).sum(1) / n


_EXTRACTOR = None


def feature_distance(pred, target, mask=None, extractor=None):
    """sum_j mean (phi_j(m * pred) - phi_j(m * target))^2, as in eq. 5.2 / 5.4. -> (B,).

    ``extractor``: the loss's feature network; None uses (and caches) the default
    :class:`~vhr.relight.losses.EfficientNetFeatures`.
    """
    global _EXTRACTOR
    from vhr.relight.losses import EfficientNetFeatures, feature_mse

    p, t, m = _prep(pred, target, mask, "feature_distance()")
    if extractor is None:
        if _EXTRACTOR is None:
            _EXTRACTOR = EfficientNetFeatures()
        extractor = _EXTRACTOR
    dtype = next(extractor.parameters()).dtype
    p, t, m = p.to(dtype), t.to(dtype), m.to(dtype)
    with torch.no_grad():
        return feature_mse(extractor(p * m), extractor(t * m))


def psnr_from_mse(mse: float, peak: float = 1.0) -> float:
    """10 log10(peak^2 / mse) (helper for reports)."""
    return math.inf if mse == 0 else 10.0 * math.log10(peak ** 2 / mse)
