"""Two baselines for relighting a video frame from its interview-lit image (seed 5.3).

1. **Nearest exemplar + optical flow** (:func:`nearest_exemplar`, :func:`warp_olat`): the
   exemplar pose whose interview-lit image is nearest the frame (masked, tone-mapped
   32 x 32 thumbnails, L2), its OLAT set warped onto the frame by dense optical flow
   (OpenCV DIS) from the frame to the exemplar's interview-lit image.
2. **Lambertian + 2nd-order spherical harmonics** (:func:`sh_relight`, :func:`sh_olat`)
   with the ground-truth shading normals of the frame: albedo = frame / E_src(n) with
   E_src the SH irradiance of the interview lighting (the light probe's lat-long map),
   relit = albedo x E_dst(n) with E_dst the SH irradiance of the target lighting. In the
   evaluation the target is the stage's band-limited version of an HDRI, the 41
   conditions weighted as in the ground truth's relighting (eq. 5.3), and its SH is
   :func:`sh_project_conditions` of :func:`condition_sh` (each condition its LEDs, point
   lights of its power), not the HDRI's own. Irradiance from the 9 coefficients L_lm is
   E(n) = sum_lm A_l L_lm Y_lm(n), A = (pi, 2 pi / 3, pi / 4) (Ramamoorthi & Hanrahan
   2001); exact for lighting band-limited to order 2 and a Lambertian surface.

Arrays: images (H, W, 3) float, linear; OLAT sets (C, H, W, 3); normals (H, W, 3) unit,
world space (zero where there is no surface); lat-long maps (h, 2h, 3) in the
convention of :mod:`vhr.render.envmap`.
"""

from __future__ import annotations

import cv2
import numpy as np

from vhr.errors import check
from vhr.render.envmap import latlong_directions

__all__ = ["sh_basis", "sh_project_latlong", "sh_project_lights", "condition_sh", "sh_project_conditions",
           "sh_irradiance",
           "sh_relight",
           "sh_olat", "thumbnail", "nearest_exemplar", "dis_flow", "warp_olat", "nearest_olat", "SH_BAND"]

SH_BAND = np.array([np.pi] + [2 * np.pi / 3] * 3 + [np.pi / 4] * 5)


def sh_basis(dirs) -> np.ndarray:
    """(..., 9) real spherical harmonics up to order 2 of unit directions (..., 3)."""
    d = np.asarray(dirs, dtype=np.float64)
    check(d.shape[-1] == 3, "sh_basis()", "dirs", "of shape (..., 3)", d.shape)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([
        np.full_like(x, 0.282095),
        0.488603 * y, 0.488603 * z, 0.488603 * x,
        1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3 * z * z - 1),
        1.092548 * x * z, 0.546274 * (x * x - y * y)], axis=-1)


def sh_project_latlong(latlong) -> np.ndarray:
    """(9, 3) SH coefficients L_lm = integral L(w) Y_lm(w) dw of a lat-long radiance map."""
    img = np.asarray(latlong, dtype=np.float64)
    check(img.ndim == 3 and img.shape[2] == 3 and img.shape[1] == 2 * img.shape[0], "sh_project_latlong()",
          "latlong", "a (h, 2h, 3) lat-long map", img.shape)
    d, sa = latlong_directions(img.shape[0])
    y = sh_basis(d) * sa[..., None]
    return np.einsum("hwk,hwc->kc", y, img)


def sh_project_lights(dirs, intensity) -> np.ndarray:
    """(9, 3) SH coefficients of point lights: directions (L, 3), intensities (L, 3) or (L,)."""
    d = np.asarray(dirs, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    i = np.asarray(intensity, dtype=np.float64)
    if i.ndim == 1:
        i = np.repeat(i[:, None], 3, axis=1)
    check(d.ndim == 2 and i.shape == (len(d), 3), "sh_project_lights()", "intensity",
          f"of shape ({len(d)}, 3) or ({len(d)},)", i.shape)
    return sh_basis(d).T @ i


def condition_sh(dome) -> np.ndarray:
    """(C, 9) SH coefficients of each condition's lighting at unit power: the mean of
    :func:`sh_basis` over its LEDs' directions (each LED a point light of equal power, as the
    stage's conditions are lit)."""
    act = np.asarray(dome.active_leds)
    cond = np.asarray(dome.condition_of_led)[act]
    y = sh_basis(np.asarray(dome.led_directions, dtype=np.float64)[act])
    out = np.zeros((dome.n_conditions, 9))
    np.add.at(out, cond, y)
    return out / np.maximum(np.bincount(cond, minlength=dome.n_conditions), 1)[:, None]


def sh_project_conditions(conditions, weights, power) -> np.ndarray:
    """(9, 3) SH coefficients of the lighting ``sum_i weights[i] OLAT_i`` (eq. 5.3).

    conditions: (C, 9) per-condition SH at unit power (:func:`condition_sh`), or (C, 3)
    directions (each condition a point light, as in :func:`sh_olat`). weights (C, 3) or
    (C,), normalized by the powers as the relighting weights are; power (C,). Condition i
    contributes ``weights[i] * power[i]`` times its unit-power SH."""
    c = np.asarray(conditions, dtype=np.float64)
    check(c.ndim == 2 and c.shape[1] in (3, 9), "sh_project_conditions()", "conditions",
          "of shape (C, 9) or (C, 3)", c.shape)
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 1:
        w = np.repeat(w[:, None], 3, axis=1)
    p = np.asarray(power, dtype=np.float64).reshape(-1)
    check(w.shape == (len(c), 3), "sh_project_conditions()", "weights", f"of shape ({len(c)}, 3) or ({len(c)},)",
          w.shape)
    check(p.shape == (len(c),), "sh_project_conditions()", "power", f"of shape ({len(c)},)", p.shape)
    if c.shape[1] == 3:
        return sh_project_lights(c, w * p[:, None])
    return c.T @ (w * p[:, None])


def sh_irradiance(coeffs, normals) -> np.ndarray:
    """(..., 3) irradiance E(n) = sum A_l L_lm Y_lm(n) of (9, 3) coefficients at unit normals (..., 3)."""
    c = np.asarray(coeffs, dtype=np.float64)
    check(c.shape == (9, 3), "sh_irradiance()", "coeffs", "of shape (9, 3)", c.shape)
    return sh_basis(normals) @ (SH_BAND[:, None] * c)


def _valid(normals) -> np.ndarray:
    return np.linalg.norm(np.asarray(normals), axis=-1) > 0.5


def sh_relight(frame_linear, normals, src_coeffs, dst_coeffs, eps: float = 1e-6) -> np.ndarray:
    """Lambertian SH relighting: frame x E_dst(n) / E_src(n) (0 where E_src <= eps or no normal)."""
    f = np.asarray(frame_linear, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    check(f.ndim == 3 and f.shape[-1] == 3, "sh_relight()", "frame_linear", "of shape (H, W, 3)", f.shape)
    check(n.shape == f.shape, "sh_relight()", "normals", f"of shape {f.shape}", n.shape)
    e_src = sh_irradiance(src_coeffs, n)
    e_dst = sh_irradiance(dst_coeffs, n)
    ok = (e_src > eps) & _valid(n)[..., None]
    albedo = np.where(ok, f / np.where(ok, e_src, 1.0), 0.0)
    return (albedo * np.maximum(e_dst, 0.0)).astype(np.float32)


def sh_olat(frame_linear, normals, src_coeffs, cond_dirs, cond_intensity, eps: float = 1e-6) -> np.ndarray:
    """(C, H, W, 3) the SH baseline's OLAT set: each condition a point light (order-2 SH of it)."""
    d = np.asarray(cond_dirs, dtype=np.float64)
    inten = np.asarray(cond_intensity, dtype=np.float64).reshape(len(d), -1)
    out = []
    for c in range(len(d)):
        coeffs = sh_project_lights(d[c:c + 1], np.broadcast_to(inten[c], (1, 3)))
        out.append(sh_relight(frame_linear, normals, src_coeffs, coeffs, eps))
    return np.stack(out)


# -- nearest exemplar + flow ----------------------------------------------------------------------
def _tonemap_u8(img, mask=None) -> np.ndarray:
    """Grey uint8 of a linear image: masked, sqrt, normalized by its 99th percentile."""
    g = np.asarray(img, dtype=np.float64).mean(-1)
    if mask is not None:
        g = g * (np.asarray(mask) > 0.5)
    g = np.sqrt(np.clip(g, 0.0, None))
    hi = np.percentile(g, 99) if g.max() > 0 else 1.0
    return np.clip(g / max(hi, 1e-12) * 230.0, 0, 255).astype(np.uint8)


def thumbnail(img, mask=None, size: int = 32) -> np.ndarray:
    """(size*size,) float feature: the tone-mapped masked image, area-resized, zero mean, unit norm."""
    g = _tonemap_u8(img, mask).astype(np.float32)
    t = cv2.resize(g, (size, size), interpolation=cv2.INTER_AREA).ravel().astype(np.float64)
    t -= t.mean()
    return t / max(np.linalg.norm(t), 1e-12)


def nearest_exemplar(frame_linear, frame_mask, exemplar_images, exemplar_masks) -> tuple[int, np.ndarray]:
    """Index of the exemplar whose interview-lit image is nearest the frame, and all distances (E,)."""
    f = thumbnail(frame_linear, frame_mask)
    d = np.array([np.linalg.norm(f - thumbnail(e, m)) for e, m in zip(exemplar_images, exemplar_masks)])
    return int(np.argmin(d)), d


def dis_flow(frame_linear, frame_mask, exemplar_linear, exemplar_mask) -> np.ndarray:
    """(H, W, 2) flow: the frame's pixel x matches the exemplar's pixel x + flow(x) (OpenCV DIS)."""
    a = _tonemap_u8(frame_linear, frame_mask)
    b = _tonemap_u8(exemplar_linear, exemplar_mask)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    if min(a.shape) < 64:
        dis.setPatchSize(4)
        dis.setPatchStride(2)
    return dis.calc(a, b, None)


def warp_olat(olat, flow) -> np.ndarray:
    """(C, H, W, 3) OLAT set resampled at x + flow(x) (bilinear, border replicated)."""
    o = np.asarray(olat, dtype=np.float32)
    c, h, w, _ = o.shape
    check(flow.shape == (h, w, 2), "warp_olat()", "flow", f"of shape ({h}, {w}, 2)", flow.shape)
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx = gx + flow[..., 0].astype(np.float32)
    my = gy + flow[..., 1].astype(np.float32)
    stack = np.ascontiguousarray(np.moveaxis(o, 0, 2).reshape(h, w, c * 3))
    out = np.empty_like(stack)
    for s in range(0, c * 3, 4):   # cv2.remap: at most 4 channels at a time
        out[..., s:s + 4] = cv2.remap(np.ascontiguousarray(stack[..., s:s + 4]), mx, my, cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REPLICATE).reshape(h, w, -1)
    return np.moveaxis(out.reshape(h, w, c, 3), 2, 0)


def nearest_olat(frame_linear, frame_mask, exemplar_images, exemplar_masks, exemplar_olats) -> tuple[np.ndarray, int]:
    """The nearest-exemplar baseline's OLAT set for a frame, and the exemplar chosen."""
    k, _ = nearest_exemplar(frame_linear, frame_mask, exemplar_images, exemplar_masks)
    flow = dis_flow(frame_linear, frame_mask, exemplar_images[k], exemplar_masks[k])
    return warp_olat(exemplar_olats[k], flow), k
