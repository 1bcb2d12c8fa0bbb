"""Photometric normals from polarized spherical gradients (Ma et al. 2007; Ghosh et al. 2011).

The per-pixel (or per-texel) algebra of a light-stage scan; :mod:`vhr.recon.scan_fusion`
carries it into the template's UV space over the views, :mod:`vhr.recon.scan_evaluate`
scores it against the digital human.

**Separation** (Ma et al. 2007, sec. 4 "Separating specular and subsurface reflection"):
light scattered under the skin leaves depolarized, so the analyser passes half of it in
both images of a pair; the surface (specular) reflection keeps the LEDs' polarization and
lands in the parallel image. With the LED polarizers passing ``t`` of the unpolarized
light (``capture.json``'s ``led_transmission``, 0.5 for ideal sheets)::

    diffuse  = 2 cross / t            specular = (parallel - cross) / t

both in the radiance the unpolarized dome would give (:func:`separate`). With Ghosh et al.
2011's multi-view arrangement (``ghosh2011``) the cross image keeps a part of the specular
reflection of lights away from the camera's horizon and vertical plane
(docs/polarization.md): the diffuse estimate then holds a little specular, and the
specular one loses twice that.

**Normals from gradient ratios** (Ma et al. 2007, sec. 3): under the gradient pattern
``P_i(w) = (1 + w_i) / 2`` (i = x, y, z) and the full sphere ``P_full = 1``:

- a Lambertian surface with normal n reflects ``int P_i(w) max(0, n.w) dw / int max(0, n.w) dw
  = 1/2 + n_i / 3`` of its full-sphere radiance (Ma 2007 eq. 3-4); normalizing removes the
  factor 2/3, so ``n = normalize(2 L_i / L_full - 1)`` (:func:`diffuse_normals`). Any
  reflectance that is symmetric about n (the Fresnel transmission of the diffuse base) keeps
  the direction; self-occlusion bends it (the "bent normal");
- a specular lobe centred on the reflection vector r reflects ``(1 + r_i) / 2`` of it (Ma
  2007 eq. 5-6, exact for a mirror, the lobe's centroid for a rough one), so
  ``r = normalize(2 S_i / S_full - 1)`` and the normal is the half vector between r and
  the view vector v: ``n = normalize(r + v)`` (Ma 2007 eq. 7; :func:`specular_normals`).

**Diffuse albedo** from the full pattern (Ma 2007 sec. 4; Weyrich et al. 2006 for the
Fresnel factors): under the full sphere (radiance 1, unoccluded) a Lambertian base of
albedo rho reflects radiance rho. Under a dielectric interface of relative index eta
(skin: about 1.4; the simulator's ``pplastic`` skin has F0 = 0.028, eta = 1.40) the light
crosses the interface twice: ``L_full = rho * T_in * (1 - F(cos theta_o))``, with
``T_in = 1 - 2 int_0^1 F(c) c dc`` the hemispherical transmittance of diffuse light and F
the unpolarized Fresnel reflectance (:func:`fresnel_dielectric`, :func:`albedo_from_full`).

**Displacement from normals** (:func:`integrate_height`): the specular normals relative to
the base mesh's are slopes of a height field along the base normal; a weighted screened
Poisson least-squares fit (Nehab et al. 2005, "Efficiently combining positions and normals
for precise 3D geometry": the base mesh keeps the low frequencies, the normals give the high
ones; Bhat et al. 2008 for the screening) integrates them, with ``scipy.sparse``.
"""

from __future__ import annotations

import numpy as np

from vhr.errors import check

#: the pattern order of every stack in this module: x, y, z gradients, then the full sphere
AXES = ("x", "y", "z", "full")
#: skin's relative index of refraction (F0 = 0.028, the simulator's skin; Tuchin's 1.38-1.44)
SKIN_ETA = 1.40


def _stack(a, where: str, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    check(a.ndim >= 1 and a.shape[0] == 4, where, name, "a (4, ...) stack of the x, y, z and full patterns", a.shape)
    return a


def separate(cross, parallel, led_transmission: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(diffuse, specular), each like the inputs: ``2 cross / t`` and ``(parallel - cross) / t``
    (Ma et al. 2007 sec. 4; module docstring). cross, parallel: arrays of one shape (any,
    e.g. (4, H, W) stacks); led_transmission t in (0, 1]: the LED polarizers' share of the
    unpolarized light (0.5 for ideal polarizers), so both come out in the unpolarized dome's
    radiance."""
    c = np.asarray(cross, dtype=np.float64)
    p = np.asarray(parallel, dtype=np.float64)
    check(c.shape == p.shape, "separate()", "parallel", f"the shape of 'cross' {c.shape}", p.shape)
    check(0.0 < float(led_transmission) <= 1.0, "separate()", "led_transmission", "in (0, 1]", led_transmission)
    t = float(led_transmission)
    return 2.0 * c / t, (p - c) / t


def _normalize(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def gradient_ratio_vector(stack, eps: float = 1e-9) -> np.ndarray:
    """(..., 3) ``2 L_i / L_full - 1`` (i = x, y, z) of a (4, ...) x/y/z/full stack (Ma et al.
    2007 eq. 4 and 6, before normalizing); 0 where ``L_full <= eps``."""
    s = _stack(stack, "gradient_ratio_vector()", "stack")
    full = s[3]
    ok = full > eps
    r = 2.0 * s[:3] / np.where(ok, full, 1.0) - 1.0
    r = np.where(ok[None], r, 0.0)
    return np.moveaxis(r, 0, -1)


def diffuse_normals(diffuse, eps: float = 1e-9) -> np.ndarray:
    """(..., 3) unit Lambertian normals ``normalize(2 D_i / D_full - 1)`` from a (4, ...) diffuse
    stack (Ma et al. 2007 eq. 4: the ratio is 1/2 + n_i / 3, normalizing drops the 2/3)."""
    return _normalize(gradient_ratio_vector(diffuse, eps))


def specular_normals(specular, view, eps: float = 1e-9) -> np.ndarray:
    """(..., 3) unit specular normals from a (4, ...) specular stack and the (..., 3) unit view
    vectors (surface to camera): the reflection vector ``r = normalize(2 S_i / S_full - 1)``
    (Ma et al. 2007 eq. 6) and the half vector ``normalize(r + v)`` (eq. 7)."""
    r = _normalize(gradient_ratio_vector(specular, eps))
    v = np.asarray(view, dtype=np.float64)
    check(v.shape == r.shape, "specular_normals()", "view", f"(..., 3) unit vectors of shape {r.shape}", v.shape)
    return _normalize(r + _normalize(v))


def fresnel_dielectric(cos_theta, eta: float = SKIN_ETA) -> np.ndarray:
    """Unpolarized Fresnel reflectance of a dielectric of relative index ``eta`` (> 1) at the
    incidence cosines ``cos_theta`` (from the outside): the mean of the s and p terms."""
    check(float(eta) > 1.0, "fresnel_dielectric()", "eta", "> 1", eta)
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    s2 = 1.0 - c * c
    ct = np.sqrt(np.maximum(1.0 - s2 / (eta * eta), 0.0))
    rs = (c - eta * ct) / np.maximum(c + eta * ct, 1e-30)
    rp = (eta * c - ct) / np.maximum(eta * c + ct, 1e-30)
    return 0.5 * (rs * rs + rp * rp)


def diffuse_transmittance(eta: float = SKIN_ETA, n: int = 2048) -> float:
    """``1 - 2 int_0^1 F(c) c dc``: the share of a uniform sphere's (cosine-weighted) light that
    enters a dielectric of index ``eta`` (midpoint rule with ``n`` steps)."""
    c = (np.arange(n) + 0.5) / n
    return float(1.0 - 2.0 * np.mean(fresnel_dielectric(c, eta) * c))


def albedo_from_full(diffuse_full, cos_view, eta: float | None = SKIN_ETA) -> np.ndarray:
    """Diffuse albedo from the full-sphere diffuse radiance (module docstring): ``D_full /
    (T_in (1 - F(cos_view)))``; ``eta=None``: no Fresnel factors (``D_full`` itself, a
    Lambertian surface's albedo under the unit sphere)."""
    d = np.asarray(diffuse_full, dtype=np.float64)
    if eta is None:
        return d
    return d / (diffuse_transmittance(eta) * (1.0 - fresnel_dielectric(cos_view, eta)))


def slopes_in_frame(normals, base_normals, tangent_u, tangent_v, min_cos: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Height-field slopes (dh/du, dh/dv) per texel of measured unit ``normals`` relative to a
    base surface: (..., 3) base unit normals n and (..., 3) tangents ``tangent_u`` =
    dP/d(column) and ``tangent_v`` = dP/d(row) (any length unit: the slopes come out in that
    unit per texel). A surface displaced by h along n has, to first order, the normal
    ``n - grad h`` with grad h in the tangent plane, so for each tangent t
    ``dh/dt = -(m . t_perp) / (m . n)`` with t_perp the tangent's projection on the plane.
    Texels whose normal is more than acos(min_cos) from the base get slope 0."""
    m = np.asarray(normals, dtype=np.float64)
    n = np.asarray(base_normals, dtype=np.float64)
    mn = np.sum(m * n, axis=-1)
    ok = mn >= min_cos
    out = []
    for t in (tangent_u, tangent_v):
        t = np.asarray(t, dtype=np.float64)
        tp = t - np.sum(t * n, axis=-1, keepdims=True) * n
        out.append(np.where(ok, -np.sum(m * tp, axis=-1) / np.where(ok, mn, 1.0), 0.0))
    return out[0], out[1]


#: the slope equations :func:`integrate_height` can fit
STENCILS = ("edge", "central")


def _slope_equations(m: np.ndarray, idx: np.ndarray, w: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                     stencil: str) -> tuple[list, list, list, list, list]:
    """(rows' equation index, columns, coefficients, right-hand sides, weights) of the slope
    equations of :func:`integrate_height` over the texels ``m`` (numbered by ``idx``)."""
    H, W = m.shape
    rows, cols, vals, rhs, ew = [], [], [], [], []
    k0 = 0
    if stencil == "edge":       # h_j - h_i = (g_i + g_j) / 2 on every edge inside m
        for dr, dc, g in ((0, 1, gx), (1, 0, gy)):
            a = m[: H - dr, : W - dc] & m[dr:, dc:]
            i = idx[: H - dr, : W - dc][a]
            j = idx[dr:, dc:][a]
            rhs.append(0.5 * (g[: H - dr, : W - dc][a] + g[dr:, dc:][a]))
            ew.append(np.sqrt(w[: H - dr, : W - dc][a] * w[dr:, dc:][a]))
            k = np.arange(len(i)) + k0
            k0 += len(i)
            rows += [k, k]
            cols += [j, i]
            vals += [np.ones(len(i)), -np.ones(len(i))]
        return rows, cols, vals, rhs, ew
    for dr, dc, g in ((0, 1, gx), (1, 0, gy)):  # (h_{i+1} - h_{i-1}) / 2 = g_i where both neighbours are in m
        a = m[dr: H - dr, dc: W - dc] & m[: H - 2 * dr, : W - 2 * dc] & m[2 * dr:, 2 * dc:]
        lo = idx[: H - 2 * dr, : W - 2 * dc][a]
        hi = idx[2 * dr:, 2 * dc:][a]
        rhs.append(g[dr: H - dr, dc: W - dc][a])
        ew.append(w[dr: H - dr, dc: W - dc][a])
        k = np.arange(len(lo)) + k0
        k0 += len(lo)
        rows += [k, k]
        cols += [hi, lo]
        vals += [np.full(len(lo), 0.5), np.full(len(lo), -0.5)]
    return rows, cols, vals, rhs, ew


def integrate_height(gx, gy, mask, weight=None, screen: float = 1e-3, tol: float = 1e-8,
                     maxiter: int = 4000, stencil: str = "edge") -> np.ndarray:
    """(H, W) height field h from per-texel slopes: the weighted screened Poisson least-squares
    fit ``sum w (D h - g)^2 + screen sum_i w_i h_i^2`` over the texels in ``mask`` (Nehab et
    al. 2005; Bhat et al. 2008), gx: dh per column, gy: dh per row, in the unit h comes out in.

    ``stencil`` says what a texel's slope is the slope of:

    - ``"edge"``: the height step along each edge inside the mask, ``h_j - h_i``, matched to
      the mean of the two texels' slopes (the classic normal integration). Its response to a
      wave of period p texels is ``cos^2(pi / p)`` per axis: it keeps long waves, halves
      4-texel ones and loses the finest.
    - ``"central"``: the central difference ``(h_{i+1} - h_{i-1}) / 2`` at each texel with
      both neighbours inside the mask, the stencil of ``np.gradient``, by which vhr's normal
      maps (:func:`vhr.subject.skin.normal_map`) and so the renderer's shading normals are
      made: every period but 2 texels (which a central difference does not see; the
      screening holds it at 0) comes back whole.

    ``screen`` (per texel^2) pulls h towards 0: it sets the longest wavelength the normals
    are trusted with, about ``2 pi / sqrt(screen)`` texels; the base mesh holds the longer
    ones. Solved with ``scipy.sparse``: a direct factorization (``splu``) up to 250k texels,
    Jacobi-preconditioned conjugate gradients beyond (the screening keeps the system well
    conditioned). Texels outside ``mask`` are 0.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    where = "integrate_height()"
    gx = np.asarray(gx, dtype=np.float64)
    gy = np.asarray(gy, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    check(gx.shape == gy.shape == mask.shape and gx.ndim == 2, where, "gx/gy/mask", "(H, W) arrays of one shape",
          (gx.shape, gy.shape, mask.shape))
    check(float(screen) > 0.0, where, "screen", "> 0", screen)
    check(stencil in STENCILS, where, "stencil", f"one of {STENCILS}", stencil)
    w = np.ones(mask.shape) if weight is None else np.asarray(weight, dtype=np.float64)
    check(w.shape == mask.shape, where, "weight", f"an (H, W) array like 'mask' {mask.shape}", w.shape)
    m = mask & (w > 0)
    idx = -np.ones(m.shape, np.int64)
    n = int(m.sum())
    out = np.zeros(m.shape)
    if n == 0:
        return out
    idx[m] = np.arange(n)
    rows, cols, vals, rhs, ew = _slope_equations(m, idx, w, gx, gy, stencil)
    rhs = np.concatenate(rhs)
    ew = np.concatenate(ew)
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(rhs), n))
    AtW = A.T.multiply(ew[None]).tocsr()
    wi = w[m]
    M = (AtW @ A + sp.diags(float(screen) * wi)).tocsc()
    b = AtW @ rhs
    if n <= 250_000:
        h = spl.splu(M).solve(b)
    else:
        d = M.diagonal()
        pre = spl.LinearOperator(M.shape, matvec=lambda x: x / d)
        h, _ = spl.cg(M, b, rtol=tol, maxiter=maxiter, M=pre)
    out[m] = h
    return out
