"""Image warping and optical flow (seed 3.4.1).

A warp field is an (H, W, 2) float32 map of absolute pixel coordinates: ``field[v, u]``
is where the surface point seen at pixel (u, v) of view k appears in the source image
(view l, or a template photograph). The renderer rasterises mesh 1 into view k writing
view l's projected coordinates of mesh 2, with occluded pixels marked invalid; here:

- :func:`fill_holes`: smooth interpolation of the invalid pixels: a membrane (Laplace) or
  thin-plate (biharmonic, reproduces affine fields) solve with scipy.sparse, or push-pull
  (a masked image pyramid, linear time, for the far background of large frames);
- :func:`smooth_warp_field`: fill, then a small Gaussian blur (``cv2.GaussianBlur``);
- :func:`warp_image`: ``cv2.remap`` of the source image by the field (view l made to
  resemble view k);
- :func:`compute_flow`: DIS (``cv2.DISOpticalFlow``) or DeepFlow (``cv2.optflow``); pairs
  with a known flow to validate them are in :mod:`vhr.recon.flow_pairs`, their timing and
  accuracy in ``benchmarks/recon_flow.py``;
- :func:`concatenate`: the complete correspondence ``field(p + flow(p))``, i.e. the warp
  field warped by the flow (3.4.1 last paragraph).
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vhr.errors import check

FLOW_METHODS = ("dis", "deepflow")


def _grid(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    return u, v


def identity_field(height: int, width: int) -> np.ndarray:
    """(H, W, 2) field mapping every pixel to itself."""
    u, v = _grid(height, width)
    return np.stack([u, v], axis=2)


def _laplace_fill(F: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Harmonic interpolation of the unknown pixels (4-neighbour Laplacian, Dirichlet data)."""
    H, W, C = F.shape
    unk = ~valid
    idx = -np.ones((H, W), dtype=np.int64)
    n = int(unk.sum())
    idx[unk] = np.arange(n)
    rows, cols, vals = [], [], []
    rhs = np.zeros((n, C))
    deg = np.zeros(n)
    ys, xs = np.nonzero(unk)
    me = idx[ys, xs]
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        y2, x2 = ys + dy, xs + dx
        inside = (y2 >= 0) & (y2 < H) & (x2 >= 0) & (x2 < W)
        deg += inside
        y2, x2, mi = y2[inside], x2[inside], me[inside]
        nb = idx[y2, x2]
        isu = nb >= 0
        rows.append(mi[isu])
        cols.append(nb[isu])
        vals.append(-np.ones(int(isu.sum())))
        np.add.at(rhs, mi[~isu], F[y2[~isu], x2[~isu]])
    A = sp.coo_matrix((np.concatenate(vals + [deg]), (np.concatenate(rows + [np.arange(n)]),
                                                     np.concatenate(cols + [np.arange(n)]))), shape=(n, n)).tocsc()
    sol = spla.splu(A).solve(rhs)
    out = F.copy()
    out[unk] = sol
    return out


def _push_pull(F: np.ndarray, w: np.ndarray, binary: bool = False) -> np.ndarray:
    """Masked pyramid fill: average down (premultiplied by the weights), fill up bilinearly.

    binary: the weights are all 0 or 1 (a mask), so the last blend is a selection (the same
    values for finite fields)."""
    H, W, C = F.shape
    if min(H, W) <= 2 or w.min() > 0:
        if w.sum() == 0:
            return np.zeros_like(F)
        fill = (F * w[..., None]).sum((0, 1)) / w.sum()
        return np.where(w[..., None] > 0, F, fill)
    h2, w2 = (H + 1) // 2, (W + 1) // 2
    Fw = F * w[..., None]
    Fp = cv2.resize(Fw, (w2, h2), interpolation=cv2.INTER_AREA).reshape(h2, w2, C)
    wp = cv2.resize(w, (w2, h2), interpolation=cv2.INTER_AREA)
    # the same operations as np.where(wp > 0, Fp / max(wp, 1e-12), 0) and w F + (1 - w) up,
    # written into existing arrays: a third less time, the same values
    coarse = np.divide(Fp, np.maximum(wp, 1e-12)[..., None], out=np.zeros_like(Fp), where=(wp > 0)[..., None])
    np.multiply(wp, 4.0, out=wp)
    coarse = _push_pull(coarse.astype(np.float64, copy=False), np.minimum(wp, 1.0, out=wp))
    up = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR).reshape(H, W, C)
    if binary:
        return np.where(w[..., None] > 0, F, up)
    np.multiply(up, (1.0 - w)[..., None], out=up)
    return np.add(Fw, up, out=Fw)


def _spd_solve(M: sp.csr_matrix, rhs: np.ndarray, max_band_work: float = 4e8) -> np.ndarray:
    """Solve ``M x = rhs`` for a sparse symmetric positive definite (n, n) ``M``; rhs (n, C).

    The fill's unknowns are a band a few pixels wide along the valid region's border, and a
    reverse Cuthill-McKee ordering (scipy.sparse.csgraph) turns such a ring into a matrix of
    small bandwidth b, where LAPACK's banded Cholesky (O(n b^2)) is cheaper than SuperLU's
    general sparse LU (docs/sequence.md, cost per frame); scipy has no sparse Cholesky, hence
    this. Wider bands (``n (b + 1)^2 > max_band_work``, e.g. whole-image holes) go to SuperLU
    in its symmetric mode."""
    import scipy.linalg as sla
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    n = M.shape[0]
    p = reverse_cuthill_mckee(M, symmetric_mode=True)
    c = M[p][:, p].tocoo()
    low = c.row >= c.col
    bw = int((c.row - c.col)[low].max(initial=0))
    if n * (bw + 1) ** 2 <= max_band_work:
        ab = np.zeros((bw + 1, n))
        ab[(c.row - c.col)[low], c.col[low]] = c.data[low]
        x = sla.cho_solve_banded((sla.cholesky_banded(ab, lower=True, check_finite=False), True), rhs[p],
                                 check_finite=False)
        out = np.empty_like(x)
        out[p] = x
        return out
    # a symmetric ordering without pivoting (SuperLU's recipe for symmetric matrices)
    lu = spla.splu(M.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    return lu.solve(rhs)


def _biharmonic_fill(F: np.ndarray, valid: np.ndarray, unknown: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """Discrete thin-plate fill: minimise ``sum u_xx^2 + 2 u_xy^2 + u_yy^2`` over the unknown
    pixels, each second difference taken where its stencil lies in ``valid | unknown``
    (natural boundary conditions), plus ``eps |u - u0|^2`` towards the push-pull fill for
    uniqueness. Affine fields have zero energy, so they are reproduced exactly."""
    H, W, C = F.shape
    dom = (valid | unknown).ravel()
    n = int(unknown.sum())
    idx = -np.ones(H * W, dtype=np.int64)
    idx[np.flatnonzero(unknown)] = np.arange(n)
    u0 = _push_pull(F, valid.astype(np.float64), binary=True)
    # stencil anchors: only pixels whose stencil can reach an unknown one (within one pixel),
    # in raster order, so the kept stencils, rows and matrix are those of the whole image
    near = cv2.dilate(unknown.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    p = np.flatnonzero(near)
    yy, xx = np.divmod(p, W)
    stencils = []
    sel = (xx > 0) & (xx < W - 1)                                      # u_xx
    stencils.append((np.stack([p - 1, p, p + 1], 1)[sel], np.array([1.0, -2.0, 1.0])))
    sel = (yy > 0) & (yy < H - 1)                                      # u_yy
    stencils.append((np.stack([p - W, p, p + W], 1)[sel], np.array([1.0, -2.0, 1.0])))
    sel = (xx < W - 1) & (yy < H - 1)                                  # sqrt(2) u_xy
    r2 = np.sqrt(2.0)
    stencils.append((np.stack([p, p + 1, p + W, p + W + 1], 1)[sel], np.array([r2, -r2, -r2, r2])))
    rows_l, cols_l, vals_l, krow_l, kval_l, kpix_l = [], [], [], [], [], []
    m = 0
    for pts, coef in stencils:
        keep = dom[pts].all(1) & (idx[pts] >= 0).any(1)
        pts = pts[keep]
        k = len(pts)
        r = np.repeat(np.arange(m, m + k), pts.shape[1])
        cvals = np.tile(coef, k)
        cc = idx[pts.ravel()]
        isu = cc >= 0
        rows_l.append(r[isu])
        cols_l.append(cc[isu])
        vals_l.append(cvals[isu])
        krow_l.append(r[~isu])
        kval_l.append(cvals[~isu])
        kpix_l.append(pts.ravel()[~isu])
        m += k
    A = sp.coo_matrix((np.concatenate(vals_l), (np.concatenate(rows_l), np.concatenate(cols_l))), shape=(m, n)).tocsr()
    Ff = F.reshape(-1, C)
    kr, kv, kp = np.concatenate(krow_l), np.concatenate(kval_l), np.concatenate(kpix_l)
    b = -np.stack([np.bincount(kr, kv * Ff[kp, c], m) for c in range(C)], 1)
    M = (A.T @ A + eps * sp.identity(n)).tocsr()
    sol = _spd_solve(M, A.T @ b + eps * u0[unknown])
    out = F.copy()
    out[unknown] = sol
    return out


def fill_holes(field: np.ndarray, valid: np.ndarray, method: str = "auto", *,
               band_px: int | None = None, max_laplace_unknowns: int = 300_000) -> np.ndarray:
    """Smoothly fill the invalid pixels of an (H, W, C) field from the valid ones.

    method:
    - "laplace": harmonic interpolation, one sparse solve; exact for affine fields when the
      holes do not touch the image border (there it has a zero-slope condition);
    - "biharmonic": a discrete thin-plate fill (squared second differences, natural boundary
      conditions), so affine fields are reproduced everywhere, within ``band_px`` pixels of the valid
      region (all holes if None); the rest is then filled by push-pull;
    - "push-pull": a masked image pyramid, linear time, approximate;
    - "auto": biharmonic in a band of ``band_px`` (default 8) pixels, then push-pull;
      plain biharmonic when the holes have at most ``max_laplace_unknowns`` pixels.
    Valid pixels are returned unchanged.
    """
    where = "fill_holes()"
    check(method in ("auto", "laplace", "biharmonic", "push-pull"), where, "method",
          "'auto', 'laplace', 'biharmonic' or 'push-pull'", method)
    check(band_px is None or int(band_px) >= 1, where, "band_px", "None or >= 1", band_px)
    F = np.asarray(field, dtype=np.float64)
    squeeze = F.ndim == 2
    if squeeze:
        F = F[..., None]
    check(F.ndim == 3, where, "field", "an (H, W) or (H, W, C) array", F.shape)
    m = np.asarray(valid, dtype=bool)
    check(m.shape == F.shape[:2], where, "valid", f"shape {F.shape[:2]}", m.shape)
    m = m & np.isfinite(F).all(2)
    check(bool(m.any()), where, "valid", "true somewhere", "no valid pixel")
    F = np.where(m[..., None], F, 0.0)
    holes = int((~m).sum())
    if holes == 0:
        out = F
    elif method == "laplace":
        out = _laplace_fill(F, m)
    elif method == "push-pull":
        out = _push_pull(F, m.astype(np.float64), binary=True)
    else:
        if method == "auto" and band_px is None and holes > max_laplace_unknowns:
            band_px = 8
        if band_px is None:
            unknown = ~m
        else:
            dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)
            unknown = (~m) & (dist <= float(band_px))
        out = _biharmonic_fill(F, m, unknown)
        rest = ~(m | unknown)
        if rest.any():
            out = _push_pull(out, (~rest).astype(np.float64), binary=True)
    out = out.astype(np.float32)
    return out[..., 0] if squeeze else out


def smooth_warp_field(coords: np.ndarray, valid: np.ndarray, *, blur_sigma_px: float = 2.0,
                      method: str = "auto") -> np.ndarray:
    """(H, W, 2) smooth, hole-free warp field from rasterised coordinates (seed 3.4.1).

    coords: (H, W, 2) view-l pixel coordinates written per pixel of view k; valid: (H, W)
    pixels visible in both views. Holes are filled (:func:`fill_holes`; "auto" fills a band
    of ``3 sigma + 2`` pixels biharmonically so the blur sees affine-consistent values next to
    the valid pixels) and the result is blurred by a Gaussian of ``blur_sigma_px`` (0: none).
    """
    check(blur_sigma_px >= 0, "smooth_warp_field()", "blur_sigma_px", ">= 0", blur_sigma_px)
    c = np.asarray(coords, dtype=np.float32)
    check(c.ndim == 3 and c.shape[2] == 2, "smooth_warp_field()", "coords", "an (H, W, 2) array", c.shape)
    band = int(np.ceil(3 * blur_sigma_px)) + 2 if method == "auto" else None
    f = fill_holes(c, valid, method, band_px=band)
    if blur_sigma_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
    return f


def warp_image(image: np.ndarray, field: np.ndarray, *, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """``out[v, u] = image(field[v, u])`` by ``cv2.remap`` (border replicated).

    image: (h, w[, C]) the source (view l); field: (H, W, 2); out: (H, W[, C]) like view k.
    """
    f = np.asarray(field, dtype=np.float32)
    check(f.ndim == 3 and f.shape[2] == 2, "warp_image()", "field", "an (H, W, 2) array", f.shape)
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    return cv2.remap(img, np.ascontiguousarray(f[..., 0]), np.ascontiguousarray(f[..., 1]),
                     interpolation, borderMode=cv2.BORDER_REPLICATE)


def concatenate(field: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """(H, W, 2) complete correspondence k -> l: ``field(p + flow(p))``.

    flow: OpenCV flow from view k to the warped image (``I_k(p) ~ warped(p + flow(p))``);
    since ``warped = I_l o field``, pixel p of view k matches ``field(p + flow(p))`` in l.
    Implemented, as in the seed, by warping the field with the flow.
    """
    f = np.asarray(flow, dtype=np.float32)
    check(f.ndim == 3 and f.shape[2] == 2, "concatenate()", "flow", "an (H, W, 2) flow", f.shape)
    H, W = f.shape[:2]
    u, v = _grid(H, W)
    target = np.stack([u + f[..., 0], v + f[..., 1]], axis=2)
    return warp_image(np.asarray(field, dtype=np.float32), target)


def to_flow(field: np.ndarray) -> np.ndarray:
    """Displacement form ``field(p) - p`` of an absolute (H, W, 2) map."""
    f = np.asarray(field, dtype=np.float32)
    return f - identity_field(*f.shape[:2])


def to_uint8(image: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Grey 8-bit image for the flow methods: mean over channels, scaled from [lo, hi] (default
    the 0.5 and 99.5 percentiles)."""
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 3:
        a = a.mean(2)
    if a.dtype == np.uint8:
        return a
    lo = float(np.percentile(a, 0.5)) if lo is None else lo
    hi = float(np.percentile(a, 99.5)) if hi is None else hi
    return np.clip((a - lo) * (255.0 / max(hi - lo, 1e-12)) + 0.5, 0, 255).astype(np.uint8)


def compute_flow(image0: np.ndarray, image1: np.ndarray, method: str = "dis", *,
                 preset: int = cv2.DISOPTICAL_FLOW_PRESET_MEDIUM, finest_scale: int | None = 0,
                 patch_stride: int | None = None, refine_iterations: int | None = None) -> np.ndarray:
    """(H, W, 2) float32 OpenCV flow with ``image0(p) ~ image1(p + flow(p))``.

    method: "dis" (``cv2.DISOpticalFlow``, ``preset`` one of its presets) or "deepflow"
    (``cv2.optflow.createOptFlow_DeepFlow``, the seed's [106]). Both images are converted
    to 8-bit grey with a common intensity range. finest_scale (DIS): the finest pyramid
    level solved, 0 = full resolution (vhr's default); None keeps the preset's (1 for
    MEDIUM: solved at half resolution and upsampled). Full resolution follows flows that
    vary over a few pixels, at a higher cost per field (``benchmarks/recon_flow.py``
    prints both). patch_stride, refine_iterations (DIS): the patch stride and the variational
    refinement's iterations per level (None: the preset's, 3 and 5 for MEDIUM).
    """
    where = "compute_flow()"
    check(method in FLOW_METHODS, where, "method", f"one of {FLOW_METHODS}", method)
    a = np.asarray(image0)
    b = np.asarray(image1)
    check(a.shape[:2] == b.shape[:2], where, "image1", f"the size of image0 {a.shape[:2]}", b.shape[:2])
    if a.dtype == np.uint8 and b.dtype == np.uint8 and a.ndim == 2 and b.ndim == 2:
        g0, g1 = a, b
    else:
        both = np.concatenate([np.asarray(a, np.float32).ravel(), np.asarray(b, np.float32).ravel()])
        lo, hi = float(np.percentile(both, 0.5)), float(np.percentile(both, 99.5))
        g0, g1 = to_uint8(a, lo, hi), to_uint8(b, lo, hi)
    if method == "dis":
        algo = cv2.DISOpticalFlow_create(preset)
        if finest_scale is not None:
            check(int(finest_scale) >= 0, where, "finest_scale", "an int >= 0 or None", finest_scale)
            algo.setFinestScale(int(finest_scale))
        if patch_stride is not None:
            check(int(patch_stride) >= 1, where, "patch_stride", "an int >= 1 or None", patch_stride)
            algo.setPatchStride(int(patch_stride))
        if refine_iterations is not None:
            check(int(refine_iterations) >= 0, where, "refine_iterations", "an int >= 0 or None", refine_iterations)
            algo.setVariationalRefinementIterations(int(refine_iterations))
    else:
        algo = cv2.optflow.createOptFlow_DeepFlow()
    return algo.calc(g0, g1, None).astype(np.float32)
