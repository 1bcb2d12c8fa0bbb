"""OLAT reflectance fields, pattern renders and environment renders (seed 5.2.1).

:func:`render_olat` renders every lighting condition of a dome in one pass with the
``vhr_olat`` integrator (``plugins/olat_integrator.py``); conditions are processed in
chunks of at most ``max_per_pass`` (AOV channel groups) per Mitsuba render.
:class:`OLATSet` is the on-disk form: one linear EXR per (camera, condition) and a
``manifest.json`` (dome, conditions with direction and solid angle, calibration, spp,
seed, units, vhr version).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhr import __version__, backend
from vhr.errors import InputError, check
from vhr.mesh import RenderPart
from vhr.progress import progress
from vhr.render.scene import build_scene
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


def _free(scene) -> None:
    """Drop a scene now: every live emitter in the process is traced (ENVIRONMENT.md)."""
    import gc

    del scene
    gc.collect()


def set_led_tables(integ, scene, dome: Dome, leds, led_weights: np.ndarray) -> None:
    """Give ``integ`` (a ``vhr_olat`` integrator of ``scene``) the disks of ``leds`` (dome
    indices in its ``emitter_ids`` order) as :func:`vhr.render.scene.led_shape` built
    them, so that its renders do not read them back from the scene's emitters."""
    from vhr.render.scene import led_shape

    mats, rad = [], []
    for led in leds:
        rgb = np.asarray(led_weights[int(led)], dtype=np.float64) * dome.led_radiance
        mats.append(np.asarray(led_shape(dome, int(led), rgb)["to_world"].matrix, dtype=np.float64))
        rad.append(rgb)
    integ.set_led_tables(scene, np.stack(mats), np.stack(rad))


def render_olat(parts: Sequence[RenderPart], dome: Dome, camera: Camera, spp: int = 16, seed: int = 0,
                rfilter: str = "gaussian", max_per_pass: int = 64, show_progress: bool = True,
                sampler: str = "independent") -> np.ndarray:
    """(C, H, W, 3) float32: the image under each of the dome's conditions, LEDs fully on.

    One camera ray per sample, next-event estimation to each condition's bank inside a
    symbolic loop. Noise per image equals a per-condition ``direct`` render with
    emitter sampling at the same spp.
    """
    mi = backend.init()
    where = "render_olat()"
    check(int(spp) >= 1, where, "spp", ">= 1", spp)
    check(int(max_per_pass) >= 1, where, "max_per_pass", ">= 1", max_per_pass)
    C = dome.n_conditions
    out = np.zeros((C, camera.height, camera.width, 3), dtype=np.float32)
    chunks = [list(range(s, min(C, s + max_per_pass))) for s in range(0, C, max_per_pass)]
    it = progress(chunks, desc=f"OLAT {camera.name}", disable=not show_progress or len(chunks) < 2)
    for ci, chunk in enumerate(it):
        w = np.zeros((dome.n_leds, 3))
        for c in chunk:
            w[dome.banks[c]] = 1.0
        # a placeholder integrator first, to learn which emitter is which LED
        scene, led_of_emitter = build_scene(parts, camera, dome=dome, led_weights=w, spp=spp,
                                            seed=seed + 7919 * ci, rfilter=rfilter, sampler=sampler)
        emitter_of_led = {int(led): k for k, led in enumerate(led_of_emitter) if led >= 0}
        ids: list[int] = []
        sizes: list[int] = []
        for c in chunk:
            ids.extend(emitter_of_led[int(led)] for led in dome.banks[c])
            sizes.append(len(dome.banks[c]))
        integ = mi.load_dict({"type": "vhr_olat", "emitter_ids": ",".join(map(str, ids)),
                              "bank_sizes": ",".join(map(str, sizes))})
        set_led_tables(integ, scene, dome, [led for c in chunk for led in dome.banks[c]], w)
        img = np.asarray(mi.render(scene, integrator=integ, seed=seed + 7919 * ci, spp=spp))
        aov = img[..., 3:].reshape(camera.height, camera.width, len(chunk), 3)
        out[chunk] = np.moveaxis(aov, 2, 0)
        del integ
        _free(scene)
    return out


def render_patterns(parts: Sequence[RenderPart], dome: Dome, camera: Camera, patterns: Sequence[Pattern],
                    spp: int = 16, seed: int = 0, rfilter: str = "gaussian", show_progress: bool = True,
                    sampler: str = "independent") -> np.ndarray:
    """(P, H, W, 3) float32: Mitsuba ``direct`` renders with each pattern's LEDs on.

    Identical patterns (same weights) are rendered once. An all-off pattern gives black.
    """
    mi = backend.init()
    patterns = list(patterns)
    if not patterns:
        raise InputError("render_patterns(): 'patterns' must be a non-empty list of Pattern")
    for p in patterns:
        if not isinstance(p, Pattern):
            raise InputError(f"render_patterns(): 'patterns' must hold vhr.stage.patterns.Pattern, got {type(p).__name__}")
        p.check_dome(dome)
    out = np.zeros((len(patterns), camera.height, camera.width, 3), dtype=np.float32)
    cache: dict[bytes, int] = {}
    for i, p in enumerate(progress(patterns, desc="patterns", disable=not show_progress or len(patterns) < 2)):
        key = p.weights.tobytes()
        if key in cache:
            out[i] = out[cache[key]]
            continue
        cache[key] = i
        if p.weights.max() <= 0:
            continue
        scene, _ = build_scene(parts, camera, dome=dome, led_weights=p.weights, spp=spp, seed=seed, rfilter=rfilter,
                               sampler=sampler)
        out[i] = np.asarray(mi.render(scene, seed=seed, spp=spp))[..., :3]
        _free(scene)
    return out


def render_envmap(parts: Sequence[RenderPart], camera: Camera, hdri, spp: int = 16, rotate_deg: float = 0.0,
                  seed: int = 0, rfilter: str = "gaussian", integrator: str = "direct",
                  sampler: str = "independent") -> np.ndarray:
    """(H, W, 3) float32: the subject lit by an HDRI (Mitsuba ``envmap``), background black."""
    from vhr.render.envmap import mitsuba_envmap

    mi = backend.init()
    scene, _ = build_scene(parts, camera, envmap=mitsuba_envmap(hdri, rotate_deg), spp=spp, seed=seed,
                           rfilter=rfilter, integrator={"type": integrator, "hide_emitters": True}, sampler=sampler)
    img = np.asarray(mi.render(scene, seed=seed, spp=spp))[..., :3]
    _free(scene)
    return img.astype(np.float32)


def render_alpha_normals(parts: Sequence[RenderPart], camera: Camera, spp: int = 4,
                         seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) exact coverage in [0, 1] and (H, W, 3) unit world-space shading normals.

    One render with the ``aov`` integrator (``nn:sh_normal``) around ``direct`` into an
    RGBA film with a box filter, in a scene without emitters: the alpha channel is the
    fraction of a pixel's samples that hit the subject; normals are the pixel averages
    renormalized (zero where nothing is hit).
    """
    mi = backend.init()
    scene, _ = build_scene(parts, camera, spp=spp, seed=seed, rfilter="box", pixel_format="rgba",
                           integrator={"type": "aov", "aovs": "nn:sh_normal",
                                       "integrator": {"type": "direct", "hide_emitters": True}})
    img = np.asarray(mi.render(scene, seed=seed, spp=spp))
    _free(scene)
    alpha = np.clip(img[..., 3], 0.0, 1.0).astype(np.float32)
    n = img[..., 4:7].astype(np.float64)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-6, n / np.maximum(norm, 1e-12), 0.0)
    return alpha, n.astype(np.float32)


def render_alpha(parts: Sequence[RenderPart], camera: Camera, spp: int = 16, seed: int = 0) -> np.ndarray:
    """(H, W) float32 exact pixel coverage of the subject (box filter), in [0, 1]."""
    return render_alpha_normals(parts, camera, spp=spp, seed=seed)[0]


@dataclass(frozen=True, eq=False)
class OLATSet:
    """A reflectance field on disk or in memory.

    images: (K, C, H, W, 3) float32 linear, K cameras x C conditions.
    manifest: dome summary, cameras (calibration), spp, seed, units, vhr version.
    """

    images: np.ndarray
    manifest: dict = field(default_factory=dict)

    @property
    def n_cameras(self) -> int:
        return self.images.shape[0]

    @property
    def n_conditions(self) -> int:
        return self.images.shape[1]

    @property
    def condition_power(self) -> np.ndarray:
        """(C,) radiance x solid angle of each condition fully on (divides relighting weights)."""
        return np.array([c["power"] for c in self.manifest["dome"]["conditions"]], dtype=np.float64)

    def save(self, out_dir: str | Path) -> Path:
        """Write ``cam<k>/olat_<c>.exr`` + ``manifest.json`` atomically (a temporary dir renamed)."""
        from vhr.io.atomic import atomic_dir
        from vhr.io.images import write_exr

        out_dir = Path(out_dir)
        with atomic_dir(out_dir) as tmp:
            files = []
            for k in range(self.n_cameras):
                cam = self.manifest["cameras"][k]["name"]
                for c in range(self.n_conditions):
                    rel = f"{cam}/olat_{c:03d}.exr"
                    write_exr(tmp / rel, self.images[k, c])
                    files.append(rel)
            man = dict(self.manifest, files=files)
            (tmp / "manifest.json").write_text(json.dumps(man, indent=1))
        return out_dir

    @classmethod
    def load(cls, path: str | Path, cameras: Sequence[int] | None = None) -> "OLATSet":
        from vhr.io.images import read_exr

        path = Path(path)
        mpath = path / "manifest.json"
        if not mpath.is_file():
            raise InputError(f"OLATSet.load(): 'olat' must be a directory written by 'vhr olat render' "
                             f"(with manifest.json), got {str(path)!r}")
        try:
            man = json.loads(mpath.read_text())
            cams = [c["name"] for c in man["cameras"]]
            n_cond = int(man["dome"]["n_conditions"])
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"OLATSet.load(): {mpath} is not a valid vhr OLAT manifest ({exc})") from exc
        ks = list(range(len(cams))) if cameras is None else list(cameras)
        imgs = []
        for k in ks:
            imgs.append(np.stack([read_exr(path / f"{cams[k]}/olat_{c:03d}.exr") for c in range(n_cond)]))
        man = dict(man, cameras=[man["cameras"][k] for k in ks])
        return cls(np.stack(imgs).astype(np.float32), man)


def camera_manifest(cam: Camera) -> dict:
    return {"name": cam.name, "K": cam.K.tolist(), "R": cam.R.tolist(), "t": cam.t.tolist(),
            "dist": cam.dist.tolist(), "width": cam.width, "height": cam.height, "fps": cam.fps,
            "exposure_ms": cam.exposure_ms, "mono": cam.mono}


def render_olat_set(parts: Sequence[RenderPart], dome: Dome, cameras: Sequence[Camera], spp: int = 16,
                    seed: int = 0, rfilter: str = "gaussian", subject: dict | None = None,
                    show_progress: bool = True) -> OLATSet:
    """All conditions x all cameras, with the manifest."""
    t0 = time.perf_counter()
    imgs = []
    for k, cam in enumerate(progress(cameras, desc="cameras", disable=not show_progress or len(cameras) < 2)):
        imgs.append(render_olat(parts, dome, cam, spp=spp, seed=seed + 1000003 * k, rfilter=rfilter,
                                show_progress=show_progress))
    man = {
        "vhr_version": __version__,
        "units": {"length": "m", "radiance": "linear, LED fully on = dome.led_radiance"},
        "dome": dome.summary(),
        "cameras": [camera_manifest(c) for c in cameras],
        "spp": int(spp), "seed": int(seed), "rfilter": rfilter,
        "integrator": "vhr_olat (direct illumination, one pass)",
        "subject": subject or {},
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return OLATSet(np.stack(imgs), man)


def write_olat_grids(olat, out: Path) -> list[Path]:
    """One contact sheet PNG per camera (conditions in a grid, a common exposure)."""
    from vhr.io.images import write_png

    paths = []
    for k, cam in enumerate(olat.manifest["cameras"]):
        st = olat.images[k]
        C, H, W, _ = st.shape
        cols = int(np.ceil(np.sqrt(C)))
        rows = int(np.ceil(C / cols))
        sheet = np.zeros((rows * H, cols * W, 3), np.float32)
        for c in range(C):
            r, q = divmod(c, cols)
            sheet[r * H:(r + 1) * H, q * W:(q + 1) * W] = st[c]
        hi = np.percentile(st, 99.5)
        p = out / f"olat_grid_{cam['name']}.png"
        write_png(p, sheet, exposure=0.8 / max(float(hi), 1e-12))
        paths.append(p)
    return paths


def dome_from_manifest(info: dict):
    """The :class:`~vhr.stage.dome.Dome` an OLAT set was rendered with, from its manifest."""
    from vhr.stage.dome import Dome

    try:
        return Dome(info["name"], float(info["diameter_m"]), np.asarray(info["led_positions"], dtype=np.float64),
                    float(info["led_radius_m"]), float(info["led_radiance"]),
                    tuple(np.asarray(c["leds"]) for c in info["conditions"]))
    except KeyError as exc:
        raise InputError(f"dome_from_manifest(): the OLAT manifest's dome lacks {exc} (not written by this vhr)") from exc
