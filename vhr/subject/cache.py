"""An on-disk cache of skin textures: a 4K face map costs seconds to build, a cached one
is mapped from disk in milliseconds.

An entry is keyed on everything its maps depend on: the seed, the identity, the expression
weights, the chart and its resolution, the source code of the modules that build skin
(:data:`SOURCES`) and the versions of numpy, OpenCV, colour-science and the MakeHuman data
(anny). It is a folder of ``.npy`` files (loaded memory-mapped and read-only) and a
``meta.pkl``, written under a temporary name and renamed into place when complete, so an
entry half-written by a killed process is never read (an unreadable entry is rebuilt).

Where: ``$VHR_CACHE_DIR`` (default ``~/.cache/vhr``), under ``skin/``; ``VHR_CACHE_DIR=off``
turns the disk cache off. Old entries are removed, least recently used first, past
``$VHR_CACHE_MAX_GB`` (default 16 GB).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import shutil
import time
import uuid
from importlib import metadata
from pathlib import Path

import numpy as np

from vhr.errors import InputError

SOURCES = ("skin.py", "pores.py", "regions.py", "pigment.py", "chromophores.py", "wrinkles.py", "template.py",
           "cache.py")
_ARRAYS = ("albedo", "roughness", "specular", "displacement_mm", "displacement_medium_mm", "mask", "cavity",
           "melanin", "hemoglobin")


def cache_dir() -> Path | None:
    """The skin cache folder (created), or None when ``VHR_CACHE_DIR=off``. A folder that
    cannot be written is an :class:`~vhr.errors.InputError` naming the variable."""
    raw = os.environ.get("VHR_CACHE_DIR", "")
    if raw.strip().lower() in ("off", "0", "none"):
        return None
    root = Path(raw).expanduser() if raw.strip() else Path.home() / ".cache" / "vhr"
    d = root / "skin"
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InputError(f"VHR_CACHE_DIR: expected a writable folder (or 'off' to turn the skin cache off), "
                         f"got {str(root)!r} ({e.strerror or e})") from None
    return d


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """A digest of the skin-building sources and the library versions they rely on."""
    from vhr.subject import assets

    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in SOURCES:
        p = here / name
        h.update(name.encode())
        h.update(p.read_bytes() if p.exists() else b"-")
    versions = {}
    for dist in ("numpy", "opencv-contrib-python-headless", "colour-science", "anny", "scipy"):
        try:                                  # package metadata, not imports: colour-science takes a second
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = "-"
    versions["assets"] = str(assets.base_obj())
    h.update(json.dumps(versions, sort_keys=True).encode())
    return h.hexdigest()[:20]


def entry_key(seed: int, identity, expression: dict, res: int, chart: str) -> tuple[str, dict]:
    """(digest, the key dict) of one skin entry."""
    key = {"seed": int(seed), "identity": identity.to_dict(), "res": int(res), "chart": chart,
           "expression": {k: float(v) for k, v in sorted(expression.items())}, "code": code_version()}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:32], key


def _read(d: Path, key: dict):
    from vhr.subject.skin import SkinTextures

    with open(d / "meta.pkl", "rb") as fh:
        meta = pickle.load(fh)
    if meta.get("key") != key:
        return None
    arr = {}
    for name in _ARRAYS:
        p = d / f"{name}.npy"
        arr[name] = np.load(p, mmap_mode="r") if p.exists() else None
    tot, med = arr["displacement_mm"], arr["displacement_medium_mm"]
    high = np.subtract(tot, med, dtype=np.float32)     # the build's own operation: exactly its high band
    high.setflags(write=False)
    os.utime(d, None)                                   # least recently used eviction
    return SkinTextures(albedo=arr["albedo"], roughness=arr["roughness"], specular=arr["specular"],
                        displacement_mm=tot, displacement_medium_mm=med, displacement_high_mm=high,
                        mask=arr["mask"], spots=meta["spots"], wrinkle_weights=meta["wrinkle_weights"],
                        chart=meta["chart"], cavity=arr["cavity"], melanin=arr["melanin"],
                        hemoglobin=arr["hemoglobin"], pores=meta["pores"])


def _write(root: Path, digest: str, key: dict, sk) -> None:
    tmp = root / f".tmp-{digest}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        for name in _ARRAYS:
            a = getattr(sk, name)
            if a is not None:
                np.save(tmp / f"{name}.npy", np.ascontiguousarray(a))
        with open(tmp / "meta.pkl", "wb") as fh:
            pickle.dump({"key": key, "spots": sk.spots, "wrinkle_weights": sk.wrinkle_weights, "chart": sk.chart,
                         "pores": sk.pores}, fh)
        final = root / digest
        old = None
        if final.exists():                       # an unreadable entry (or another process's, the same)
            old = root / f".tmp-old-{digest}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            try:
                os.rename(final, old)
            except FileNotFoundError:            # another process moved it first
                old = None
        try:
            os.rename(tmp, final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(tmp, ignore_errors=True)   # another process wrote this entry meanwhile: keep it
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _evict(root: Path, keep: str) -> None:
    limit = float(os.environ.get("VHR_CACHE_MAX_GB", "16")) * 1e9
    entries = []
    for d in root.iterdir():
        try:                     # another process may rename or remove an entry while this one looks
            if d.name.startswith(".tmp-"):
                if time.time() - d.stat().st_mtime > 3600:        # left behind by a killed process
                    shutil.rmtree(d, ignore_errors=True)
                continue
            if d.is_dir():
                entries.append((d.stat().st_mtime, sum(f.stat().st_size for f in d.iterdir()), d))
        except FileNotFoundError:
            continue
    total = sum(e[1] for e in entries)
    for _, size, d in sorted(entries, key=lambda e: e[0]):
        if total <= limit:
            break
        if d.name != keep:
            shutil.rmtree(d, ignore_errors=True)
            total -= size


def cached_skin(seed: int, identity, expression: dict, res: int, chart: str = "face"):
    """:func:`vhr.subject.skin.make_skin` through the disk cache (module docstring)."""
    from vhr.subject.skin import check_chart, check_res, make_skin

    res = check_res(res, "cached_skin()")
    chart = check_chart(chart, "cached_skin()")
    root = cache_dir()
    if root is None:
        return make_skin(seed, identity, expression, res, chart=chart)
    digest, key = entry_key(seed, identity, expression, res, chart)
    d = root / digest
    sk = None
    if (d / "meta.pkl").exists():
        try:
            sk = _read(d, key)
        except (OSError, EOFError, ValueError, pickle.UnpicklingError, KeyError, AttributeError):
            sk = None                                       # unreadable: rebuilt below
    if sk is not None:
        return sk
    sk = make_skin(seed, identity, expression, res, chart=chart)
    try:
        _write(root, digest, key, sk)
        _evict(root, digest)
    except OSError as e:
        raise InputError(f"VHR_CACHE_DIR: could not write the skin cache entry under {str(root)!r} "
                         f"({e.strerror or e}); free space, point VHR_CACHE_DIR elsewhere or set it to 'off'") from None
    return sk
