"""Stage and rig presets: YAML files shipped in the ``scenes`` package (seed 3.6, 5.2.1, 5.3.4).

Stages (``scenes/stages/<name>.yaml``) hold the parameters of :meth:`Dome.make`, or
``base`` + ``even_subset`` for a subset of another preset's conditions. Rigs
(``scenes/rigs/<name>.yaml``) hold a resolution, a field of view (``fov_deg``, horizontal)
or ``focal_px``, timing (``fps``, ``exposure_ms``), ``mono``, a ``distance`` from the
origin, a ``target`` and ``rings`` of cameras at one elevation each, given as an
``azimuth_deg`` list or an ``azimuth_range_deg`` + ``count``. Azimuth 0 is the subject's
front (+Z), positive azimuth towards +X; elevation is up from the XZ plane.

Files are found through :mod:`importlib.resources`, so presets work from a wheel too.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from importlib import resources

import numpy as np
import yaml

from vhr.errors import InputError, check
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome

_STAGE_KEYS = {"n_leds", "diameter", "n_conditions", "layout", "led_radius", "led_radiance", "seed",
               "min_elevation_deg"}


def _folder(kind: str):
    return resources.files("vhr.scenes").joinpath(kind)


def _names(kind: str) -> list[str]:
    return sorted(p.name[: -len(".yaml")] for p in _folder(kind).iterdir() if p.name.endswith(".yaml"))


def list_stages() -> list[str]:
    """Names of the shipped stage presets, sorted."""
    return _names("stages")


def list_rigs() -> list[str]:
    """Names of the shipped camera-rig presets, sorted."""
    return _names("rigs")


def _read(kind: str, name: str, where: str, param: str) -> dict:
    valid = _names(kind)
    check(isinstance(name, str) and name in valid, where, param, f"one of {valid}", name)
    return _read_file(kind, name, where)


@lru_cache(maxsize=None)
def _read_file(kind: str, name: str, where: str) -> dict:
    res = _folder(kind).joinpath(f"{name}.yaml")
    try:
        data = yaml.safe_load(res.read_text())
    except yaml.YAMLError as exc:
        raise InputError(f"{where}: preset file {res} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(f"{where}: preset file {res} must hold a mapping, got {type(data).__name__}")
    return data


def stage_info(name: str) -> dict:
    """The raw YAML mapping of a stage preset (description, seed section, parameters)."""
    return dict(_read("stages", name, "stage_info()", "name"))


def rig_info(name: str) -> dict:
    """The raw YAML mapping of a rig preset."""
    return dict(_read("rigs", name, "rig_info()", "name"))


@lru_cache(maxsize=None)
def _load_stage(name: str) -> Dome:
    data = _read("stages", name, "load_stage()", "name")
    where = f"load_stage({name!r})"
    if "base" in data:
        base = _load_stage(str(data["base"]))
        k = data.get("even_subset")
        check(isinstance(k, int) and 1 <= k <= base.n_conditions, where, "even_subset",
              f"an integer in [1, {base.n_conditions}]", k)
        return replace(base.even_subset(k), name=name)
    params = {k: data[k] for k in _STAGE_KEYS if k in data}
    missing = {"n_leds", "diameter"} - params.keys()
    check(not missing, where, "preset keys", "present: n_leds, diameter", sorted(missing))
    return Dome.make(name=name, **params)


def load_stage(name: str) -> Dome:
    """The :class:`Dome` of a stage preset, e.g. ``ndt-931`` (41 banks of ~22 of 931 LEDs).

    Valid names: :func:`list_stages`. Results are cached (a Dome is immutable; do not
    write into its arrays).
    """
    _read("stages", name, "load_stage()", "name")  # validates the name first
    return _load_stage(name)


def _ring_azimuths(ring: dict, where: str, i: int) -> np.ndarray:
    if "azimuth_deg" in ring:
        return np.asarray(ring["azimuth_deg"], dtype=np.float64).reshape(-1)
    rng = ring.get("azimuth_range_deg")
    n = ring.get("count")
    check(rng is not None and len(rng) == 2 and isinstance(n, int) and n >= 1, where, f"rings[{i}]",
          "an 'azimuth_deg' list or 'azimuth_range_deg' [lo, hi] with an integer 'count' >= 1", ring)
    return np.linspace(float(rng[0]), float(rng[1]), n)


def load_rig(name: str, width: int | None = None) -> list[Camera]:
    """The cameras of a rig preset (``mvs-12``, ``ndt-50``), named ``cam00``, ``cam01``, ...

    width: rescale every camera to this image width (:meth:`Camera.scaled`); None keeps
    the preset's resolution. Valid names: :func:`list_rigs`.
    """
    data = _read("rigs", name, "load_rig()", "name")
    where = f"load_rig({name!r})"
    check(width is None or (isinstance(width, (int, np.integer)) and width >= 1), "load_rig()", "width",
          "None or an integer >= 1", width)
    W, H = int(data["width"]), int(data["height"])
    dist = float(data["distance"])
    target = np.asarray(data.get("target", [0.0, 0.0, 0.0]), dtype=np.float64)
    kw = dict(width=W, height=H, fps=float(data["fps"]), exposure_ms=float(data["exposure_ms"]),
              mono=bool(data.get("mono", False)))
    if "focal_px" in data:
        kw["focal_px"] = float(data["focal_px"])
    else:
        kw["fov_deg"] = float(data["fov_deg"])
    rings = data.get("rings")
    check(isinstance(rings, list) and len(rings) >= 1, where, "rings", "a non-empty list", rings)
    cams: list[Camera] = []
    for i, ring in enumerate(rings):
        el = np.radians(float(ring.get("elevation_deg", 0.0)))
        for az in np.radians(_ring_azimuths(ring, where, i)):
            eye = dist * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
            cams.append(Camera.look_at(f"cam{len(cams):02d}", eye, target, **kw))
    if width is not None:
        cams = [c.scaled(int(width)) for c in cams]
    return cams
