"""Training and test data for the mesoscopic pipeline (seed 4.4, 4.6): textures extracted
from multi-view renders of digital humans, with exact ground-truth displacement.

Per sample (one identity seed, one expression):

* the subject :func:`vhr.subject.make` (``texture_res = res``) is rendered by the
  ``mvs-12`` rig (whole frames, or with ``crop="face"`` each camera's face window at the
  sensor's full sampling) under flat light, its skin detail shading the images as in a real capture
  (``shading="normalmap"``: the exact tangent-space normal map of the total displacement,
  texel-accurate; ``"emboss"``: ``Subject.render_parts(emboss=True)``, the head subdivided
  and displaced, which only carries detail as fine as the subdivided mesh);
* the images are blended into the UV texture by :func:`vhr.render.texture.extract_texture`
  (the diffuse texture of a capture: flat light, cos^k / visibility weights);
* ground truth: ``disp_total`` / ``disp_medium`` / ``disp_high`` (mm, the subject's own
  split, 29 taps at 4K scaled), and masks: ``skin`` (skin texels, mouth interior out),
  ``face`` (MakeHuman's face region), ``seen`` / ``best_cos`` (the extraction's coverage),
  ``pigment`` (pigment-only texels: see :func:`pigment_mask`).

Flat light: ``light="stage"`` (default) is the flat-lit stage as the face sees it
(:func:`stage_environment`): every LED on, packed edge to edge (a smooth environment, so it
renders with little noise), at full radiance above 30 degrees of elevation, fading linearly
in sin(elevation) to nothing at -30 degrees. The dome's floor ring is dim and far, and the
subject's own shoulders, chest and chair (absent from the head-only render) block the
light from below, so a real "uniformly lit" capture (seed 4.2) is brighter from above:
that makes the irradiance depend on the normal (E ~ 1 + c n_y), and the texture shows the
displacement's slopes. ``light="uniform"`` is a constant white environment over the full
sphere, the ideal limit: a Lambertian surface's irradiance does not depend on its normal
there, only occlusion darkens it, so a normal-mapped texture carries almost no detail.
The stage light shows slopes more than depths, so dark-is-deep's cue (luminance against
displacement, both high-passed) stays weak under both.
``light="dome"`` drives the ``capture-sphere`` LEDs with ``flat(dome, "white")`` (346 small
emitters: very noisy at low spp; 64+ spp needed). ``sampler``: Mitsuba's sampler
(``multijitter``, stratified, halves the noise of ``independent`` at the same spp).

Micro-occlusion (``occlusion=True``, default): a normal map tilts the shading normal but
never shadows, so a normal-mapped fold would receive the light of a flat patch. The skin is
rendered with :func:`occluded_skin_albedo`, its albedo darkened by the relief's horizon-based
visibility (:func:`vhr.subject.skin.micro_occlusion`) with the walls' bounce light, as the
cavities of a real flat-lit capture are. The effect is a few per cent along the deepest folds; the flat skin is unchanged.
The stored ``albedo`` stays the pigment albedo.

Identities are split by seed: the last ``held_out`` identities are never trained on.
Samples are cached on disk, one ``.npz`` each (atomic writes), plus ``manifest.json``; an
existing sample with the same settings is reused, so an interrupted build resumes. Each sample
keeps the seconds it took to make (``render_s`` in the manifest, :func:`render_seconds`).

Reading a split for training and evaluation (seed 4.7; the protocol's choices): every map is
cropped to one square window around the face (:func:`face_window`: MakeHuman's face region of
the shared UV atlas, ``res / 2`` texels a side); the network input is the window's texture
box-downsampled by the SR factor (:func:`vhr.meso.resample.area_down`); the ``eval`` mask keeps the texels of
the window that are skin, in the face region and seen by the rig with a best cosine of at
least 0.5, ``pigment`` the pigment-only texels among them, away from the lips, eyelids, ears
and mouth (:func:`anatomy_margin`; :func:`load_split`).
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from vhr import __version__
from vhr import subject as _subject
from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path, write_text
from vhr.io.images import luminance
from vhr.meso.resample import area_down
from vhr.progress import progress
from vhr.render.crop import CROPS, crop_rig, face_points
from vhr.render.envmap import latlong_directions
from vhr.render.olat import render_envmap, render_patterns
from vhr.render.texture import extract_texture
from vhr.stage.patterns import flat
from vhr.stage.presets import load_rig, load_stage
from vhr.subject.skin import surface_maps
from vhr.subject.template import PARTS

EXPRESSIONS = ("neutral", "smile", "brow-raise", "squint", "frown", "surprise", "jaw-open", "pucker")
FORMAT = 3  # 2: the stage light (light/sampler settings); 3: the low relief in the base mesh, micro-occlusion
LIGHTS = ("stage", "uniform", "dome")
SAMPLERS = ("multijitter", "independent", "stratified", "ldsampler")


@dataclass(frozen=True)
class DatasetConfig:
    """Settings of a dataset build.

    Attributes
    ----------
    identities: number of identity seeds (``first_seed`` .. ``first_seed + identities - 1``).
    expressions: number of expressions per identity (from :data:`EXPRESSIONS`, neutral first).
    res: texture and displacement side (texels).
    held_out: identities kept out of training (the last ones); default ``max(1, identities // 5)``.
    rig, width: camera rig and image width (pixels); default width ``res``.
    spp: samples per pixel; light: "stage", "uniform" or "dome"; shading: "normalmap" or "emboss".
    occlusion: the relief's micro-occlusion in the renders (:func:`occluded_skin_albedo`;
        normal-map shading only: an embossed mesh shadows itself).
    sampler: Mitsuba sampler ("multijitter", "independent", "stratified", "ldsampler").
    cos_power: the extraction's cos^k.
    first_seed: the first identity seed.
    cameras: indices of the rig's cameras to use (default all).
    crop: None: whole frames; "face": every camera reads out the window of its sensor that
        holds the face, at the sensor's full sampling (:func:`vhr.render.crop.crop_rig`;
        with ``width`` 4096 the face is sampled at about 0.09 mm per pixel, which resolves
        the pores: docs/crop.md).
    """

    identities: int = 19
    expressions: int = 6
    res: int = 512
    held_out: int | None = None
    rig: str = "mvs-12"
    width: int | None = None
    spp: int = 36
    light: str = "stage"
    shading: str = "normalmap"
    cos_power: float = 4.0
    first_seed: int = 0
    cameras: tuple[int, ...] | None = None
    sampler: str = "multijitter"
    occlusion: bool = True
    crop: str | None = None

    def __post_init__(self) -> None:
        w = "DatasetConfig()"
        check(self.identities >= 2, w, "identities", ">= 2 (one to train on, one held out)", self.identities)
        check(1 <= self.expressions <= len(EXPRESSIONS), w, "expressions", f"in [1, {len(EXPRESSIONS)}]",
              self.expressions)
        check(self.res >= 64 and (self.res & (self.res - 1)) == 0, w, "res", "a power of two >= 64", self.res)
        ho = max(1, self.identities // 5) if self.held_out is None else int(self.held_out)
        check(1 <= ho < self.identities, w, "held_out", f"in [1, {self.identities - 1}]", ho)
        object.__setattr__(self, "held_out", ho)
        object.__setattr__(self, "width", int(self.width or self.res))
        check(self.width >= 16, w, "width", ">= 16", self.width)
        check(self.spp >= 1, w, "spp", ">= 1", self.spp)
        check(self.light in LIGHTS, w, "light", f"one of {list(LIGHTS)}", self.light)
        check(self.sampler in SAMPLERS, w, "sampler", f"one of {list(SAMPLERS)}", self.sampler)
        check(self.shading in ("normalmap", "emboss"), w, "shading", "'normalmap' or 'emboss'", self.shading)
        check(isinstance(self.occlusion, (bool, np.bool_)), w, "occlusion", "True or False", self.occlusion)
        check(self.crop is None or self.crop in CROPS, w, "crop", f"None or one of {list(CROPS)}", self.crop)
        if self.cameras is not None:
            object.__setattr__(self, "cameras", tuple(int(i) for i in self.cameras))
            check(len(self.cameras) >= 1 and min(self.cameras) >= 0, w, "cameras", "non-empty camera indices",
                  self.cameras)

    @property
    def seeds(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + self.identities))

    @property
    def train_seeds(self) -> list[int]:
        return self.seeds[: self.identities - self.held_out]

    @property
    def test_seeds(self) -> list[int]:
        return self.seeds[self.identities - self.held_out:]

    @property
    def expression_names(self) -> list[str]:
        return list(EXPRESSIONS[: self.expressions])

    def sample_key(self) -> dict:
        """The settings a cached sample must match (the split and counts aside)."""
        d = asdict(self)
        for k in ("identities", "expressions", "held_out", "first_seed"):
            d.pop(k)
        if d["cameras"] is not None:
            d["cameras"] = list(d["cameras"])
        if d["crop"] is None:  # whole frames: the key of the samples built before crops existed
            d.pop("crop")
        return d


def sample_name(seed: int, expression: str) -> str:
    return f"id{int(seed):03d}_{expression}"


def _median_texel_mm(sm) -> float:
    """Median texel size (mm, along u) over the covered texels of a :func:`surface_maps` chart."""
    return float(np.median(np.linalg.norm(np.gradient(sm.position_mm, axis=1)[sm.mask], axis=-1)))


def pigment_mask(subject, threshold: float = 0.12) -> np.ndarray:
    """(H, W) bool: skin texels whose darkness is pigment only (no displacement of its own).

    The albedo of :mod:`vhr.subject.skin` carries no shading, so its local darkening is
    pigment: texels whose albedo luminance is more than ``threshold`` below its Gaussian
    surrounding (sigma 4 mm) are freckles, flat moles, brows and stubble. Removed: lips,
    eyelids, ears, the mouth interior and the skin within :data:`ANATOMY_MARGIN_MM` of them
    (:func:`anatomy_margin`: tone changes there are anatomy, not spots), and the raised moles
    of the ground truth (they are geometry too), with a 1.3x radius.
    """
    import cv2  # lazy, as everywhere in vhr.meso: keeps the package import light

    sk = subject.skin
    res = sk.res
    sm = surface_maps(res)
    y = luminance(sk.albedo)
    sig = max(4.0 / max(_median_texel_mm(sm), 1e-6), 1.0)
    base = cv2.GaussianBlur(y.astype(np.float32), (0, 0), sig, borderType=cv2.BORDER_REFLECT)
    dark = y < (1.0 - threshold) * base
    m = dark & sm.mask & ~anatomy_margin(res)
    P = sm.position_mm
    for s in (s for s in sk.spots if s.raised):
        m &= np.linalg.norm(P - np.asarray(s.position_mm, np.float32), axis=-1) > 1.3 * s.radius_mm
    return m


#: Skin this close to the lips, eyelids, ears or mouth interior is left out of the pigment-only
#: texels: the lips are lighter than the skin (less melanin), so the 4 mm surround of the skin
#: beside them is brighter than that skin, and plain skin next to the lips reads as dark spots.
ANATOMY_MARGIN_MM = 3.0


@functools.lru_cache(maxsize=4)
def anatomy_margin(res: int, margin_mm: float = ANATOMY_MARGIN_MM) -> np.ndarray:
    """(res, res) bool: face-chart texels in, or within ``margin_mm`` of, the lips, eyelids, ears
    or mouth interior (region weight >= 0.1), measured in the chart (its median texel size)."""
    import cv2  # lazy, as everywhere in vhr.meso

    sm = surface_maps(res)
    reg = np.zeros(sm.mask.shape, bool)
    for name in ("lips", "eyelids", "ears", "inside-mouth"):
        reg |= sm.regions[name] >= 0.1
    dist = cv2.distanceTransform((~reg).astype(np.uint8), cv2.DIST_L2, 5) * _median_texel_mm(sm)
    out = dist < float(margin_mm)
    out.flags.writeable = False
    return out


def stage_environment(height: int = 64, full_deg: float = 30.0, zero_deg: float = -30.0) -> np.ndarray:
    """(height, 2 height, 3) lat-long map of the flat-lit stage seen from the face (``light="stage"``).

    Radiance proportional to 1 at elevations >= ``full_deg``, 0 at <= ``zero_deg``, linear in
    sin(elevation) between (row 0 is +Y, :func:`vhr.render.envmap.latlong_directions`), scaled
    so that a surface facing the horizon receives the irradiance of the unit uniform
    environment (pi): there the texture is the albedo, as under ``light="uniform"``; surfaces
    facing up are brighter, facing down darker. See the module docstring for why the light
    from below is missing."""

    check(int(height) >= 4, "stage_environment()", "height", ">= 4", height)
    check(-90.0 <= zero_deg < full_deg <= 90.0, "stage_environment()", "zero_deg/full_deg",
          "-90 <= zero_deg < full_deg <= 90", (zero_deg, full_deg))
    h = int(height)
    dirs, sa = latlong_directions(h)
    lo, hi = np.sin(np.radians(zero_deg)), np.sin(np.radians(full_deg))
    m = np.clip((dirs[..., 1] - lo) / (hi - lo), 0.0, 1.0)
    irr = float(np.sum(m * sa * np.maximum(dirs[..., 2], 0.0)))      # normal +Z (horizontal)
    m = m * (np.pi / irr)
    return np.repeat(m[..., None], 3, axis=2).astype(np.float32)


def occluded_skin_albedo(subject) -> np.ndarray:
    """(res, res, 3) the face chart's albedo as the flat-lit cameras see it: darkened in the
    relief's cavities (:attr:`vhr.subject.skin.SkinTextures.shaded_albedo`, what
    ``Subject.render_parts()`` renders by default)."""

    return subject.skin.shaded_albedo


def _render_views(parts, cameras, cfg: DatasetConfig, seed: int) -> list[np.ndarray]:

    if cfg.light in ("uniform", "stage"):
        hdri = np.ones((16, 32, 3), np.float32) if cfg.light == "uniform" else stage_environment()
        return [render_envmap(parts, cam, hdri, spp=cfg.spp, seed=seed, sampler=cfg.sampler) for cam in cameras]

    dome = load_stage("capture-sphere")
    return [render_patterns(parts, dome, cam, [flat(dome, "white")], spp=cfg.spp, seed=seed,
                            show_progress=False, sampler=cfg.sampler)[0] for cam in cameras]


def skin_mask(skin, maps) -> np.ndarray:
    """(H, W) bool: the skin texels the evaluation scores (``skin.mask`` without the mouth part
    and the mouth's interior); ``maps``: :func:`vhr.subject.skin.surface_maps` of the same res."""

    return skin.mask & (maps.part != PARTS.index("mouth")) & (maps.regions["inside-mouth"] < 0.1)


def face_mm_per_texel(maps, mask: np.ndarray) -> float:
    """Median texel size (mm, along u) on the face region's texels of ``mask``."""
    sel = (maps.regions["face"] > 0.5) & mask
    return float(np.median(np.linalg.norm(np.gradient(maps.position_mm, axis=1)[sel], axis=-1)))


def make_sample(seed: int, expression: str, cfg: DatasetConfig) -> dict:
    """Render and extract one sample (see the module docstring); a dict of arrays."""

    subj = _subject.make(int(seed), expression, texture_res=cfg.res)
    # normal-mapped renders darken the cavities by default (Subject.render_parts); occlusion off: plain albedo
    alb = subj.skin.albedo if cfg.shading == "normalmap" and not cfg.occlusion else None
    parts = subj.render_parts(emboss=cfg.shading == "emboss", albedo=alb)
    cams = load_rig(cfg.rig, width=cfg.width)
    if cfg.cameras is not None:
        check(max(cfg.cameras) < len(cams), "make_sample()", "cameras", f"indices below {len(cams)}", cfg.cameras)
        cams = [cams[i] for i in cfg.cameras]
    if cfg.crop is not None:
        cams = crop_rig(cams, cfg.crop, face_points(subj))
    imgs = _render_views(parts, cams, cfg, int(seed))
    face = next(p for p in parts if p.name == "face")
    ex = extract_texture(imgs, cams, face, cfg.res, occluders=parts, cos_power=cfg.cos_power)
    sk = subj.skin
    sm = surface_maps(cfg.res)
    skin = skin_mask(sk, sm)
    return {
        "texture": ex.texture.astype(np.float32),
        "disp_total": sk.displacement_mm.astype(np.float32),
        "disp_medium": sk.displacement_medium_mm.astype(np.float32),
        "disp_high": sk.displacement_high_mm.astype(np.float32),
        "albedo": sk.albedo.astype(np.float16),
        "pigment": pigment_mask(subj),
        "skin": skin,
        "face": sm.regions["face"] > 0.5,
        "seen": ex.seen,
        "best_cos": ex.best_cos.astype(np.float16),
        "mm_per_texel": np.float32(face_mm_per_texel(sm, sk.mask)),
    }


def _write_npz(path: Path, arrays: dict, meta: dict) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **arrays)


def read_sample(path) -> dict:
    """One cached sample: its arrays and ``meta`` (a dict)."""
    p = Path(path)
    check(p.is_file(), "read_sample()", "path", "an existing sample .npz", str(p))
    try:
        with np.load(p, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - a corrupt file is bad input
        raise InputError(f"read_sample(): 'path' must be a vhr.meso sample, got {str(p)!r} ({exc})") from exc
    out["meta"] = json.loads(str(out["meta"]))
    return out


def _cached_meta(path: Path, key: dict) -> dict | None:
    """The meta of a cached sample made with ``key``'s settings (None: missing, unreadable or
    other settings: rebuild it). Its ``seconds`` is None for samples made before they were timed."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    except Exception:  # noqa: BLE001 - unreadable: rebuild
        return None
    return meta if meta.get("format") == FORMAT and meta.get("settings") == key else None


def render_seconds(ds: "Dataset") -> dict:
    """The cost of making ``ds``'s samples (render, extraction, ground truth), from its manifest:
    ``{"total_s", "per_sample_s", "samples", "timed"}`` over the samples that were timed
    (``timed`` of ``samples``; samples of older builds carry no time)."""
    secs = [e.get("render_s") for e in ds.manifest.get("samples", [])]
    timed = [float(x) for x in secs if x is not None]
    return {"total_s": float(sum(timed)), "per_sample_s": float(np.mean(timed)) if timed else None,
            "samples": len(secs), "timed": len(timed)}


@dataclass
class Dataset:
    """A built dataset on disk: ``root`` with ``manifest.json`` and ``samples/*.npz``."""

    root: Path
    manifest: dict = field(default_factory=dict)

    @classmethod
    def open(cls, root) -> "Dataset":
        root = Path(root)
        mf = root / "manifest.json"
        check(mf.is_file(), "Dataset.open()", "root", "a folder made by 'vhr meso dataset' (with manifest.json)",
              str(root))
        try:
            manifest = json.loads(mf.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"Dataset.open(): 'root' must hold a valid manifest.json, got {exc}") from exc
        check(manifest.get("kind") == "vhr.meso.dataset", "Dataset.open()", "root", "a vhr.meso dataset",
              manifest.get("kind"))
        return cls(root, manifest)

    @property
    def res(self) -> int:
        return int(self.manifest["settings"]["res"])

    def names(self, split: str) -> list[str]:
        check(split in ("train", "test"), "Dataset.names()", "split", "'train' or 'test'", split)
        return [s["name"] for s in self.manifest["samples"] if s["split"] == split]

    def entries(self, split: str) -> list[dict]:
        return [s for s in self.manifest["samples"] if s["split"] == split]

    def load(self, name: str) -> dict:
        return read_sample(self.root / "samples" / f"{name}.npz")


def build(out, cfg: DatasetConfig, show_progress: bool = True) -> Dataset:
    """Build (or complete) a dataset in ``out``; returns it. Cached samples are reused."""
    root = Path(out)
    (root / "samples").mkdir(parents=True, exist_ok=True)
    key = cfg.sample_key()
    jobs = [(s, e) for s in cfg.seeds for e in cfg.expression_names]
    entries = []
    test = set(cfg.test_seeds)
    for seed, expr in progress(jobs, desc="meso dataset", total=len(jobs), disable=not show_progress):
        name = sample_name(seed, expr)
        path = root / "samples" / f"{name}.npz"
        meta = _cached_meta(path, key)
        if meta is not None:
            seconds = meta.get("seconds")
        else:
            t = time.perf_counter()
            arrays = make_sample(seed, expr, cfg)
            seconds = time.perf_counter() - t
            _write_npz(path, arrays, {"format": FORMAT, "settings": key, "seed": int(seed), "expression": expr,
                                      "seconds": seconds})
        entries.append({"name": name, "seed": int(seed), "expression": expr,
                        "split": "test" if seed in test else "train", "render_s": seconds})
    manifest = {"kind": "vhr.meso.dataset", "format": FORMAT, "vhr": __version__, "settings": key,
                "config": asdict(cfg), "train_seeds": cfg.train_seeds, "test_seeds": cfg.test_seeds,
                "expressions": cfg.expression_names, "units": {"displacement": "mm"},
                "samples": entries}
    write_text(root / "manifest.json", json.dumps(manifest, indent=1))
    return Dataset(root, manifest)


def face_window(face: np.ndarray, side: int | None = None) -> tuple[int, int, int]:
    """(row0, col0, side) of a square window centred on the face region's bounding box."""
    res = face.shape[0]
    side = res // 2 if side is None else int(side)
    r, c = np.nonzero(face)
    check(len(r) > 0, "face_window()", "face", "a non-empty face mask", 0)
    cr, cc = (r.min() + r.max() + 1) // 2, (c.min() + c.max() + 1) // 2
    r0 = int(np.clip(cr - side // 2, 0, res - side))
    c0 = int(np.clip(cc - side // 2, 0, res - side))
    return r0, c0, side


def normalize_texture(tex: np.ndarray) -> np.ndarray:
    """Textures are radiance under a unit flat light (about the albedo): clip to [0, 1]."""
    return np.clip(np.asarray(tex, dtype=np.float32), 0.0, 1.0)


_SPLIT_STACKED = ("tex_in", "tex", "total", "medium", "high", "eval", "pigment")


def load_split(ds: Dataset, split: str, scale: int, window=None) -> dict:
    """Arrays of one split, cropped to the face window (module docstring): ``tex_in`` (N, n, n, 3)
    at window / ``scale``; ``tex``, ``total``, ``medium``, ``high``, ``eval``, ``pigment`` at the
    window; per-sample ``seed``, ``expression``, ``name`` lists; ``window`` (row0, col0, side),
    ``mm_per_texel`` (median over the samples) and ``atlas_res``. ``window`` None: the first
    sample's :func:`face_window`."""
    names = ds.names(split)
    check(len(names) > 0, "load_split()", "split", f"a split with samples ('{split}' is empty)", split)
    out = {k: [] for k in _SPLIT_STACKED + ("seed", "expression", "name")}
    mm = []
    for e in ds.entries(split):
        s = ds.load(e["name"])
        if window is None:
            window = face_window(s["face"])
        r0, c0, side = window
        win = (slice(r0, r0 + side), slice(c0, c0 + side))
        tex = normalize_texture(s["texture"][win])
        ev = s["skin"] & s["face"] & s["seen"] & (s["best_cos"].astype(np.float32) >= 0.5)
        out["tex"].append(tex)
        out["tex_in"].append(area_down(tex, scale))
        out["total"].append(s["disp_total"][win])
        out["medium"].append(s["disp_medium"][win])
        out["high"].append(s["disp_high"][win])
        out["eval"].append(ev[win])
        # samples made before the anatomy margin keep their stored mask: the margin applies here too
        out["pigment"].append((ev & s["pigment"] & ~anatomy_margin(ds.res))[win])
        out["seed"].append(e["seed"])
        out["expression"].append(e["expression"])
        out["name"].append(e["name"])
        mm.append(float(s["mm_per_texel"]))
    for k in _SPLIT_STACKED:
        out[k] = np.stack(out[k])
    out["window"] = window
    out["mm_per_texel"] = float(np.median(mm))
    out["atlas_res"] = ds.res
    return out
