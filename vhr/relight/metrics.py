"""Image metrics for relighting results, masked to the foreground (section 5.3).

- PSNR: 10 log10(peak^2 / MSE), the MSE over foreground pixels and channels, in float64;
- SSIM (Wang et al. 2004; Gaussian window 11, sigma 1.5, K1 = 0.01, K2 = 0.03): the SSIM
  map of the full images (the window sees the silhouette's surroundings), averaged over
  the foreground window centres whose whole window lies inside the image;
- :func:`feature_distance`: the feature term of eq. 5.2 / 5.4 (mean squared difference
  of frozen ImageNet activations of the masked images), the same extractor as the loss.

One implementation of each, in two layouts: :func:`psnr_images` / :func:`ssim_images`
take NumPy (N, H, W, C) images with (N, H, W) masks, as the evaluation scores them
(PSNR capped at 99 dB, SSIM in float32, NaN for an image without foreground);
:func:`masked_psnr` / :func:`masked_ssim` take Torch tensors or arrays (B, C, H, W) or
(C, H, W) with masks (B, H, W) or (H, W), check them, and call the former (PSNR
uncapped, ``inf`` on an exact match; SSIM in float64 when an input is float64). Masks:
bool or float, > 0.5 is foreground. Results: (N,) / (B,) float64 arrays.

SSIM is written here rather than taken from scikit-image, which has no foreground mask;
the blur is ``cv2.GaussianBlur`` (separable, in the images' dtype).
"""

from __future__ import annotations

import cv2
import numpy as np

from vhr.errors import check

__all__ = ["masked_psnr", "masked_ssim", "psnr_images", "ssim_images", "ssim_map", "psnr_from_mse",
           "feature_distance"]


def psnr_from_mse(mse, peak: float = 1.0, cap: float | None = None):
    """10 log10(peak^2 / mse) of an array (or a number) of MSEs; ``inf`` where mse = 0, or at
    most ``cap`` dB when given."""
    m = np.asarray(mse, np.float64)
    if cap is None:
        with np.errstate(divide="ignore"):
            db = 10.0 * np.log10(peak ** 2 / m)
    else:
        db = np.minimum(10 * np.log10(peak ** 2 / np.maximum(m, 1e-30)), cap)
    return float(db) if np.ndim(mse) == 0 else db


def psnr_images(pred, target, mask, peak: float = 1.0, cap: float | None = 99.0) -> np.ndarray:
    """(N,) masked PSNR of (N, H, W, C) images with (N, H, W) masks, capped at ``cap`` dB (an
    image without foreground scores ``cap``)."""
    p = np.asarray(pred, np.float64)
    g = np.asarray(target, np.float64)
    m = (np.asarray(mask) > 0.5)[..., None]
    mse = (((p - g) ** 2) * m).reshape(len(p), -1).sum(1) / np.maximum(m.reshape(len(p), -1).sum(1) * p.shape[-1], 1)
    return psnr_from_mse(mse, peak, cap)


def ssim_map(p, t, data_range: float = 1.0, window: int = 11, sigma: float = 1.5,
             k1: float = 0.01, k2: float = 0.03) -> np.ndarray:
    """SSIM map (H - window + 1, W - window + 1, C) of two (H, W, C) images ('valid' window
    centres), Gaussian-weighted, in the images' dtype."""
    r = window // 2

    def blur(x):
        y = cv2.GaussianBlur(x, (window, window), sigma, borderType=cv2.BORDER_REFLECT)
        y = y[r:y.shape[0] - r, r:y.shape[1] - r]
        return y[..., None] if y.ndim == 2 else y   # cv2 drops a single channel

    c1, c2 = (k1 * data_range) ** 2, (k2 * data_range) ** 2
    mp, mg = blur(p), blur(t)
    spp, sgg, spg = blur(p * p) - mp * mp, blur(t * t) - mg * mg, blur(p * t) - mp * mg
    return ((2 * mp * mg + c1) * (2 * spg + c2)) / ((mp * mp + mg * mg + c1) * (spp + sgg + c2))


def ssim_images(pred, target, mask, window: int = 11, sigma: float = 1.5, data_range: float = 1.0,
                dtype=np.float32) -> np.ndarray:
    """(N,) masked SSIM of (N, H, W, C) images with (N, H, W) masks, computed in ``dtype``;
    NaN for an image without foreground window centres."""
    r = window // 2
    out = []
    for p, g, m in zip(np.asarray(pred, dtype), np.asarray(target, dtype), np.asarray(mask)):
        s = ssim_map(np.ascontiguousarray(p), np.ascontiguousarray(g), data_range, window, sigma)
        mc = (np.asarray(m) > 0.5)[r:m.shape[0] - r, r:m.shape[1] - r]
        out.append(float(s[mc].mean()) if mc.any() else float("nan"))
    return np.array(out)


def _array(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def _prep(pred, target, mask, where):
    """Checked (B, C, H, W) images (float64 if either is, else float32) and (B, H, W) bool masks."""
    p, t = _array(pred), _array(target)
    dtype = np.float64 if np.float64 in (p.dtype, t.dtype) else np.float32
    p, t = p.astype(dtype, copy=False), t.astype(dtype, copy=False)
    if p.ndim == 3:
        p, t = p[None], t[None]
    check(p.ndim == 4 and p.shape == t.shape, where, "pred, target",
          "equal shapes (B, C, H, W) or (C, H, W)", (tuple(p.shape), tuple(t.shape)))
    if mask is None:
        m = np.ones((p.shape[0], *p.shape[-2:]), bool)
    else:
        m = _array(mask)
        if m.ndim == 2:
            m = m[None]
        if m.ndim == 4 and m.shape[1] == 1:
            m = m[:, 0]
        check(m.ndim == 3 and m.shape[-2:] == p.shape[-2:] and m.shape[0] in (1, p.shape[0]), where, "mask",
              f"of shape (B, H, W) or (H, W) with H, W = {tuple(p.shape[-2:])}", tuple(m.shape))
        m = np.broadcast_to(m > 0.5, (p.shape[0], *p.shape[-2:]))
    return p, t, m


def _channels_last(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.transpose(x, (0, 2, 3, 1)))


def masked_psnr(pred, target, mask=None, peak: float = 1.0) -> np.ndarray:
    """PSNR in dB over the foreground; ``inf`` where the foreground matches exactly. -> (B,)."""
    p, t, m = _prep(pred, target, mask, "masked_psnr()")
    n = m.reshape(len(m), -1).sum(1)
    check(bool((n > 0).all()), "masked_psnr()", "mask", "non-empty for every image", n.tolist())
    return psnr_images(_channels_last(p), _channels_last(t), m, peak, cap=None)


def masked_ssim(pred, target, mask=None, data_range: float = 1.0, window: int = 11,
                sigma: float = 1.5) -> np.ndarray:
    """Mean SSIM over the foreground window centres and channels. -> (B,)."""
    p, t, m = _prep(pred, target, mask, "masked_ssim()")
    check(min(p.shape[-2:]) >= window, "masked_ssim()", "pred", f"at least {window}x{window}", tuple(p.shape))
    r = window // 2
    n = m[:, r:m.shape[1] - r, r:m.shape[2] - r].reshape(len(m), -1).sum(1)
    check(bool((n > 0).all()), "masked_ssim()", "mask",
          f"foreground at least {r} pixels inside the border for every image", n.tolist())
    return ssim_images(_channels_last(p), _channels_last(t), m, window, sigma, data_range, dtype=p.dtype)


_EXTRACTOR = None


def feature_distance(pred, target, mask=None, extractor=None):
    """sum_j mean (phi_j(m * pred) - phi_j(m * target))^2, as in eq. 5.2 / 5.4. -> (B,) tensor.

    ``extractor``: the loss's feature network; None uses (and caches) the default
    :class:`~vhr.relight.losses.EfficientNetFeatures`.
    """
    global _EXTRACTOR
    # torch only here (the [torch] extra): PSNR and SSIM work without it
    import torch

    from vhr.relight.losses import EfficientNetFeatures, feature_mse

    p, t, m = _prep(pred, target, mask, "feature_distance()")
    if extractor is None:
        if _EXTRACTOR is None:
            _EXTRACTOR = EfficientNetFeatures()
        extractor = _EXTRACTOR
    dtype = next(extractor.parameters()).dtype
    p, t = torch.as_tensor(p).to(dtype), torch.as_tensor(t).to(dtype)
    m = torch.as_tensor(np.array(m))[:, None].to(dtype)
    with torch.no_grad():
        return feature_mse(extractor(p * m), extractor(t * m))
