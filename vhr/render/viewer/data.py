"""What the relighting page needs, computed once on the server, and the weights it computes.

The page relights with the seed's voronoi projection (5.2.1, :func:`vhr.render.envmap.env_weights`):
each HDRI pixel's radiance x solid angle goes to the condition whose LEDs are nearest its
direction. Rotating a lat-long map about the vertical axis by a whole number of columns
only moves its pixels along their rows, so the server sends, once per map, the condition
of every pixel direction (``cond``, (H, W) uint16, at rotation 0) and every pixel's
radiance x solid angle (``contrib``, (H, W, 3) float32); for a rotation of ``s`` columns
the page adds ``contrib[i, j]`` to condition ``cond[i, (j - s) mod W]``. A rotation
between two whole columns blends the two neighbouring shifts linearly. At whole columns
(multiples of 360 / W degrees: 0.3516 deg for the built-in 1024-wide maps) the weights
equal :func:`~vhr.render.envmap.env_weights` of the same map exactly;
:func:`viewer_weights` is the page's computation in numpy.

The OLAT stack goes to the page as half floats ``OLAT_i / (p_i * scale)`` (``p_i`` the
condition's power, ``scale`` the largest such value, so the texture holds [0, 1]); the
page's per-pixel sum is ``sum_i (w_i * scale) * texel_i``, which is
:func:`vhr.render.relighting.relight` ``(stack, w, p)``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check

MAX_HDRI_HEIGHT = 512       # maps taller than this are area-downsampled (integral kept)
TEXTURE_BUDGET = 768 << 20  # bytes of half-float OLAT texture per camera the page is sent
REFERENCE_DIR = "reference"  # <OLAT_DIR>/reference/index.json + EXRs: ground truth beside the set
WHERE = "vhr view"


@dataclass(eq=False)
class ViewerSet:
    """An OLAT set as the viewer shows it.

    images: (K, C, H, W, 3) float32 linear (resized to the viewer's size).
    power: (C,) condition power; directions: (C, 3) unit condition directions;
    solid_angles: (C,) sr. cameras: K names. references: dicts with ``camera`` (index),
    ``hdri``, ``rotate_deg``, ``label``, ``image`` ((H, W, 3) float32 at the viewer's size).
    """

    images: np.ndarray
    manifest: dict
    power: np.ndarray
    directions: np.ndarray
    solid_angles: np.ndarray
    cameras: list[str]
    references: list[dict] = field(default_factory=list)
    source: str = ""
    original_size: tuple[int, int] = (0, 0)
    _cond_cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_conditions(self) -> int:
        return self.images.shape[1]

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) of the images the page gets."""
        return self.images.shape[2], self.images.shape[3]

    def dome(self):
        from vhr.render.olat import dome_from_manifest

        return dome_from_manifest(self.manifest["dome"])

    def condition_map(self, height: int) -> np.ndarray:
        """(height, 2 height) uint16: the condition of each lat-long pixel direction (rotation 0)."""
        if height not in self._cond_cache:
            from scipy.spatial import cKDTree

            from vhr.render.envmap import latlong_directions

            # Dome.nearest_condition's rule (the nearest active LED's condition), by a k-d
            # tree: nearest in chord length is nearest in angle (a brute-force argmax over
            # 931 LEDs x 524k pixels took seconds)
            dome = self.dome()
            act = dome.active_leds
            d, _ = latlong_directions(height)
            _, i = cKDTree(dome.led_directions[act]).query(d.reshape(-1, 3))
            cond = dome.condition_of_led[act[i]].reshape(height, 2 * height)
            self._cond_cache[height] = cond.astype(np.uint16)
        return self._cond_cache[height]

    def meta(self) -> dict:
        """The JSON the page starts from."""
        H, W = self.size
        return {
            "source": self.source, "width": W, "height": H, "original_size": list(self.original_size),
            "n_conditions": self.n_conditions, "cameras": self.cameras,
            "stage": self.manifest["dome"].get("name", ""),
            "directions": np.round(self.directions, 6).tolist(),
            "power": self.power.tolist(), "solid_angles": self.solid_angles.tolist(),
            "references": [{k: r[k] for k in ("camera", "hdri", "rotate_deg", "label")} for r in self.references],
            "texture_bytes": int(H * W * 3 * 2 * self.n_conditions),
        }


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    if img.shape[:2] == tuple(size):
        return np.asarray(img, dtype=np.float32)
    return cv2.resize(np.asarray(img, dtype=np.float32), (size[1], size[0]), interpolation=cv2.INTER_AREA)


def viewer_size(shape_hw: tuple[int, int], n_conditions: int, max_size: int | None,
                budget: int = TEXTURE_BUDGET) -> tuple[int, int]:
    """(H, W) the page gets: the longest side at most ``max_size`` and the half-float
    texture (C x H x W x 3 x 2 bytes) within ``budget``; aspect kept."""
    H, W = shape_hw
    f = 1.0
    if max_size:
        f = min(f, max_size / max(H, W))
    f = min(f, float(np.sqrt(budget / (n_conditions * H * W * 6.0))))
    return (max(1, int(H * f)), max(1, int(W * f))) if f < 1 else (H, W)


def from_olat(olat, references=(), max_size: int | None = 512, source: str = "") -> ViewerSet:
    """A :class:`ViewerSet` of an in-memory :class:`~vhr.render.olat.OLATSet` (resized to fit)."""
    imgs = np.asarray(olat.images, dtype=np.float32)
    check(imgs.ndim == 5 and imgs.shape[-1] == 3 and imgs.shape[1] >= 1, WHERE, "olat",
          "a (K, C, H, W, 3) stack with at least one condition", imgs.shape)
    K, C, H, W, _ = imgs.shape
    size = viewer_size((H, W), C, max_size)
    if size != (H, W):
        imgs = np.stack([np.stack([_resize(imgs[k, c], size) for c in range(C)]) for k in range(K)])
    conds = olat.manifest["dome"]["conditions"]
    refs = []
    for r in references:
        refs.append(dict(r, image=_resize(r["image"], size)))
    return ViewerSet(
        images=imgs, manifest=olat.manifest,
        power=np.array([c["power"] for c in conds], dtype=np.float64),
        directions=np.array([c["direction"] for c in conds], dtype=np.float64).reshape(C, 3),
        solid_angles=np.array([c.get("solid_angle_sr", 0.0) for c in conds], dtype=np.float64),
        cameras=[c["name"] for c in olat.manifest["cameras"]], references=refs, source=source,
        original_size=(H, W))


def load_viewer_set(path, max_size: int | None = 512) -> ViewerSet:
    """The OLAT set in folder ``path`` (from ``vhr olat render``) and its references."""
    from vhr.render.olat import OLATSet

    p = Path(path)
    want = "a folder written by 'vhr olat render' (manifest.json and <camera>/olat_<c>.exr)"
    check(p.is_dir(), WHERE, "OLAT_DIR", want, str(p))
    check((p / "manifest.json").is_file(), WHERE, "OLAT_DIR", want + "; it has no manifest.json", str(p))
    try:
        man = json.loads((p / "manifest.json").read_text())
        files = list(man.get("files") or [])
        n = int(man["dome"]["n_conditions"])
        cams = [c["name"] for c in man["cameras"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{WHERE}: 'OLAT_DIR' {str(p)!r} has no valid vhr OLAT manifest ({exc})") from exc
    check(n >= 1 and len(cams) >= 1, WHERE, "OLAT_DIR", "a set with at least one condition and one camera",
          f"{n} conditions, {len(cams)} cameras in {p}")
    files = files or [f"{c}/olat_{i:03d}.exr" for c in cams for i in range(n)]
    missing = [f for f in files if not (p / f).is_file()]
    check(not missing, WHERE, "OLAT_DIR", f"a folder holding its {len(files)} OLAT images",
          f"{len(missing)} missing in {p} (first {missing[0] if missing else ''})")
    olat = OLATSet.load(p)
    return from_olat(olat, read_references(p, cams), max_size=max_size, source=str(p))


# -- references (ground truth beside an OLAT set) ------------------------------------------

def _ref_index(olat_dir: Path) -> list[dict]:
    idx = Path(olat_dir) / REFERENCE_DIR / "index.json"
    if not idx.is_file():
        return []
    from vhr.io.atomic import read_json

    data = read_json(idx, WHERE)
    check(isinstance(data, list), WHERE, str(idx), "a JSON list of references", type(data).__name__)
    return data


def read_references(olat_dir, cameras: list[str]) -> list[dict]:
    """The references listed in ``<olat_dir>/reference/index.json`` with their images."""
    from vhr.io.images import read_exr

    out = []
    for r in _ref_index(Path(olat_dir)):
        try:
            cam = cameras.index(r["camera"])
            img = read_exr(Path(olat_dir) / REFERENCE_DIR / r["file"])
            out.append({"camera": cam, "hdri": str(r["hdri"]), "rotate_deg": float(r["rotate_deg"]),
                        "label": str(r.get("label", "reference")), "image": img})
        except (KeyError, ValueError, TypeError) as exc:
            raise InputError(f"{WHERE}: reference {r!r} in {olat_dir}/{REFERENCE_DIR}/index.json is not valid "
                             f"(needs camera, hdri, rotate_deg, file; {exc})") from exc
    return out


def write_reference(olat_dir, camera: str, hdri: str, rotate_deg: float, image: np.ndarray,
                    label: str = "Mitsuba envmap render") -> Path:
    """Store ``image`` (linear (H, W, 3)) as the ground truth of ``camera`` under built-in HDRI
    ``hdri`` rotated ``rotate_deg``: ``<olat_dir>/reference/<camera>_<hdri>_<deg>.exr`` and a
    line of ``index.json`` (both written atomically); the viewer shows it side by side."""
    from vhr.io.atomic import write_text
    from vhr.io.images import write_exr

    d = Path(olat_dir) / REFERENCE_DIR
    name = re.sub(r"[^A-Za-z0-9._-]", "_", f"{camera}_{hdri}_{float(rotate_deg):g}") + ".exr"
    from vhr.io.atomic import atomic_path

    with atomic_path(d / name) as tmp:
        write_exr(tmp, image)
    idx = [r for r in _ref_index(Path(olat_dir)) if r.get("file") != name]
    idx.append({"camera": camera, "hdri": hdri, "rotate_deg": float(rotate_deg), "file": name, "label": label})
    write_text(d / "index.json", json.dumps(idx, indent=1))
    return d / name


# -- payloads --------------------------------------------------------------------------------

def olat_texture(vs: ViewerSet, camera: int) -> tuple[np.ndarray, float]:
    """((C, H, W, 3) float16 ``OLAT_i / (p_i scale)``, ``scale``) for one camera."""
    inv = 1.0 / vs.power
    scale = float(max(float(vs.images[camera][c].max()) * inv[c] for c in range(vs.n_conditions)))
    scale = scale if scale > 0 else 1.0
    out = np.empty(vs.images.shape[1:], dtype=np.float16)
    for c in range(vs.n_conditions):  # one condition at a time: no float64 copy of the stack
        out[c] = vs.images[camera][c] * np.float32(inv[c] / scale)
    return out, scale


def hdri_tables(vs: ViewerSet, hdri) -> tuple[np.ndarray, np.ndarray]:
    """(cond (H, W) uint16, contrib (H, W, 3) float32) of a map (name, path or (H, 2H, 3) array),
    downsampled (integral kept) to at most :data:`MAX_HDRI_HEIGHT` rows."""
    from vhr.render.envmap import downsample, latlong_directions, load_hdri

    img = load_hdri(hdri)
    if img.shape[0] > MAX_HDRI_HEIGHT:
        img = downsample(img, MAX_HDRI_HEIGHT)
    h = img.shape[0]
    _, sa = latlong_directions(h)
    contrib = (img.astype(np.float64) * sa[..., None]).astype(np.float32)
    return vs.condition_map(h), contrib


def viewer_weights(cond: np.ndarray, contrib: np.ndarray, n_conditions: int, rotate_deg: float) -> np.ndarray:
    """(C, 3) the weights the page computes for a rotation (numpy twin of ``viewer.js``)."""
    H, W = cond.shape
    s = (float(rotate_deg) / 360.0 * W) % W
    k = int(np.floor(s))
    f = s - k
    j = np.arange(W)
    out = np.zeros((n_conditions, 3))
    for shift, a in ((k, 1.0 - f), (k + 1, f)):
        if a == 0.0:
            continue
        c = cond[:, (j - shift) % W].ravel().astype(np.int64)
        for ch in range(3):
            out[:, ch] += a * np.bincount(c, weights=contrib[..., ch].ravel().astype(np.float64),
                                          minlength=n_conditions)
    return out


def auto_exposure(vs: ViewerSet, weights: np.ndarray, camera: int = 0) -> float:
    """An exposure that maps the 99.5th percentile of the relit image to 0.8."""
    from vhr.render.relighting import relight

    img = relight(vs.images[camera], weights, vs.power)
    hi = float(np.percentile(img, 99.5))
    return 0.8 / hi if hi > 0 else 1.0
