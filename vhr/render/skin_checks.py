"""Checks that the skin carries what the seed's methods need (``vhr validate skin``).

Seed 3.3.4: "the pores, blemishes, and fine wrinkles on a subject's skin provide ample
registration markers across poses"; chapter 4 trains on 4K maps. Four measurements on a
fresh subject, each against exact ground truth:

* **texel size** of the face chart (:func:`vhr.subject.skin.face_mm_per_texel`);
* **pores are visible**: close-ups of the cheeks and the nose, flat-lit (a uniform white
  environment), at 0.1 mm per pixel (:func:`patch_camera`); a multi-scale Laplacian-of-
  Gaussian blob detector (Lindeberg 1998) finds dark dots; detections are matched one to
  one to the generated pores projected into the image (:func:`pore_pixels`). Recall counts
  the pores of at least :data:`MIN_PORE_DIAMETER_MM` (the "visible pores" of Flament et al.
  2015 are >= 250 um; smaller ones are sub-pixel at 0.1 mm); precision counts a detection
  matching any generated pore as right. The detector's threshold is chosen on a validation
  subject (best F1) and scored on other test subjects;
* **registration markers**: a smooth known 2D warp applied to a second render (another
  sampler seed) of the same cheek and forehead patch; OpenCV's DIS flow recovers it; the
  end-point error on the new skin over the legacy skin's (:mod:`vhr.subject.legacy_skin`,
  same warp, same run, same flow settings);
* **no visible seam**: in a flat-lit render, the pixels along the face chart's seam differ
  from their neighbours no more than pixels next to the seam do (the render noise and the
  skin's own texture), :func:`seam_check`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.io.images import luminance
from vhr.mesh import Material, RenderPart
from vhr.stage.camera import Camera

MIN_PORE_DIAMETER_MM = 0.25
PATCHES = {   # name -> (neutral-template point (mm) the patch centres on, the pores' region)
    "cheek-l": ((40.0, -30.0, 25.0), "cheeks"),
    "cheek-r": ((-40.0, -30.0, 25.0), "cheeks"),
    "nose": ((0.0, -22.0, 38.0), "nose"),
    "forehead": ((0.0, 50.0, 22.0), "forehead"),
}
UNIFORM = np.ones((16, 32, 3), np.float32)


def _anchor(subject, point_mm) -> tuple[np.ndarray, np.ndarray]:
    """(position m, unit normal) on ``subject`` at the face-chart vertex nearest a template point."""
    from vhr.mesh import vertex_normals
    from vhr.subject.template import load_template

    t = load_template()
    ids = np.unique(t.faces[t.face_chart])
    k = ids[np.argmin(np.linalg.norm(t.vertices[ids] * 1000.0 - np.asarray(point_mm), axis=1))]
    n = vertex_normals(subject.vertices, subject.skin_faces)[k]
    return subject.vertices[k], n / np.linalg.norm(n)


def patch_camera(subject, patch: str, mm_per_px: float = 0.1, size: int = 256, distance_m: float = 0.25) -> Camera:
    """A camera looking along the skin normal at one of :data:`PATCHES`, ``mm_per_px`` at
    the patch, ``size`` x ``size`` pixels."""
    check(patch in PATCHES, "patch_camera()", "patch", f"one of {tuple(PATCHES)}", patch)
    p, n = _anchor(subject, PATCHES[patch][0])
    f = distance_m / (mm_per_px * 1e-3)
    up = np.array([0.0, 1.0, 0.0]) - n * n[1]
    return Camera.look_at(patch, p + n * distance_m, p, up=up / np.linalg.norm(up), width=size, height=size, focal_px=f)


def render_flat(parts, camera: Camera, spp: int = 64, seed: int = 0) -> np.ndarray:
    """(H, W, 3) linear radiance under a uniform white environment (flat light)."""
    from vhr.render.olat import render_envmap

    return render_envmap(parts, camera, UNIFORM, spp=spp, seed=seed)


# --------------------------------------------------------------------- pores
def pore_world(subject) -> tuple[np.ndarray, np.ndarray]:
    """The subject's pores on its own surface: (positions (N, 3) m, normals (N, 3)), each pore
    carried from the neutral template to the subject by its triangle and barycentrics."""
    from vhr.mesh import vertex_normals

    pores = subject.skin.pores
    f = subject.faces[np.asarray(pores.face)]
    bary = np.asarray(pores.bary, np.float64)
    X = np.einsum("nk,nkc->nc", bary, subject.vertices[f])
    vn = vertex_normals(subject.vertices, subject.skin_faces)
    N = np.einsum("nk,nkc->nc", bary, vn[f])
    return X, N / np.linalg.norm(N, axis=1, keepdims=True)


def pore_pixels(subject, camera: Camera, parts=None) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (M, 2), pore ids (M,)) of the pores visible in ``camera``'s image."""
    from vhr.render.raycast import visible

    X, N = pore_world(subject)
    px = camera.project(X)
    inside = (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] <= camera.width - 1) & (px[:, 1] <= camera.height - 1)
    facing = ((camera.center[None] - X) * N).sum(1) > 0
    ids = np.flatnonzero(inside & facing)
    if len(ids) and parts is not None:
        ids = ids[visible(parts, X[ids], N[ids], camera)]
    return px[ids], ids


def detect_blobs(img: np.ndarray, radii_px=(1.0, 3.0), levels: int = 6, background_px: float = 12.0,
                 edge_ratio: float | None = 3.0, overlap: float | None = 0.1) -> np.ndarray:
    """Dark blobs in a linear image: (K, 4) rows (x, y, radius px, response), strongest first.

    Scale-normalized Laplacian of Gaussian (Lindeberg 1998) of the log luminance (contrast
    independent of the albedo), sigma = r / sqrt(2) over ``levels`` radii; a blob is a local
    maximum over space and scale. ``background_px``: the low-pass removed first (shading).
    Then, as in Lowe 2004 (SIFT, sections 4-4.1): maxima on lines (a crease, a wrinkle) are
    rejected by the ratio of the principal curvatures of the Hessian at the blob's scale
    (kept where tr^2 / det < (edge_ratio + 1)^2 / edge_ratio and det > 0; None: no test),
    and each position is refined to sub-pixel by a quadratic fit of the response along x
    and along y. Last, as skimage's ``blob_log`` prunes: of two blobs whose discs (radius
    sqrt(2) r) overlap by more than ``overlap`` of the smaller disc's area, the weaker goes
    (None: no pruning). Written here rather than calling skimage (not a dependency) because
    the checks need the response of every blob, for a threshold chosen on validation.
    The radii (1-3 px), the background and the sample count of ``vhr validate skin`` (256)
    were chosen on the validation subject (seed 1000) alone, by the best F1 of its patches;
    ``edge_ratio``, ``overlap`` and the sub-pixel step on the validation subjects 1000-1002
    (the best mean F1 of a grid), never on the scored seeds."""
    from scipy import ndimage

    L = np.log(np.maximum(luminance(img), 1e-4)).astype(np.float64)
    L = L - ndimage.gaussian_filter(L, background_px)
    radii = np.geomspace(radii_px[0], radii_px[1], int(levels))
    stack = np.stack([(r * r / 2.0) * ndimage.gaussian_laplace(L, r / np.sqrt(2.0)) for r in radii])  # dark: > 0
    peak = ndimage.maximum_filter(stack, size=(3, 3, 3), mode="nearest")
    s, y, x = np.nonzero((stack == peak) & (stack > 0))
    if edge_ratio is not None:
        s, y, x = _not_edges(L, radii, s, y, x, float(edge_ratio))
    resp = stack[s, y, x]
    xf, yf = _subpixel(stack, s, y, x)
    order = np.argsort(-resp)
    out = np.c_[xf[order], yf[order], radii[s[order]], resp[order]]
    if overlap is not None and len(out):
        out = out[_prune_overlaps(out[:, :2], out[:, 2] * np.sqrt(2.0), float(overlap))]
    return out


def _not_edges(L: np.ndarray, radii: np.ndarray, s, y, x, edge_ratio: float):
    """The maxima (s, y, x) whose Hessian at their scale is blob-like (Lowe 2004, 4.1)."""
    from scipy import ndimage

    ok = np.zeros(len(s), bool)
    for k, r in enumerate(radii):
        m = s == k
        if not m.any():
            continue
        sg = r / np.sqrt(2.0)
        hxx = ndimage.gaussian_filter(L, sg, order=(0, 2))[y[m], x[m]]
        hyy = ndimage.gaussian_filter(L, sg, order=(2, 0))[y[m], x[m]]
        hxy = ndimage.gaussian_filter(L, sg, order=(1, 1))[y[m], x[m]]
        tr, det = hxx + hyy, hxx * hyy - hxy * hxy
        ok[m] = (det > 0) & (tr * tr < det * (edge_ratio + 1.0) ** 2 / edge_ratio)
    return s[ok], y[ok], x[ok]


def _subpixel(stack: np.ndarray, s, y, x) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) refined by a parabola through each maximum and its two neighbours, per axis,
    clipped to half a pixel."""
    _, H, W = stack.shape
    c = stack[s, y, x]

    def step(lo, hi):
        d, dd = (hi - lo) / 2.0, hi + lo - 2.0 * c
        return np.clip(np.where(dd < 0, -d / np.where(dd < 0, dd, -1.0), 0.0), -0.5, 0.5)

    ox = step(stack[s, y, np.maximum(x - 1, 0)], stack[s, y, np.minimum(x + 1, W - 1)])
    oy = step(stack[s, np.maximum(y - 1, 0), x], stack[s, np.minimum(y + 1, H - 1), x])
    return x + ox, y + oy


def _disc_overlap(d: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Area of the intersection of two discs (centre distance d, radii r1, r2) over the
    smaller disc's area."""
    out = np.zeros(len(d))
    inside = d <= np.abs(r1 - r2)
    out[inside] = 1.0
    part = ~inside & (d < r1 + r2)
    dd, a, b = d[part], r1[part], r2[part]
    t1 = np.arccos(np.clip((dd ** 2 + a ** 2 - b ** 2) / (2 * dd * a), -1, 1))
    t2 = np.arccos(np.clip((dd ** 2 + b ** 2 - a ** 2) / (2 * dd * b), -1, 1))
    area = a * a * t1 + b * b * t2 - 0.5 * np.sqrt(np.abs((-dd + a + b) * (dd - a + b) * (dd + a - b) * (dd + a + b)))
    out[part] = area / (np.pi * np.minimum(a, b) ** 2)
    return out


def _prune_overlaps(xy: np.ndarray, radius: np.ndarray, overlap: float) -> np.ndarray:
    """(K,) keep mask: strongest first (the rows' order), a blob goes when its disc overlaps a
    kept stronger one's by more than ``overlap`` of the smaller area."""
    from scipy.spatial import cKDTree

    keep = np.ones(len(xy), bool)
    pairs = cKDTree(xy).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if len(pairs):
        i, j = pairs.min(1), pairs.max(1)
        f = _disc_overlap(np.linalg.norm(xy[i] - xy[j], axis=1), radius[i], radius[j])
        hit = f > overlap
        for a, b in sorted(zip(i[hit].tolist(), j[hit].tolist())):
            if keep[a]:
                keep[b] = False
    return keep


def match(det_xy: np.ndarray, gt_xy: np.ndarray, tol_px: np.ndarray) -> np.ndarray:
    """(K,) index of the ground-truth point each detection matches (-1: none), one to one,
    greedy in the detections' order (strongest first), within ``tol_px`` (per gt point)."""
    from scipy.spatial import cKDTree

    out = np.full(len(det_xy), -1)
    if len(gt_xy) == 0 or len(det_xy) == 0:
        return out
    tree = cKDTree(gt_xy)
    taken = np.zeros(len(gt_xy), bool)
    cand = tree.query_ball_point(det_xy, r=float(np.max(tol_px)))
    for i, c in enumerate(cand):
        if not c:
            continue
        c = np.asarray(c)
        d = np.linalg.norm(gt_xy[c] - det_xy[i], axis=1)
        ok = (~taken[c]) & (d <= tol_px[c])
        if ok.any():
            j = c[ok][np.argmin(d[ok])]
            taken[j] = True
            out[i] = j
    return out


@dataclass(frozen=True)
class PatchPores:
    """Detections and ground truth of one patch: det (K, 4) (x, y, r, response); gt (M, 2)
    pixels; gt_big (M,) bool pores of at least MIN_PORE_DIAMETER_MM; matched (K,) gt index."""

    det: np.ndarray
    gt: np.ndarray
    gt_big: np.ndarray
    matched: np.ndarray

    def scores(self, threshold: float) -> tuple[int, int, int, int]:
        """(true detections, detections, big pores found, big pores) above ``threshold``."""
        keep = self.det[:, 3] >= threshold
        m = self.matched[keep]
        found = np.zeros(len(self.gt), bool)
        found[m[m >= 0]] = True
        return int((m >= 0).sum()), int(keep.sum()), int((found & self.gt_big).sum()), int(self.gt_big.sum())


def patch_pores(subject, parts, patch: str, spp: int = 64, size: int = 256, seed: int = 0) -> PatchPores:
    """Render one patch flat-lit at 0.1 mm/px and match its blobs to the generated pores."""
    cam = patch_camera(subject, patch, size=size)
    img = render_flat(parts, cam, spp=spp, seed=seed)
    det = detect_blobs(img)
    px, ids = pore_pixels(subject, cam, parts)
    border = 8
    keep = (px[:, 0] >= border) & (px[:, 1] >= border) & (px[:, 0] < size - border) & (px[:, 1] < size - border)
    px, ids = px[keep], ids[keep]
    dk = (det[:, 0] >= border) & (det[:, 1] >= border) & (det[:, 0] < size - border) & (det[:, 1] < size - border)
    det = det[dk]
    r_px = np.asarray(subject.skin.pores.radius_mm)[ids] / 0.1
    tol = np.maximum(1.5, r_px)
    matched = match(det[:, :2], px, tol)
    big = 2 * np.asarray(subject.skin.pores.radius_mm)[ids] >= MIN_PORE_DIAMETER_MM
    return PatchPores(det, px, big, matched)


def choose_threshold(results: list[PatchPores]) -> float:
    """The response threshold with the best F1 (recall on the big pores, precision on all)."""
    resp = np.unique(np.concatenate([r.det[:, 3] for r in results]))
    cands = np.quantile(resp, np.linspace(0.0, 0.99, 100)) if len(resp) else np.array([0.0])
    best, best_t = -1.0, float(cands[0])
    for t in cands:
        tp, nd, fb, nb = np.sum([r.scores(t) for r in results], axis=0)
        p, r = tp / max(nd, 1), fb / max(nb, 1)
        f1 = 2 * p * r / max(p + r, 1e-12)
        if f1 > best:
            best, best_t = f1, float(t)
    return best_t


def pore_scores(results: list[PatchPores], threshold: float) -> tuple[float, float]:
    """(recall, precision) summed over patches at ``threshold``."""
    tp, nd, fb, nb = np.sum([r.scores(threshold) for r in results], axis=0)
    return fb / max(nb, 1), tp / max(nd, 1)


# --------------------------------------------------------------------- flow
def smooth_warp(size: int, amplitude_px: float = 3.0, wavelength_px: float = 96.0, seed: int = 0) -> np.ndarray:
    """(H, W, 2) a known smooth displacement field (sums of random low-frequency sinusoids)."""
    rng = np.random.default_rng([int(seed), 31])
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    f = np.zeros((size, size, 2))
    for c in range(2):
        for _ in range(3):
            k = rng.normal(size=2)
            k = k / np.linalg.norm(k) * 2 * np.pi / (wavelength_px * rng.uniform(0.8, 1.5))
            f[..., c] += np.sin(k[0] * x + k[1] * y + rng.uniform(0, 2 * np.pi))
    f *= amplitude_px / max(np.abs(f).max(), 1e-9)
    return f.astype(np.float32)


def to_u8(img: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """8-bit sRGB luminance, exposed so ``ref``'s (default: img's) 99th percentile is 0.9 white."""
    from vhr.io.images import srgb_encode

    L = luminance(img)
    s = 0.9 / max(float(np.percentile(luminance(img if ref is None else ref), 99)), 1e-6)
    return np.clip(srgb_encode(np.clip(L * s, 0, 1)) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def flow_epe(img_a: np.ndarray, img_b: np.ndarray, warp: np.ndarray, border: int = 16) -> float:
    """Mean end-point error (px) of OpenCV's DIS flow (medium preset) recovering ``warp``:
    ``img_b`` warped by it (b'(x) = b(x + warp(x))) against ``img_a``."""
    import cv2

    h, w = warp.shape[:2]
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    bw = cv2.remap(np.ascontiguousarray(img_b, np.float32), x + warp[..., 0], y + warp[..., 1], cv2.INTER_CUBIC,
                   borderMode=cv2.BORDER_REFLECT)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(to_u8(bw, img_a), to_u8(img_a), None)       # bw(x) ~ a(x + flow(x)) = a(x + warp(x))
    e = np.linalg.norm(flow - warp, axis=2)[border:-border, border:-border]
    return float(e.mean())


# --------------------------------------------------------------------- seam
def chart_id_parts(parts) -> list[RenderPart]:
    """The parts recoloured to identify the chart seen in each pixel: face red, head green."""
    col = {"face": (1.0, 0.0, 0.0), "head": (0.0, 1.0, 0.0)}
    return [RenderPart(p.name, p.vertices, p.faces, p.uvs, p.normals,
                       Material(kind="diffuse", albedo=col.get(p.name, (0.0, 0.0, 1.0)))) for p in parts]


def seam_check(parts, camera: Camera, spp: int = 64, seed: int = 0, reference=None) -> dict:
    """The seam between the face chart and the head atlas in one flat-lit render.

    Residual of a pixel: its luminance minus the mean of its 8 neighbours, relative to that
    mean. ``ratio``: the RMS residual of the seam pixels (a face pixel next to a head pixel
    or the reverse) over that of the skin pixels 3-8 px from the seam. Geometry alone makes
    it exceed 1 where the seam follows a fold (the ear's root, the jaw line), so the same
    ratio is measured on the same pixels in a render of ``reference`` (parts with the same
    geometry and no seam there: the legacy single-atlas skin) and ``excess`` = ratio /
    reference ratio (<= ~1: the seam adds nothing visible). Also the render noise (two
    seeds) and the number of seam pixels."""
    import cv2
    from scipy import ndimage

    ids = render_flat(chart_id_parts(parts), camera, spp=4, seed=seed)
    face = (ids[..., 0] > 0.05) & (ids[..., 0] > 2 * ids[..., 1]) & (ids[..., 2] < 0.02)
    head = (ids[..., 1] > 0.05) & (ids[..., 1] > 2 * ids[..., 0]) & (ids[..., 2] < 0.02)
    k = np.ones((3, 3), np.uint8)
    seam = (face & cv2.dilate(head.astype(np.uint8), k).astype(bool)) | (head & cv2.dilate(face.astype(np.uint8), k).astype(bool))
    near = ndimage.distance_transform_edt(~seam)
    skin = face | head
    inner = skin & (ndimage.minimum_filter(skin.astype(np.uint8), 5) > 0)
    seam &= inner
    band = inner & (near >= 3) & (near <= 8)

    def ratio(pp, sd):
        a = luminance(render_flat(pp, camera, spp=spp, seed=sd))
        nb = (ndimage.uniform_filter(a.astype(np.float64), 3) * 9 - a) / 8
        res = (a - nb) / np.maximum(nb, 1e-4)
        rs = float(np.sqrt(np.mean(res[seam] ** 2))) if seam.any() else float("nan")
        rb = float(np.sqrt(np.mean(res[band] ** 2))) if band.any() else float("nan")
        return a, rs, rb

    a, rs, rb = ratio(parts, seed)
    b = luminance(render_flat(parts, camera, spp=spp, seed=seed + 1))
    noise = float(np.sqrt(np.mean(((a - b) / np.maximum(a + b, 1e-4) * 2)[inner] ** 2) / 2)) if inner.any() else float("nan")
    out = {"seam_rms": rs, "band_rms": rb, "ratio": rs / rb if rb > 0 else float("nan"), "noise": noise,
           "seam_px": int(seam.sum())}
    if reference is not None:
        _, rs0, rb0 = ratio(reference, seed)
        out["reference_ratio"] = rs0 / rb0 if rb0 > 0 else float("nan")
        out["excess"] = out["ratio"] / out["reference_ratio"]
    return out


# --------------------------------------------------------------------- the whole validation
def seam_cameras(subject, width: int = 384) -> list[Camera]:
    """A frontal and a three-quarter camera 0.6 m from the head (the hairline, the ears and
    under the chin in view)."""
    c = subject.vertices[subject.vertex_part == 0].mean(0)
    out = []
    for name, az in (("front", 0.0), ("three-quarter", 55.0)):
        a = np.radians(az)
        eye = c + 0.6 * np.array([np.sin(a), 0.05, np.cos(a)])
        out.append(Camera.look_at(name, eye, c, width=width, height=width, fov_deg=26.0))
    return out


def validate_skin(seed: int = 0, res: int = 4096, spp: int = 256, size: int = 256, val_seed: int | None = None,
                  show_progress: bool = True) -> dict:
    """Run the module's checks on fresh subjects (neutral expression): the validation subject
    ``val_seed`` (default ``seed + 1000``) chooses the blob detector's threshold, the test
    subject ``seed`` is scored once. Returns a dict of the numbers and per-patch rows."""
    from vhr.progress import progress
    from vhr.subject import make
    from vhr.subject.legacy_skin import legacy_render_parts
    from vhr.subject.skin import face_mm_per_texel

    check(isinstance(seed, (int, np.integer)) and seed >= 0, "validate_skin()", "seed", "an int >= 0", seed)
    val_seed = int(seed) + 1000 if val_seed is None else int(val_seed)
    check(val_seed != seed, "validate_skin()", "val_seed", "a seed other than the test seed", val_seed)
    steps = progress(total=13, desc="validate skin", disable=not show_progress)
    pore_patches = ("cheek-l", "cheek-r", "nose")
    val = make(val_seed, "neutral", res)
    vparts = val.render_parts()
    vres = []
    for p in pore_patches:
        vres.append(patch_pores(val, vparts, p, spp=spp, size=size, seed=1))
        steps.update()
    thr = choose_threshold(vres)
    del val, vparts
    subj = make(int(seed), "neutral", res)
    parts = subj.render_parts()
    rows, tres = [], []
    for p in pore_patches:
        r = patch_pores(subj, parts, p, spp=spp, size=size, seed=2)
        tres.append(r)
        rc, pr = pore_scores([r], thr)
        rows.append({"check": f"pores {p}", "value": f"recall {rc:.3f} precision {pr:.3f}",
                     "detail": f"{int(r.gt_big.sum())} pores >= {MIN_PORE_DIAMETER_MM} mm, {len(r.gt)} in view"})
        steps.update()
    recall, precision = pore_scores(tres, thr)
    legacy = legacy_render_parts(subj)
    steps.update()
    epe_new, epe_old = [], []
    for k, p in enumerate(("cheek-l", "forehead")):
        cam = patch_camera(subj, p, size=size)
        warp = smooth_warp(size, seed=k)
        for lst, pp in ((epe_new, parts), (epe_old, legacy)):
            a = render_flat(pp, cam, spp=spp, seed=3)
            b = render_flat(pp, cam, spp=spp, seed=4)
            lst.append(flow_epe(a, b, warp))
            steps.update()
        rows.append({"check": f"flow {p}", "value": f"epe {epe_new[-1]:.3f} px (legacy {epe_old[-1]:.3f} px)",
                     "detail": "DIS medium, 3 px smooth warp, 0.1 mm/px"})
    ratio = float(np.mean(epe_new) / max(np.mean(epe_old), 1e-9))
    seams = []
    for cam in seam_cameras(subj):
        s = seam_check(parts, cam, spp=spp, seed=5, reference=legacy)
        seams.append(s)
        rows.append({"check": f"seam {cam.name}", "value": f"excess {s['excess']:.3f}",
                     "detail": f"ratio {s['ratio']:.3f} (legacy skin on the same pixels {s['reference_ratio']:.3f}), "
                               f"noise {s['noise']:.4f}, {s['seam_px']} px"})
        steps.update()
    steps.close()
    mm = face_mm_per_texel(res)
    rows.insert(0, {"check": "face texel", "value": f"{mm:.4f} mm (95th pct)",
                    "detail": f"median {face_mm_per_texel(res, 50.0):.4f} mm at {res}"})
    rows.insert(1, {"check": "pore threshold", "value": f"{thr:.4g}", "detail": f"best F1 on validation seed {val_seed}"})
    return {"face_mm_per_texel": mm, "pore_recall": recall, "pore_precision": precision, "flow_epe_ratio": ratio,
            "epe_new": epe_new, "epe_old": epe_old, "seams": seams, "threshold": thr, "rows": rows,
            "seed": int(seed), "val_seed": val_seed, "res": int(res)}
