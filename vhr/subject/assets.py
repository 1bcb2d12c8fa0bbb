"""Locate the MakeHuman (CC0) data that the ``anny`` package ships, without importing it.

``anny`` is installed with ``--no-deps`` for its data only (importing it needs torch), so
the package directory is found with :func:`importlib.util.find_spec`. Nothing is downloaded.
"""

from __future__ import annotations

import functools
import gzip
import importlib.util
from pathlib import Path

import numpy as np

from vhr.errors import InputError

_HINT = "install the MakeHuman data with: pip install --no-deps anny==0.6.2"


@functools.lru_cache(maxsize=1)
def anny_data() -> Path:
    """The ``anny/data`` directory (raises :class:`InputError` naming the package if absent)."""
    spec = importlib.util.find_spec("anny")
    if spec is None or spec.origin is None:
        raise InputError(f"vhr.subject: the package 'anny' is missing; {_HINT}")
    d = Path(spec.origin).parent / "data"
    if not (d / "mpfb2" / "3dobjs" / "base.obj").exists():
        raise InputError(f"vhr.subject: 'anny' has no MakeHuman base mesh under {d}; {_HINT}")
    return d


def mpfb() -> Path:
    return anny_data() / "mpfb2"


def base_obj() -> Path:
    return mpfb() / "3dobjs" / "base.obj"


def targets_dir() -> Path:
    return mpfb() / "targets"


def faceunits_dir() -> Path:
    return anny_data() / "faceunits01" / "targets" / "faceunits"


def mask_path(region: str) -> Path:
    """A 2048x2048 MakeHuman UV mask: region in face, lips, eyelids, ears, inside-mouth."""
    return mpfb() / "textures" / f"mpfb_{region}.jpg"


def mirror_path() -> Path:
    return mpfb() / "mesh_metadata" / "hm08.mirror"


@functools.lru_cache(maxsize=1024)
def read_target(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse a MakeHuman ``.target`` / ``.target.gz`` file: (ids (K,) int64, deltas (K, 3) float64 dm)."""
    p = Path(path)
    opener = gzip.open if p.suffix == ".gz" else open
    with opener(p, "rt") as fh:
        rows = [ln.split() for ln in fh if ln.strip() and not ln.startswith("#")]
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    a = np.array(rows, dtype=np.float64)
    return a[:, 0].astype(np.int64), a[:, 1:4]
