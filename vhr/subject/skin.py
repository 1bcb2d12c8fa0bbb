"""Skin textures in the template's two charts: albedo, roughness, specular, displacement (mm).

All maps are (H, W[, 3]) float32 with row 0 at v = 1 (the OBJ convention of
:class:`vhr.mesh.Material`). They are procedural, seeded, and defined on the *neutral
template's* surface (a 3D position map rasterized in the chart), so a region means the same
skin for every identity, and the face chart and the head atlas agree where they meet.

Charts (:data:`vhr.subject.template.CHARTS`): "face", the face from the hairline to under
the chin and ear to ear, flattened near-isometrically (0.06 mm texels at 4K, the seed's 4K
scans); "head", the rest of the skin and the mouth interior (the repacked MakeHuman atlas).

Albedo (linear RGB): melanin and hemoglobin maps (freckles, moles, small vessels, lips:
:mod:`vhr.subject.pigment`) through a spectral two-layer skin model and colour-science
(:mod:`vhr.subject.chromophores`, in the manner of Donner et al. 2008 and Jimenez et al.
2010), brows, stubble for male subjects. Freckles, vessels and "flat" moles are pigment only:
they leave the displacement untouched (the "dark is deep" trap of seed ch. 4); "raised" moles
add a dome. All are listed in the ground truth.

Displacement (mm, outward), in the face chart: discrete pores with per-region statistics
from the dermatology literature (:mod:`vhr.subject.pores`), fine creases along the skin's
tension lines and expression wrinkles that follow the anatomy (:mod:`vhr.subject.wrinkles`:
forehead lines along the brows, crow's feet from the eye corners, nasolabial folds curving
from the nose wings past the mouth corners), their depth following the expression weights.
The textures ride on the mesh, so pores stretch and compress with it in an expression. The
skin's low, broad relief (30 um RMS, 7 mm correlation: :func:`base_relief_mm`) is in the
base mesh, not in the map: a displacement map holds what the base mesh cannot (seed 4.3:
detail "beyond the resolution of a few tens of thousands vertices in our base mesh").

Appearance under flat light: the relief's ambient visibility (:func:`micro_occlusion`, at the
texel's own scale) darkens pores and folds in normal-mapped renders (:func:`occluded_albedo`),
as the geometry does when embossed; roughness and specular maps make the T-zone oilier and
the pores rougher.

Seed 4.3 / 4.6 split: the medium band is a Gaussian blur of the total with the seed's
kernel (size 29 at 4K, scaled with the resolution, :func:`split_bands`), the high band the
remainder, so ``total == medium + high`` exactly and vhr.meso's split has exact ground truth.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np

from vhr.errors import check, check_int
from vhr.mesh import vertex_normals
from vhr.subject.ramps import bump as _bump
from vhr.subject.ramps import smoothstep
from vhr.subject.ramps import soft as _soft
from vhr.subject.template import CHARTS, PARTS, _mask_image, load_template

SEED_KERNEL_4K = 29


# --------------------------------------------------------------------- rasterization
def check_res(res, where: str, param: str = "texture_res") -> int:
    """A texture side: a power of two in [64, 8192] (1K/2K/4K/8K and the small test sizes)."""
    ok = isinstance(res, (int, np.integer)) and not isinstance(res, bool) and 64 <= res <= 8192 \
        and (int(res) & (int(res) - 1)) == 0
    check(ok, where, param, "a power of two in [64, 8192] (e.g. 1024, 2048, 4096)", res)
    return int(res)


def check_chart(chart, where: str) -> str:
    """A chart name: one of :data:`~vhr.subject.template.CHARTS`, or "atlas" (the legacy single atlas)."""
    check(chart in CHARTS + ("atlas",), where, "chart", f"one of {CHARTS}", chart)
    return chart


_CHUNK = 1 << 20   # texels per vectorized pass (bounds the temporaries at 4K and 8K)


def _threaded(n: int, fn, chunk: int = _CHUNK) -> None:
    """``fn(start, stop)`` over [0, n) in chunks on two threads (numpy releases the GIL in its
    large gathers and arithmetic, so the 4K maps use both cores of a 2-core machine)."""
    from concurrent.futures import ThreadPoolExecutor

    spans = [(a, min(a + chunk, n)) for a in range(0, n, chunk)]
    if len(spans) <= 1:
        for a, b in spans:
            fn(a, b)
        return
    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as ex:
        list(ex.map(lambda ab: fn(*ab), spans))


@dataclass(frozen=True, eq=False)
class UVRaster:
    """Which triangle of a chart covers each texel.

    face (H, W) int32 template triangle id (-1 empty); covered (n,) int32 flat ids of the
    covered texels; affine (F, 3, 3) float64: per template triangle, the barycentrics as
    affine functions of the texel's (column, row): ``l_k = A[k,0] c + A[k,1] r + A[k,2]``;
    near (H*W,) int32: for every texel, the position in ``covered`` of the nearest covered
    texel (itself when covered)."""

    res: int
    chart: str
    face: np.ndarray
    covered: np.ndarray
    affine: np.ndarray
    near: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return self.face >= 0

    @property
    def nearest(self) -> tuple:
        """(rows, cols) index arrays (H, W) of every texel's nearest covered texel."""
        flat = self.covered[self.near].reshape(self.res, self.res)
        return flat // self.res, flat % self.res

    def fill(self, values: np.ndarray) -> np.ndarray:
        """(n, C) or (n,) values of the covered texels -> (H, W, C) / (H, W), every texel
        taking its nearest covered texel's value (the gutter, for filtering at chart borders)."""
        out = np.empty((len(self.near),) + values.shape[1:], values.dtype)
        _threaded(len(self.near), lambda a, b: np.take(values, self.near[a:b], axis=0, out=out[a:b]))
        return out.reshape((self.res, self.res) + values.shape[1:])

    def extend(self, img: np.ndarray) -> np.ndarray:
        """An (H, W[, C]) map with the texels outside the chart set to the nearest covered one."""
        flat = img.reshape((self.res * self.res,) + img.shape[2:])
        return self.fill(flat[self.covered])

    def covered_values(self, attr_per_corner: np.ndarray) -> np.ndarray:
        """attr (F, 3, C) per template triangle corner -> (n, C) float32 at the covered texels
        (linear inside each triangle, continued linearly over the texels its edges cover)."""
        a = np.asarray(attr_per_corner, dtype=np.float64)
        coef = np.einsum("fkj,fkc->fjc", self.affine, a).astype(np.float32)   # (F, 3, C): c, r, 1
        out = np.empty((len(self.covered), a.shape[2]), np.float32)

        def part(s0, s1):
            ids = self.covered[s0:s1]
            k = coef[self.face.ravel()[ids]]
            out[s0:s1] = (k[:, 0] * (ids % self.res).astype(np.float32)[:, None]
                          + k[:, 1] * (ids // self.res).astype(np.float32)[:, None] + k[:, 2])

        _threaded(len(self.covered), part)
        return out


def rasterize_chart(uv_tri: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray]:
    """Rasterize a chart's triangles (F, 3, 2) UVs at texel centres (row 0 at v = 1).

    Returns (face (res, res) int32 index into uv_tri, -1 empty; affine (F, 3, 3): the
    barycentrics of each triangle as affine functions of (column, row)). OpenCV's polygon
    fill (8 sub-pixel bits) writes the ids: at 4K this is several times faster than
    :func:`vhr.mesh.rasterize_uv`'s generic path, and no per-texel barycentrics are stored.
    Texels on a shared edge go to one of the two triangles (the later one)."""
    import cv2

    uv_tri = np.asarray(uv_tri, dtype=np.float64)
    px = np.empty_like(uv_tri)
    px[..., 0] = uv_tri[..., 0] * res - 0.5
    px[..., 1] = (1.0 - uv_tri[..., 1]) * res - 0.5
    face = np.zeros((res, res), np.int32)
    fixed = np.round(px * 256).astype(np.int32)
    for k in range(len(fixed)):
        cv2.fillConvexPoly(face, fixed[k], int(k + 1), lineType=cv2.LINE_8, shift=8)
    face -= 1
    # [c, r, 1] = M @ l  with M's columns the corners: l = inv(M) @ [c, r, 1]
    M = np.concatenate([px.transpose(0, 2, 1), np.ones((len(px), 1, 3))], axis=1)
    det = np.linalg.det(M)
    M[np.abs(det) < 1e-12] += np.eye(3) * 1e-6
    return face, np.linalg.inv(M)


@functools.lru_cache(maxsize=4)
def skin_raster(res: int, chart: str = "face") -> UVRaster:
    """The rasterized ``chart`` ("face": the face chart; "head": the head atlas with the rest of
    the skin and the mouth interior) at ``res`` (cached)."""
    import cv2

    res = check_res(res, "skin_raster()", "res")
    t = load_template()
    sel = np.flatnonzero(t.chart_faces(check_chart(chart, "skin_raster()")))
    face, aff = rasterize_chart(t.uvs[t.chart_uvs(chart)[sel]], res)
    affine = np.zeros((len(t.faces), 3, 3))
    affine[sel] = aff
    face = np.where(face >= 0, sel.astype(np.int32)[np.maximum(face, 0)], -1).astype(np.int32)
    covered = np.flatnonzero(face.ravel() >= 0).astype(np.int32)
    # nearest covered texel of every texel: OpenCV's labelled distance transform labels each
    # pixel with its nearest zero pixel (the covered texels are the zeros), in scan order
    src = (face < 0).astype(np.uint8)
    _, lab = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    near = (lab.ravel() - 1).astype(np.int32)
    return UVRaster(res, chart, face, covered, affine, near)


@dataclass(frozen=True, eq=False)
class SurfaceMaps:
    """The neutral template's surface sampled in one chart: position (H,W,3) float32 mm,
    normal (H,W,3) float32, mask (H,W) bool covered texels, part (H,W) int8, regions: dict
    of MakeHuman's UV masks (lips, eyelids, ears, inside-mouth, face) (H,W) float32 in [0, 1];
    chart: "face" or "head"."""

    position_mm: np.ndarray
    normal: np.ndarray
    mask: np.ndarray
    part: np.ndarray
    regions: dict
    chart: str = "face"

    @property
    def res(self) -> int:
        return self.mask.shape[0]


@functools.lru_cache(maxsize=4)
def surface_maps(res: int, chart: str = "face") -> SurfaceMaps:
    import cv2

    t = load_template()
    r = skin_raster(res, chart)
    vn = vertex_normals(t.vertices, t.faces, default=(0.0, 0.0, 0.0))
    uvo = np.nan_to_num(t.uv_old[t.atlas_uvs], nan=0.0)         # MakeHuman UVs per corner (its seams kept)
    attr = np.concatenate([(t.vertices * 1000.0)[t.faces], vn[t.faces], uvo], axis=2)   # (F, 3, 8)
    vals = r.covered_values(attr)
    nrm = np.ascontiguousarray(vals[:, 3:6])
    nrm /= np.maximum(np.sqrt(np.einsum("nc,nc->n", nrm, nrm)), 1e-12)[:, None]
    nrm = r.fill(nrm)
    pos = r.fill(np.ascontiguousarray(vals[:, 0:3]))
    h, w = _mask_image("face").shape
    mxy = vals[:, 6:8] * np.array([w, -h], np.float32) + np.array([-0.5, h - 0.5], np.float32)
    del vals
    mxy = r.fill(mxy)
    mx, my = np.ascontiguousarray(mxy[..., 0]), np.ascontiguousarray(mxy[..., 1])
    del mxy
    regions = {}
    for name in ("lips", "eyelids", "ears", "inside-mouth", "face"):
        img = _mask_image(name)
        check(img.shape == _mask_image("face").shape, "surface_maps()", f"MakeHuman mask {name!r}",
              f"a {_mask_image('face').shape} image like the face mask", img.shape)
        regions[name] = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    del mx, my
    part = r.fill(t.face_part[r.face.ravel()[r.covered]])
    for a in (pos, nrm, part, *regions.values()):
        a.setflags(write=False)
    return SurfaceMaps(pos, nrm, r.mask, part, regions, r.chart)


# --------------------------------------------------------------------- noise
def _smooth_noise(rng, res: int, sigma_px: float) -> np.ndarray:
    import cv2

    n = rng.standard_normal((res, res)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), max(sigma_px, 0.3))
    return n / max(float(n.std()), 1e-9)


def base_relief_mm(seed: int, points_mm: np.ndarray, rms_mm: float = 0.03, length_mm: float = 7.0,
                   features: int = 256) -> np.ndarray:
    """The skin's low relief (mm, outward) at (N, 3) neutral-template points (mm): a smooth
    Gaussian random field (squared-exponential correlation of length ``length_mm``, ``rms_mm``
    RMS) drawn as random Fourier features (Rahimi & Recht 2007), so it is defined on the
    surface itself, free of UV seams and of the texture resolution. :func:`vhr.subject.make`
    displaces the skin vertices by it along their normals (the base mesh's share of the detail)."""
    rng = np.random.default_rng([int(seed), 7, 2])
    w = rng.standard_normal((int(features), 3)) / float(length_mm)
    b = rng.uniform(0.0, 2 * np.pi, int(features))
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    return (rms_mm * np.sqrt(2.0 / features) * np.cos(p @ w.T + b).sum(1)).astype(np.float64)


def worley_f1(p_mm: np.ndarray, cell_mm: float, seed: int, mask: np.ndarray | None = None) -> np.ndarray:
    """Distance (mm) to the nearest feature point of a jittered 3D grid (one point per cell);
    evaluated where ``mask`` is True (elsewhere 0)."""
    shape = p_mm.shape[:-1]
    m = np.ones(shape, bool) if mask is None else mask
    q = (p_mm[m] / cell_mm).astype(np.float64)
    base = np.floor(q).astype(np.int64)
    frac = (q - base).astype(np.float32)
    best = np.full(len(q), np.inf, np.float32)
    s = np.int64((seed * 2654435761) & 0xFFFFFFFF)
    for dx in (-1, 0, 1):
        hx = (base[:, 0] + dx) * 73856093
        for dy in (-1, 0, 1):
            hxy = hx ^ ((base[:, 1] + dy) * 19349663) ^ s
            for dz in (-1, 0, 1):
                h = (hxy ^ ((base[:, 2] + dz) * 83492791)) & 0xFFFFFFFF
                h = (h * 2246822519) & 0xFFFFFFFF
                jx = (h & 1023).astype(np.float32) / 1023.0 + dx - frac[:, 0]
                jy = ((h >> 10) & 1023).astype(np.float32) / 1023.0 + dy - frac[:, 1]
                jz = ((h >> 20) & 1023).astype(np.float32) / 1023.0 + dz - frac[:, 2]
                np.minimum(best, jx * jx + jy * jy + jz * jz, out=best)
    out = np.zeros(shape, np.float32)
    out[m] = np.sqrt(best) * cell_mm
    return out


# --------------------------------------------------------------------- ground truth types
@dataclass(frozen=True, eq=False)
class SkinTextures:
    """Skin maps of one subject and expression in one chart (see module docstring).

    chart: "face" or "head". albedo (H, W, 3) linear (the chromophores' reflectance, no
    shading); cavity (H, W) in (0, 1]: the relief's ambient visibility (:func:`micro_occlusion`)
    that normal-mapped renders multiply in (:func:`occluded_albedo`); melanin, hemoglobin
    (H, W) volume fractions; roughness (H, W); specular (H, W) (Mitsuba principled
    ``specular``); displacement_mm / displacement_medium_mm / displacement_high_mm (H, W);
    mask (H, W) bool covered texels; spots: the pigment spots (:mod:`vhr.subject.pigment`);
    pores: :class:`vhr.subject.pores.Pores` (the face chart's; None in the head atlas);
    wrinkle_weights: the expression-driven depth factors used.
    """

    albedo: np.ndarray
    roughness: np.ndarray
    specular: np.ndarray
    displacement_mm: np.ndarray
    displacement_medium_mm: np.ndarray
    displacement_high_mm: np.ndarray
    mask: np.ndarray
    spots: tuple
    wrinkle_weights: dict
    chart: str = "face"
    cavity: np.ndarray | None = None
    melanin: np.ndarray | None = None
    hemoglobin: np.ndarray | None = None
    pores: object = None

    @property
    def res(self) -> int:
        return self.albedo.shape[0]

    @property
    def shaded_albedo(self) -> np.ndarray:
        """(H, W, 3): the albedo with the cavities' occlusion (what a normal-mapped render uses)."""
        return self.albedo if self.cavity is None else occluded_albedo(self.albedo, self.cavity)


def split_bands(d: np.ndarray, ksize_4k: int = SEED_KERNEL_4K) -> tuple[np.ndarray, np.ndarray]:
    """Seed 4.6: medium = Gaussian(d) with the 29-tap-at-4K kernel scaled to d's resolution,
    high = d - medium. Returns (medium, high), float32."""
    import cv2

    res = d.shape[1]
    sigma4k = 0.3 * ((ksize_4k - 1) * 0.5 - 1) + 0.8   # OpenCV's sigma for a 29-tap kernel
    sigma = sigma4k * res / 4096.0
    d = d.astype(np.float32)
    med = cv2.GaussianBlur(d, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) if sigma > 0.05 else d.copy()
    return med, d - med


def wrinkle_weights(expr: dict, age: float) -> dict:
    """Depth factors in [0, 1] of the expression wrinkles from the expression weights."""
    g = expr.get
    brow = max(g("browInnerUp", 0.0), 0.5 * (g("browOuterUpLeft", 0.0) + g("browOuterUpRight", 0.0)),
               0.5 * (g("mh:eyebrows-left-up", 0.0) + g("mh:eyebrows-right-up", 0.0)))
    smile = 0.5 * (g("mouthSmileLeft", 0.0) + g("mouthSmileRight", 0.0))
    squint = max(0.5 * (g("eyeSquintLeft", 0.0) + g("eyeSquintRight", 0.0)),
                 0.5 * (g("cheekSquintLeft", 0.0) + g("cheekSquintRight", 0.0)))
    rest = float(np.clip((age - 0.5) / 0.5, 0, 1))
    return {"forehead": float(brow), "crows_feet": float(min(1.0, max(squint, 0.8 * smile))),
            "nasolabial": float(smile), "rest": rest}


@functools.lru_cache(maxsize=8)
def face_mm_per_texel(res: int, percentile: float = 95.0) -> float:
    """The face chart's texel size (mm) at ``res``: the given percentile over its covered
    texels of the larger of the two texel edges (95: "at most" for all but the 5 % most
    stretched texels)."""
    lu, lv, _ = tangent_frame(check_res(res, "face_mm_per_texel()", "res"), "face")
    m = skin_raster(res, "face").mask
    return float(np.percentile(np.maximum(lu, lv)[m], percentile))


BORDER_FADE_MM = (1.0, 5.0)   # micro-detail fades in from the face chart's border over these distances


def border_fade(res: int, chart: str = "face") -> np.ndarray:
    """(H, W) float32 in [0, 1]: 0 at the chart's border, 1 from :data:`BORDER_FADE_MM` [1] in
    (mm on the surface): the face chart's micro-detail (pores, creases) fades out towards the
    seam with the head atlas, whose coarser texels cannot hold it, so the seam stays invisible."""
    import cv2

    r = skin_raster(res, chart)
    lu, lv, _ = tangent_frame(res, chart)
    mm = float(np.median(np.minimum(lu, lv)[r.mask]))
    dist = cv2.distanceTransform(r.mask.astype(np.uint8), cv2.DIST_L2, 5) * mm
    return smoothstep(dist, *BORDER_FADE_MM).astype(np.float32)


#: stubble: the radius (mm) of a shaved hair's dark dot, and the share of follicles with a hair
STUBBLE_DOT_MM = 0.22
STUBBLE_SHARE = 0.85


def stubble_dots(points_mm: np.ndarray, pores, seed: int) -> np.ndarray:
    """(N,) bool: which template points (N, 3) mm lie on a shaved hair's dark dot.

    Beard hair grows out of the pilosebaceous follicles whose openings are the pores
    (:mod:`vhr.subject.pores`), so a hair's dot is centred on a pore: a
    :data:`STUBBLE_SHARE` of the pores carry one, of radius :data:`STUBBLE_DOT_MM`. Where
    there are no pore positions (``pores=None``: the head atlas, which has no pores), the
    follicles are the feature points of a 0.8 mm jittered grid (:func:`worley_f1`)."""
    from scipy.spatial import cKDTree

    if len(points_mm) == 0:
        return np.zeros(0, bool)
    if pores is None:
        return worley_f1(points_mm, 0.8, seed + 101) < STUBBLE_DOT_MM
    hair = np.random.default_rng([int(seed), 101]).random(len(pores.position_mm)) < STUBBLE_SHARE
    centres = pores.position_mm[hair]
    if len(centres) == 0:
        return np.zeros(len(points_mm), bool)
    d, _ = cKDTree(centres).query(points_mm, distance_upper_bound=STUBBLE_DOT_MM, workers=2)
    return d < STUBBLE_DOT_MM


_PORES: dict = {}


def subject_pores(seed: int, identity):
    """The pores of an identity (:func:`vhr.subject.pores.sample_pores` on the face chart's
    triangles of the neutral template; kept per seed and identity for the process)."""
    import json

    from vhr.subject.pores import sample_pores

    key = (int(seed), json.dumps(identity.to_dict(), sort_keys=True))
    if key not in _PORES:
        t = load_template()
        if len(_PORES) >= 8:
            _PORES.pop(next(iter(_PORES)))
        _PORES[key] = sample_pores(int(seed), identity, t.vertices * 1000.0, t.faces, t.face_chart)
    return _PORES[key]


def make_skin(seed: int, identity, expression: dict, res: int = 1024, spots: bool = True,
              parts: bool = False, chart: str = "face") -> SkinTextures | tuple[SkinTextures, dict]:
    """All skin maps of a subject in ``chart`` at ``res`` x ``res`` (``spots=False``: no
    freckles, moles or vessels; every other map is unchanged: the spots draw from their own
    random stream).

    The face chart holds the micro-geometry (pores :mod:`vhr.subject.pores`, creases and
    expression wrinkles :mod:`vhr.subject.wrinkles`), faded out at its border; the head atlas
    holds the pigment and raised moles only. Pigment comes from melanin and hemoglobin maps
    (:mod:`vhr.subject.pigment`) through a spectral skin model (:mod:`vhr.subject.chromophores`).

    parts: also return the displacement's components, a dict of (H, W) float32 maps (mm):
    ``pores``, ``creases``, ``raised_moles``, ``forehead``, ``crows_feet``,
    ``nasolabial``, whose sum is ``displacement_mm`` (to float rounding): the ground truth
    of what each kind of detail contributes (vhr.meso's per-component ceilings)."""
    import cv2

    from vhr.subject.pigment import albedo_from_chromophores, chromophore_maps, raised_bump_mm
    from vhr.subject.pores import splat_pores
    from vhr.subject.wrinkles import expression_wrinkles, fine_creases

    res = check_res(res, "make_skin()", "texture_res")
    chart = check_chart(chart, "make_skin()")
    sm = surface_maps(res, chart)
    lu, lv, _ = tangent_frame(res, chart)
    rng = np.random.default_rng([int(seed), 7])
    P = sm.position_mm
    reg = sm.regions
    lips, ears = reg["lips"], reg["ears"]
    mouth = np.maximum(reg["inside-mouth"], (sm.part == PARTS.index("mouth")).astype(np.float32))
    # smooth masks (brows, beard, T-zone: mm-scale) on a quarter-resolution copy, upsampled
    lo = surface_maps(res // 4, chart) if res >= 1024 else sm
    up = (lambda a: cv2.resize(np.asarray(a, np.float32), (res, res), interpolation=cv2.INTER_LINEAR)) \
        if lo is not sm else (lambda a: np.asarray(a, np.float32))
    x, y, z = (lo.position_mm[..., k] for k in range(3))
    ax = np.abs(x)
    front = _soft(lo.normal[..., 2], 0.0, 0.5)

    # ---- pigment: chromophores -> spectral reflectance -> linear sRGB
    chrom = chromophore_maps(int(seed), identity, sm, lu, lv, spots=spots)
    alb = albedo_from_chromophores(chrom)
    # brows (hair: pigment on the skin map): an arc above each eye, strands from a 3D field
    yb = 16.5 + 4.0 * (1 - ((ax - 31.0) / 22.0) ** 2)
    brow = up(_soft(ax, 10, 15) * (1 - _soft(ax, 50, 56)) * _bump(y, yb, 3.5 + 1.2 * (1 - _soft(ax, 12, 30))) * front)
    hair = np.cos((2 * np.pi / 0.7) * (P @ np.array([0.9, 0.35, 0.2], np.float32)))
    hair *= 0.2
    hair += 1.0                                          # 0.8 + 0.4 * (0.5 + 0.5 cos)
    browa = np.clip(brow * hair, 0, 1) * np.float32(rng.uniform(0.85, 0.95))
    del hair, brow
    fm = np.flatnonzero((up(front) > 0.5).ravel() & sm.mask.ravel())[::37]     # a sample of the front skin
    tone = np.median(alb.reshape(-1, 3)[fm], axis=0) if len(fm) else alb[sm.mask][::97].mean(0)
    brow_col = (tone * 0.12 + 0.01).astype(np.float32)
    alb += browa[..., None] * (brow_col - alb)
    if identity.gender > 0.5:   # stubble: a shaved hair's dark dot at the follicles of the beard area
        beard = up((_soft(-y, 38, 48) * _soft(-z, -60, -40) * (1 - _soft(ax, 55, 65))
                    + _bump(y, -50, 5) * (1 - _soft(ax, 20, 26)) * _soft(z, 20, 30)))
        beard *= (1 - lips) * (1 - mouth)
        beard = np.clip(beard, 0, 1) * (identity.gender - 0.5) * 2
        on = sm.mask & (beard > 0.01)
        dots = np.zeros(beard.shape, np.float32)
        dots[on] = stubble_dots(P[on], subject_pores(int(seed), identity) if chart == "face" else None, seed)
        sa = np.clip(beard * dots * 0.5, 0, 1)
        alb += sa[..., None] * ((tone * 0.15).astype(np.float32) - alb)
        del beard, dots, sa
    alb += mouth[..., None] * (np.array([0.32, 0.07, 0.07], np.float32) - alb)

    # ---- displacement (mm)
    w = wrinkle_weights(expression, identity.age)
    raised = raised_bump_mm(chrom, sm).astype(np.float32)
    zero = np.zeros(sm.mask.shape, np.float32)
    if chart == "face":
        fade = border_fade(res, chart)
        pores = splat_pores(subject_pores(int(seed), identity), sm, lu, lv)
        pores *= fade
        creases = fine_creases(int(seed), sm, lu, lv)
        creases *= fade
        wr = expression_wrinkles(sm, int(seed))
        del fade
    else:
        pores = creases = zero
        wr = {"forehead": zero, "crows_feet": zero, "nasolabial": zero}
    lipsmooth = (1 - 0.7 * np.maximum(lips, mouth)) * (1 - ears * 0.5)
    comps = {"pores": pores, "creases": creases, "raised_moles": raised,
             "forehead": wr["forehead"] * np.float32(w["forehead"] + 0.3 * w["rest"]),
             "crows_feet": wr["crows_feet"] * np.float32(w["crows_feet"] + 0.25 * w["rest"]),
             "nasolabial": wr["nasolabial"] * np.float32(w["nasolabial"] * 0.8 + 0.2 + 0.2 * w["rest"])}
    del wr, pores, creases, raised
    total = np.zeros(sm.mask.shape, np.float32)
    for k in comps:
        if comps[k] is not zero:
            comps[k] = comps[k] * lipsmooth
            total += comps[k]
            if not parts and k != "pores":
                comps[k] = None                 # 64 MB a map at 4K: freed as soon as it is summed
    # the cavities first: its temporaries are the build's peak, so the fewest maps are alive
    depth_n = np.clip(comps["pores"] * np.float32(-1 / 0.05), 0, 1)
    if not parts:
        comps["pores"] = None
    cavity = micro_occlusion(total, radius_mm=3.0, chart=chart) if chart == "face" else None
    med, high = split_bands(total)

    # ---- roughness / specular: an oilier T-zone (forehead centre, nose, chin), rougher pores
    tzone = up(np.clip(_bump(ax, 0, 14) * _soft(y, -120, -95) * (1 - _soft(y, 70, 85))
                       + _bump(ax, 0, 30) * _soft(y, 25, 40) * (1 - _soft(y, 70, 85)), 0, 1) * front)
    f32 = np.float32
    rough = tzone * f32(-0.13)        # 0.45 - 0.13 T + 0.12 ears + 0.12 pore depth, in place (4K maps)
    rough += f32(0.45)
    rough += ears * f32(0.12)
    rough += depth_n * f32(0.12)
    rough += lips * (f32(0.32) - rough)
    rough += mouth * (f32(0.2) - rough)
    spec = tzone * f32(0.10)          # 0.32 + 0.1 T + 0.1 lips - 0.1 brows - 0.08 pore depth
    del tzone
    spec += f32(0.32)
    spec += lips * f32(0.1)
    spec -= browa * f32(0.1)
    spec -= depth_n * f32(0.08)
    spec += mouth * (f32(0.5) - spec)
    del depth_n, lipsmooth, browa
    np.clip(alb, 0, 1, out=alb)
    out = SkinTextures(
        albedo=alb.astype(np.float32, copy=False), roughness=np.clip(rough, 0.05, 1).astype(np.float32),
        specular=np.clip(spec, 0, 1).astype(np.float32), displacement_mm=total,
        displacement_medium_mm=med, displacement_high_mm=high, mask=sm.mask, spots=tuple(chrom.spots),
        wrinkle_weights=w, chart=chart, cavity=cavity, melanin=chrom.melanin, hemoglobin=chrom.hemoglobin,
        pores=subject_pores(int(seed), identity) if chart == "face" else None)
    if not parts:
        return out
    return out, comps


@functools.lru_cache(maxsize=4)
def tangent_frame(res: int, chart: str = "face") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lu, lv, hand), each (res, res) float32: the template surface's mm per texel along +u
    and +v in ``chart`` and the UV handedness (+-1) against the surface normal, as
    :func:`normal_map` uses them. Exact per triangle (the chart is affine inside each),
    from the rasterizer's barycentric coefficients; outside the chart, the nearest texel's."""
    t = load_template()
    r = skin_raster(res, chart)
    P = t.vertices[t.faces] * 1000.0                                   # (F, 3 corners, 3)
    dPc = np.einsum("fk,fkc->fc", r.affine[:, :, 0], P)               # mm per texel column (+u)
    dPr = np.einsum("fk,fkc->fc", r.affine[:, :, 1], P)               # mm per texel row (-v)
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    lu_f = np.maximum(np.linalg.norm(dPc, axis=1), 1e-6).astype(np.float32)
    lv_f = np.maximum(np.linalg.norm(dPr, axis=1), 1e-6).astype(np.float32)
    hand_f = -np.sign((np.cross(dPc, dPr) * n).sum(1)).astype(np.float32)
    hand_f[hand_f == 0] = 1
    f = r.face.ravel()[r.covered]
    lu, lv, hand = r.fill(lu_f[f]), r.fill(lv_f[f]), r.fill(hand_f[f])
    for a in (lu, lv, hand):
        a.setflags(write=False)
    return lu, lv, hand


def normal_map(displacement_mm: np.ndarray, chart: str = "face") -> np.ndarray:
    """Tangent-space normal map (H, W, 3) float32 in [0, 1] of a displacement map of
    ``chart``, for Mitsuba's ``normalmap`` BSDF (frame: s = dp/du projected on the surface,
    t = n x s)."""
    res = displacement_mm.shape[0]
    lu, lv, hand = tangent_frame(res, chart)
    h = np.asarray(displacement_mm, dtype=np.float32)
    su = np.gradient(h, axis=1) / lu
    sv = -np.gradient(h, axis=0) / lv
    sv *= hand
    inv = 1.0 / np.sqrt(1.0 + su * su + sv * sv)
    n = np.stack([-su * inv, -sv * inv, inv], -1)
    del su, sv, inv
    # outside the chart: the nearest covered texel's normal (the gutter, for filtering)
    n = skin_raster(res, chart).extend(n)
    n += 1.0
    n *= 0.5
    return n


@functools.lru_cache(maxsize=16)
def _texel_mm(res: int, chart: str) -> float:
    """The median texel edge (mm) of ``chart`` at ``res``."""
    lu, lv, _ = tangent_frame(res, chart)
    return float(np.median(np.minimum(lu, lv)[skin_raster(res, chart).mask]))


_OFFSETS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _horizon_tangents(d: np.ndarray, texel_mm: float, radius_mm: float, samples: int, offs):
    """Per direction of ``offs``: (H, W) the steepest horizon slope within ``radius_mm``,
    sampled at up to ``samples`` geometrically spaced steps of ``texel_mm`` (the chart is
    near-isometric: one texel size for the whole map)."""
    H, W = d.shape
    steps = max(1, int(np.ceil(radius_mm / max(texel_mm, 1e-6))))
    ks = np.unique(np.round(np.geomspace(1, steps, int(samples))).astype(int))
    pad = np.pad(d, steps, mode="edge")
    t = np.empty_like(d)
    for dr, dc in offs:
        tan_max = np.zeros_like(d)
        per = float(np.hypot(dr, dc)) * texel_mm
        for k in ks:
            if k * per > radius_mm * 1.001:
                continue
            np.subtract(pad[steps + k * dr: steps + k * dr + H, steps + k * dc: steps + k * dc + W], d, out=t)
            t *= 1.0 / (k * per)
            np.maximum(tan_max, t, out=tan_max)
        yield tan_max


def micro_occlusion(displacement_mm: np.ndarray, radius_mm: float = 3.0, directions: int = 8,
                    chart: str = "face", samples: int = 6, fine_mm: float = 0.5) -> np.ndarray:
    """Ambient visibility (H, W) in (0, 1] of the displacement's relief: the cosine-weighted
    share of the sky a texel sees past its neighbours (horizon-based ambient occlusion of the
    height field, Bavoil et al. 2008 / GTAO, Jimenez et al. 2016: a slice whose horizon sits
    at elevation theta on one side keeps cos^2(theta) of that side's light).

    Why: a tangent-space normal map tilts the shading normal but never shadows, so a normal-
    mapped fold or pore receives the light of a flat patch; in a real flat-lit capture the
    cavities are darker (the cue of "dark is deep", seed ch. 4) and pores read as dark dots.
    The horizons are searched in ``directions`` texel directions (8: the compass) at up to
    ``samples`` geometrically spaced distances (as HBAO samples its horizons), in two scales
    on maps of 1K and more: out to ``fine_mm`` at the map's own texels (pores, creases), out
    to ``radius_mm`` on a quarter-resolution copy (folds, wrinkles), the steeper horizon of
    the two per direction. Texel sizes on the template surface from :func:`tangent_frame`;
    the base surface counts as flat (the mesh renders its curvature)."""
    import cv2

    d = np.asarray(displacement_mm, dtype=np.float32)
    res = d.shape[0]
    check(d.ndim == 2 and d.shape[1] == res, "micro_occlusion()", "displacement_mm", "a square (H, W) map", d.shape)
    check(directions in (4, 8), "micro_occlusion()", "directions", "4 or 8", directions)
    check_int(samples, "micro_occlusion()", "samples", 1)
    texel = _texel_mm(res, chart)
    offs = _OFFSETS[:directions]
    two = res >= 1024 and radius_mm > 2 * fine_mm
    fine_r, fine_n = (fine_mm, 4) if two else (radius_mm, samples)
    coarse = None
    if two:   # the coarse horizons, whole (a quarter-resolution map per direction: small)
        lo = res // 4
        dl = cv2.resize(d, (lo, lo), interpolation=cv2.INTER_AREA)
        coarse = list(_horizon_tangents(dl, _texel_mm(lo, chart), radius_mm, samples, offs))
    halo = max(1, int(np.ceil(fine_r / max(texel, 1e-6))))
    vis = np.empty_like(d)

    def band(r0: int, r1: int) -> None:
        """Rows [r0, r1): the fine horizons on the band and a halo of their reach, the coarse
        ones upsampled from the band's quarter-resolution rows (and one more on each side)."""
        h0, h1 = max(r0 - halo, 0), min(r1 + halo, res)
        acc = np.zeros((r1 - r0, res), np.float32)
        if two:
            c0, c1 = max(r0 // 4 - 1, 0), min(-(-r1 // 4) + 1, res // 4)
        for k, tan in enumerate(_horizon_tangents(d[h0:h1], texel, fine_r, fine_n, offs)):
            tan = tan[r0 - h0: r1 - h0]
            if two:
                upc = cv2.resize(coarse[k][c0:c1], (res, (c1 - c0) * 4), interpolation=cv2.INTER_LINEAR)
                np.maximum(tan, upc[r0 - 4 * c0: r1 - 4 * c0], out=tan)
            tan *= tan
            tan += 1.0
            np.reciprocal(tan, out=tan)
            acc += tan                                                     # cos^2(atan(t))
        vis[r0:r1] = acc

    # bands of rows (multiples of 4 texels) on two threads: numpy releases the GIL, and the
    # temporaries stay a band's size (this is the 4K build's peak of memory otherwise)
    step = max(4, -(-res // 8) // 4 * 4) if res >= 1024 else res
    spans = [(r, min(r + step, res)) for r in range(0, res, step)]
    if len(spans) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=2) as ex:
            list(ex.map(lambda ab: band(*ab), spans))
    else:
        band(0, res)
    vis *= 1.0 / len(offs)
    return vis


def occluded_albedo(albedo: np.ndarray, visibility: np.ndarray) -> np.ndarray:
    """The albedo a flat-lit camera sees, (H, W, 3): ``albedo x E`` with the irradiance factor
    ``E = V / (1 - albedo (1 - V))`` of a cavity of visibility V whose walls bounce light
    back (the geometric series of the walls' reflections; V = 1: unchanged). Rendering this
    map with the normal map approximates rendering the relief as geometry."""
    a = np.asarray(albedo, dtype=np.float32)
    v = np.asarray(visibility, dtype=np.float32)[..., None]
    return (a * v / (1.0 - a * (1.0 - v))).astype(np.float32)
