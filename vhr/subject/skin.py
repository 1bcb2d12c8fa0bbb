"""Skin textures in the template's UV atlas: albedo, roughness, specular, displacement (mm).

All maps are (H, W[, 3]) float32 with row 0 at v = 1 (the OBJ convention of
:class:`vhr.mesh.Material`). They are procedural, seeded, and defined on the *neutral
template's* surface (a 3D position map rasterized in UV), so a region means the same skin
for every identity.

Albedo (linear RGB): a skin tone mixed from the ethnicity shares, low-frequency blotches,
regions from MakeHuman's UV masks (lips, eyelids, ears, inside of the mouth), brows,
stubble for male subjects, and freckles and moles as pigment. Freckles and "flat" moles
are pigment only: they leave the displacement untouched (the "dark is deep" trap of
seed ch. 4); "raised" moles add a 0.25 mm dome. Both are listed in the ground truth.

Displacement (mm, outward): pores (3D cellular noise, F1 Worley, 0.9 mm cells), fine
creases (ridged noise), and wrinkles whose depth follows the expression weights: forehead
lines (brow raise), crow's feet (smile, squint), nasolabial folds (smile), plus
age-dependent resting wrinkles. The skin's low, broad relief (30 um RMS, 7 mm correlation:
:func:`base_relief_mm`) is in the base mesh, not in the map: a displacement map holds what
the base mesh cannot (seed 4.3: detail "beyond the resolution of a few tens of thousands
vertices in our base mesh"), and the template's 3-7 mm edges carry a 7 mm field.

Seed 4.3 / 4.6 split: the medium band is a Gaussian blur of the total with the seed's
kernel (size 29 at 4K, scaled with the resolution, :func:`split_bands`), the high band the
remainder, so ``total == medium + high`` exactly and vhr.meso's split has exact ground truth.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.mesh import rasterize_uv, vertex_normals
from vhr.subject.template import PARTS, _mask_image, load_template

SEED_KERNEL_4K = 29


# --------------------------------------------------------------------- rasterization
@dataclass(frozen=True, eq=False)
class UVRaster:
    """Which skin triangle covers each texel: face (H, W) int (-1 empty), bary (H, W, 3)."""

    res: int
    face: np.ndarray
    bary: np.ndarray
    nearest: tuple  # (rows, cols) index arrays: nearest covered texel of every texel

    @property
    def mask(self) -> np.ndarray:
        return self.face >= 0

    def interpolate(self, attr_per_corner: np.ndarray) -> np.ndarray:
        """attr (F, 3, C) per face corner -> (H, W, C), filled outside by the nearest texel."""
        f = np.where(self.face >= 0, self.face, 0)
        out = np.einsum("hwk,hwkc->hwc", self.bary, attr_per_corner[f])
        return out[self.nearest]


@functools.lru_cache(maxsize=4)
def skin_raster(res: int) -> UVRaster:
    """The rasterized skin + mouth-interior atlas at ``res`` (cached)."""
    from scipy.ndimage import distance_transform_edt

    t = load_template()
    sk = t.face_part <= PARTS.index("mouth")
    face, bary = rasterize_uv(t.uvs[t.face_uvs[sk]], res)
    ids = np.flatnonzero(sk)
    face = np.where(face >= 0, ids[np.maximum(face, 0)], -1)
    _, ind = distance_transform_edt(face < 0, return_indices=True)
    return UVRaster(res, face, bary, (ind[0], ind[1]))


@dataclass(frozen=True, eq=False)
class SurfaceMaps:
    """Neutral-template surface sampled in UV: position (H,W,3) mm, normal (H,W,3),
    mask (H,W) bool, old body-atlas UV (H,W,2), part (H,W) int, region masks dict (H,W)."""

    position_mm: np.ndarray
    normal: np.ndarray
    mask: np.ndarray
    part: np.ndarray
    regions: dict


@functools.lru_cache(maxsize=4)
def surface_maps(res: int) -> SurfaceMaps:
    import cv2

    t = load_template()
    r = skin_raster(res)
    v = t.vertices * 1000.0
    pos = r.interpolate(v[t.faces][:, :, :])
    vn = vertex_normals(t.vertices, t.faces, default=(0.0, 0.0, 0.0))
    nrm = r.interpolate(vn[t.faces])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=2, keepdims=True), 1e-12)
    uvo = r.interpolate(np.nan_to_num(t.uv_old[t.face_uvs], nan=0.0))
    regions = {}
    for name in ("lips", "eyelids", "ears", "inside-mouth", "face"):
        img = _mask_image(name)
        h, w = img.shape
        mx = (uvo[..., 0] * w - 0.5).astype(np.float32)
        my = ((1 - uvo[..., 1]) * h - 0.5).astype(np.float32)
        regions[name] = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    part = np.where(r.face >= 0, t.face_part[np.maximum(r.face, 0)], -1)[r.nearest]
    return SurfaceMaps(pos, nrm, r.mask, part, regions)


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


def _soft(x, lo, hi):
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _bump(x, c, w):
    return np.exp(-(((x - c) / w) ** 2))


# --------------------------------------------------------------------- ground truth types
@dataclass(frozen=True, eq=False)
class Spot:
    """A pigment spot: UV centre, radius (mm), darkness, raised (geometry) or flat."""

    kind: str          # "freckle" or "mole"
    uv: tuple
    radius_mm: float
    raised: bool


@dataclass(frozen=True, eq=False)
class SkinTextures:
    """Skin maps of one subject and expression (see module docstring).

    albedo (H, W, 3) linear; roughness (H, W); specular (H, W) (Mitsuba principled
    ``specular``); displacement_mm / displacement_medium_mm / displacement_high_mm (H, W);
    mask (H, W) bool covered texels; spots: the pigment spots; wrinkle_weights: the
    expression-driven depth factors used.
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

    @property
    def res(self) -> int:
        return self.albedo.shape[0]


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


SKIN_TONES = {"african": (0.16, 0.085, 0.05), "asian": (0.50, 0.33, 0.22), "caucasian": (0.62, 0.40, 0.31)}


def make_skin(seed: int, identity, expression: dict, res: int = 1024, spots: bool = True,
              parts: bool = False) -> SkinTextures | tuple[SkinTextures, dict]:
    """All skin maps of a subject at ``res`` x ``res`` (``spots=False``: no freckles or moles;
    every other map is unchanged: the spots draw from their own random stream).

    parts: also return the displacement's components, a dict of (H, W) float32 maps (mm):
    ``pores``, ``creases``, ``raised_moles``, ``forehead``, ``crows_feet``,
    ``nasolabial``, whose sum is ``displacement_mm`` (to float rounding): the ground truth
    of what each kind of detail contributes (vhr.meso's per-component ceilings)."""

    check(isinstance(res, (int, np.integer)) and 64 <= res <= 8192, "make_skin()", "texture_res",
          "an int in [64, 8192]", res)
    res = int(res)
    sm = surface_maps(res)
    rng = np.random.default_rng([int(seed), 7])
    P = sm.position_mm
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    ax = np.abs(x)
    N = sm.normal
    front = _soft(N[..., 2], 0.0, 0.5)
    reg = sm.regions
    lips, lids, ears, mouth = reg["lips"], reg["eyelids"], reg["ears"], reg["inside-mouth"]
    mouth = np.maximum(mouth, (sm.part == PARTS.index("mouth")).astype(np.float32))
    mm_per_px = 1.0 / max(float(np.median(np.linalg.norm(np.gradient(P, axis=1)[sm.mask], axis=-1))), 1e-6)

    # ---- albedo
    tone = sum(np.array(SKIN_TONES[e]) * w for e, w in identity.ethnicity.items())
    tone = tone * rng.uniform(0.92, 1.08) * (1 + rng.uniform(-0.04, 0.04, 3))
    blotch = _smooth_noise(rng, res, 12.0 * mm_per_px)
    alb = np.ones((res, res, 3)) * tone
    alb *= (1 + 0.05 * blotch)[..., None]
    red = 0.6 * _bump(ax, 38, 14) * _bump(y, -28, 12) * front + 0.5 * _bump(ax, 0, 8) * _bump(y, -30, 10) * _soft(z, 20, 40)
    red = np.clip(red + 0.5 * ears, 0, 1)
    alb *= (1 + red[..., None] * np.array([0.06, -0.05, -0.04]))
    lip_col = tone * np.array([0.95, 0.55, 0.58])
    alb = alb * (1 - lips[..., None]) + lip_col * lips[..., None]
    alb *= (1 - 0.12 * lids[..., None] * np.array([0.6, 1.0, 0.9]))
    alb = alb * (1 - mouth[..., None]) + np.array([0.32, 0.07, 0.07]) * mouth[..., None]
    # brows (pigment, hairy): an arc above each eye
    yb = 16.5 + 4.0 * (1 - ((ax - 31.0) / 22.0) ** 2)
    brow = _soft(ax, 10, 15) * (1 - _soft(ax, 50, 56)) * _bump(y, yb, 3.5 + 1.2 * (1 - _soft(ax, 12, 30))) * front
    hair = 0.5 + 0.5 * _smooth_noise(rng, res, 0.6 * mm_per_px)
    browa = np.clip(brow * (0.9 + 0.5 * hair), 0, 1) * rng.uniform(0.85, 0.95)
    brow_col = tone * 0.12 + 0.01
    alb = alb * (1 - browa[..., None]) + brow_col * browa[..., None]
    # stubble (male)
    if identity.gender > 0.5:
        beard = (_soft(-y, 38, 48) * _soft(-z, -60, -40) * (1 - _soft(ax, 55, 65))
                 + _bump(y, -50, 5) * (1 - _soft(ax, 20, 26)) * _soft(z, 20, 30)) * (1 - lips) * (1 - mouth)
        beard = np.clip(beard, 0, 1) * (identity.gender - 0.5) * 2
        dots = (worley_f1(P, 0.8, seed + 101, sm.mask) < 0.22).astype(np.float32)
        sa = np.clip(beard * dots * 0.5, 0, 1)
        alb = alb * (1 - sa[..., None]) + (tone * 0.15) * sa[..., None]
    # freckles and moles
    spot_list = []
    srng = np.random.default_rng([int(seed), 7, 1])
    face_texels = np.argwhere(sm.mask & (front > 0.8) & (_soft(y, -55, -50) * (1 - _soft(y, 55, 60)) > 0.5)
                              & (mouth < 0.1) & (lips < 0.1) & (ears < 0.1) & (ax < 58))
    pig = np.zeros((res, res))
    raised_bump = np.zeros((res, res))
    n_frk = int(srng.integers(40, 160) * (0.3 + identity.ethnicity["caucasian"])) if spots else 0
    n_mol = int(srng.integers(4, 9)) if spots else 0
    cheeks = face_texels[np.abs(y[face_texels[:, 0], face_texels[:, 1]] + 10) < 25]
    for k in range(n_frk + n_mol):
        mole = k >= n_frk
        src = face_texels if mole or len(cheeks) == 0 else cheeks
        r_, c_ = src[srng.integers(len(src))]
        rad = float(srng.uniform(1.2, 2.2) if mole else srng.uniform(0.35, 0.9))
        raised = bool(mole and (k - n_frk) % 2 == 1)
        lu = max(float(np.linalg.norm(P[min(r_ + 1, res - 1), c_] - P[r_, c_])), 0.05 * mm_per_px)
        hw = int(np.ceil(2.5 * rad / lu)) + 2
        r0, r1, c0, c1 = max(r_ - hw, 0), min(r_ + hw + 1, res), max(c_ - hw, 0), min(c_ + hw + 1, res)
        dist = np.linalg.norm(P[r0:r1, c0:c1] - P[r_, c_], axis=-1)
        prof = np.clip(1.0 - (dist / rad) ** 2, 0, 1)
        win = pig[r0:r1, c0:c1]
        np.maximum(win, prof ** 0.3 * (0.75 if mole else srng.uniform(0.2, 0.45)), out=win)
        if raised:
            raised_bump[r0:r1, c0:c1] += 0.25 * np.sqrt(prof)
        uvc = ((c_ + 0.5) / res, 1.0 - (r_ + 0.5) / res)
        spot_list.append(Spot("mole" if mole else "freckle", (float(uvc[0]), float(uvc[1])), rad, raised))
    spot_col = tone * np.array([0.35, 0.25, 0.2])
    alb = alb * (1 - pig[..., None]) + spot_col * pig[..., None]

    # ---- displacement (mm)
    w = wrinkle_weights(expression, identity.age)
    f1 = worley_f1(P, 0.9, int(seed), sm.mask)
    pore_depth = 0.05 * (1 + 0.6 * _bump(ax, 0, 10) * _bump(y, -20, 12) + 0.4 * _bump(ax, 35, 15) * _bump(y, -25, 15))
    pores = -pore_depth * np.exp(-((f1 / 0.2) ** 2))
    ridge = 1 - np.abs(_smooth_noise(rng, res, 1.2 * mm_per_px)) / 2.5
    creases = -0.012 * np.clip(ridge, 0, 1) ** 10
    # forehead lines: horizontal, slightly arched
    yy = y - 0.004 * x ** 2
    fh_reg = _soft(y, 26, 32) * (1 - _soft(y, 62, 72)) * (1 - _soft(ax, 40, 55)) * front
    lines = np.clip(np.cos(2 * np.pi * (yy - 30) / 9.0 + 0.4 * _smooth_noise(rng, res, 6 * mm_per_px)), 0, 1) ** 6
    forehead = -0.35 * lines * fh_reg
    # crow's feet: radial lines fanning from each outer eye corner
    cx = np.where(x > 0, 44.0, -44.0)
    dxx, dyy = ax - 44.0, y + 1.0
    rr = np.hypot(dxx, dyy)
    ang = np.arctan2(dyy, dxx)
    cf_reg = _soft(rr, 5, 9) * (1 - _soft(rr, 16, 22)) * _soft(ax, 44, 47) * (1 - lids) * _soft(z, -45, -30)
    crows = -0.22 * np.clip(np.cos(ang * 14.0), 0, 1) ** 8 * cf_reg
    del cx
    # nasolabial folds: from the nose wing down to beyond the mouth corner
    a0, a1 = np.array([17.0, -30.0]), np.array([33.0, -62.0])
    q = np.stack([ax, y], -1)
    tseg = np.clip(((q - a0) @ (a1 - a0)) / ((a1 - a0) @ (a1 - a0)), 0, 1)
    dseg = np.linalg.norm(q - (a0 + tseg[..., None] * (a1 - a0)), axis=-1)
    nasol = -0.9 * np.exp(-((dseg / 2.0) ** 2)) * front * (1 - lips)
    comps = {"pores": pores, "creases": creases, "raised_moles": raised_bump,
             "forehead": forehead * (w["forehead"] + 0.3 * w["rest"]),
             "crows_feet": crows * (w["crows_feet"] + 0.25 * w["rest"]),
             "nasolabial": nasol * (w["nasolabial"] * 0.8 + 0.2 + 0.2 * w["rest"])}
    total = sum(comps.values())
    lipsmooth = 1 - 0.7 * np.maximum(lips, mouth)
    fade = lipsmooth * (1 - ears * 0.5)
    total = (total * lipsmooth).astype(np.float32)
    total = total * (1 - ears * 0.5)
    near = skin_raster(res).nearest
    total = total[near]       # outside the UV islands: the nearest skin texel
    med, high = split_bands(total)

    # ---- roughness / specular
    rough = 0.42 - 0.10 * _bump(ax, 0, 15) * _soft(y, -40, -20) * front - 0.05 * _bump(y, 45, 15) * front
    rough = rough + 0.12 * ears + 0.05 * _smooth_noise(rng, res, 3 * mm_per_px) * 0.3
    rough = rough * (1 - lips) + 0.32 * lips
    rough = rough * (1 - mouth) + 0.2 * mouth
    rough = rough + 0.5 * (-pores) * 2.0
    spec = 0.35 + 0.1 * lips - 0.1 * browa + 0.05 * (1 - front)
    spec = spec * (1 - mouth) + 0.5 * mouth
    out = SkinTextures(
        albedo=np.clip(alb, 0, 1).astype(np.float32), roughness=np.clip(rough, 0.05, 1).astype(np.float32),
        specular=np.clip(spec, 0, 1).astype(np.float32), displacement_mm=total.astype(np.float32),
        displacement_medium_mm=med, displacement_high_mm=high, mask=sm.mask, spots=tuple(spot_list),
        wrinkle_weights=w)
    if not parts:
        return out
    return out, {k: (np.broadcast_to(v, fade.shape) * fade)[near].astype(np.float32) for k, v in comps.items()}


@functools.lru_cache(maxsize=4)
def tangent_frame(res: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lu, lv, hand), each (res, res): the template surface's mm per texel along +u and +v
    and the UV handedness (+-1) against the surface normal, as :func:`normal_map` uses them."""
    sm = surface_maps(res)
    P = sm.position_mm
    dPx = np.gradient(P, axis=1)          # per texel along +u
    dPy = -np.gradient(P, axis=0)         # per texel along +v (rows go down)
    lu = np.maximum(np.linalg.norm(dPx, axis=-1), 1e-6)
    lv = np.maximum(np.linalg.norm(dPy, axis=-1), 1e-6)
    hand = np.sign((np.cross(dPx, dPy) * sm.normal).sum(-1))
    hand[hand == 0] = 1
    return lu, lv, hand


def normal_map(displacement_mm: np.ndarray) -> np.ndarray:
    """Tangent-space normal map (H, W, 3) in [0, 1] of a displacement map, for Mitsuba's
    ``normalmap`` BSDF (frame: s = dp/du projected on the surface, t = n x s)."""
    res = displacement_mm.shape[0]
    sm = surface_maps(res)
    lu, lv, hand = tangent_frame(res)
    h = displacement_mm.astype(np.float64)
    su = np.gradient(h, axis=1) / lu
    sv = -np.gradient(h, axis=0) / lv
    n = np.stack([-su, -sv * hand, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(sm.mask[..., None], n, [0.0, 0.0, 1.0])
    # one texel ring inside the islands has one-sided differences: take the next texel in
    n = n[skin_raster(res).nearest]
    return ((n + 1) * 0.5).astype(np.float32)


def micro_occlusion(displacement_mm: np.ndarray, radius_mm: float = 3.0, directions: int = 8) -> np.ndarray:
    """Ambient visibility (H, W) in (0, 1] of the displacement's relief: the cosine-weighted
    share of the sky a texel sees past its neighbours (horizon-based ambient occlusion of the
    height field, Bavoil et al. 2008 / GTAO, Jimenez et al. 2016: a slice whose horizon sits
    at elevation theta on one side keeps cos^2(theta) of that side's light).

    Why: a tangent-space normal map tilts the shading normal but never shadows, so a normal-
    mapped fold or pore receives the light of a flat patch; in a real flat-lit capture the
    cavities are darker (the cue of "dark is deep", seed ch. 4). The horizons are searched in
    ``directions`` texel directions (8: the compass), out to ``radius_mm`` on the template
    surface (mm per texel from :func:`tangent_frame`); the base surface counts as flat (its
    curvature is rendered by the mesh)."""
    d = np.asarray(displacement_mm, dtype=np.float32)
    res = d.shape[0]
    check(d.ndim == 2 and d.shape[1] == res, "micro_occlusion()", "displacement_mm", "a square (H, W) map", d.shape)
    check(directions in (4, 8), "micro_occlusion()", "directions", "4 or 8", directions)
    lu, lv, _ = tangent_frame(res)
    steps = max(1, int(np.ceil(radius_mm / max(float(np.median(np.minimum(lu, lv))), 1e-6))))
    pad = np.pad(d, steps, mode="edge")
    offs = [(0, 1), (0, -1), (1, 0), (-1, 0)] + ([(1, 1), (1, -1), (-1, 1), (-1, -1)] if directions == 8 else [])
    vis = np.zeros_like(d)
    for dr, dc in offs:
        per = np.hypot(dc * lu, dr * lv).astype(np.float32)         # mm per step in this direction
        tan_max = np.zeros_like(d)
        for k in range(1, steps + 1):
            r = k * per
            shifted = pad[steps + k * dr: steps + k * dr + res, steps + k * dc: steps + k * dc + res]
            t = np.where(r <= radius_mm, (shifted - d) / r, 0.0)
            np.maximum(tan_max, t, out=tan_max)
        vis += 1.0 / (1.0 + tan_max ** 2)                            # cos^2(atan(t))
    return (vis / len(offs)).astype(np.float32)


def occluded_albedo(albedo: np.ndarray, visibility: np.ndarray) -> np.ndarray:
    """The albedo a flat-lit camera sees, (H, W, 3): ``albedo x E`` with the irradiance factor
    ``E = V / (1 - albedo (1 - V))`` of a cavity of visibility V whose walls bounce light
    back (the geometric series of the walls' reflections; V = 1: unchanged). Rendering this
    map with the normal map approximates rendering the relief as geometry."""
    a = np.asarray(albedo, dtype=np.float32)
    v = np.asarray(visibility, dtype=np.float32)[..., None]
    return (a * v / (1.0 - a * (1.0 - v))).astype(np.float32)
