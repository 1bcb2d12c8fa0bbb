"""3D facial landmark files: 68 points in iBUG 300-W order, in the scan's own coordinates.

Formats (chosen by the file's suffix):

- ``.json``: a list of 68 ``[x, y, z]``, or ``{"landmarks": [[x, y, z], ...]}``;
- ``.pts``: the iBUG text format (``version: 1``, ``n_points: 68``, then the points between
  ``{`` and ``}``), one point per line, here with 3 columns;
- ``.ljson``: menpo's landmark JSON, versions 1 (``groups`` list, each with
  ``landmarks: [{"point": [...]}, ...]``, concatenated in order), 2 (``landmarks.points``)
  and 3 (``groups: {name: {"landmarks": {"points": ...}}}``, the one group with the right
  count). ``null`` coordinates become NaN.

3D landmarks are read as written (menpo swaps x and y only for 2D image landmarks).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from vhr.errors import InputError

FORMATS = (".json", ".pts", ".ljson")


def _fail(where: str, param: str, path: Path, what: str) -> InputError:
    return InputError(f"{where}: '{param}' must be a landmark file of 68 3D points (iBUG order; "
                      f"JSON, PTS or LJSON), got {os.fspath(path)!r}: {what}")


def _points(raw, where, param, path) -> np.ndarray:
    try:
        a = np.array([[np.nan if c is None else float(c) for c in p] for p in raw], dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(where, param, path, "the points are not lists of numbers") from None
    return a


def _read_pts(path: Path, where: str, param: str) -> np.ndarray:
    lines = [ln.strip() for ln in path.read_text().splitlines()]
    if "{" not in lines or "}" not in lines:
        raise _fail(where, param, path, "a PTS file holds its points between '{' and '}'")
    body = lines[lines.index("{") + 1:lines.index("}")]
    rows = [ln.split() for ln in body if ln]
    try:
        return np.array([[float(c) for c in r] for r in rows], dtype=np.float64) if rows else np.zeros((0, 3))
    except ValueError:
        raise _fail(where, param, path, "a PTS point line is not numbers") from None


def _ljson_groups(d) -> list:
    """Every candidate point list of an LJSON dict (versions 1-3)."""
    v = d.get("version")
    if v == 1 or isinstance(d.get("groups"), list):
        return [[lm.get("point") for g in d["groups"] for lm in g.get("landmarks", [])]]
    if v == 3 or isinstance(d.get("groups"), dict):
        return [g.get("landmarks", {}).get("points", []) for g in d["groups"].values()]
    lms = d.get("landmarks")
    if isinstance(lms, dict):
        return [lms.get("points", [])]
    return []


def read_landmarks(path: str | os.PathLike, n: int = 68, where: str = "read_landmarks()",
                   param: str = "landmarks") -> np.ndarray:
    """(n, 3) float64 landmarks of a JSON, PTS or LJSON file (module docstring); NaN marks a
    missing point. Errors are one-line :class:`InputError` naming ``where`` and ``param``:
    a missing or unreadable file, an unknown suffix, a wrong point count or dimension."""
    p = Path(path)
    if not p.is_file():
        raise _fail(where, param, p, "no such file")
    suffix = p.suffix.lower()
    if suffix not in FORMATS:
        raise _fail(where, param, p, f"unknown suffix {suffix or '(none)'!r}, expected one of {', '.join(FORMATS)}")
    try:
        if suffix == ".pts":
            a = _read_pts(p, where, param)
        else:
            try:
                d = json.loads(p.read_text())
            except json.JSONDecodeError as exc:
                raise _fail(where, param, p, f"not valid JSON ({exc.msg}, line {exc.lineno})") from None
            if suffix == ".ljson":
                if not isinstance(d, dict):
                    raise _fail(where, param, p, "an LJSON file is a JSON object")
                cands = [_points(g, where, param, p) for g in _ljson_groups(d)]
                good = [c for c in cands if len(c) == n]
                a = good[0] if good else (cands[0] if cands else np.zeros((0, 3)))
            else:
                raw = d.get("landmarks") if isinstance(d, dict) else d
                if not isinstance(raw, list):
                    raise _fail(where, param, p, "expected a list of [x, y, z] or {\"landmarks\": [...]}")
                a = _points(raw, where, param, p)
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(where, param, p, f"unreadable ({exc.__class__.__name__})") from None
    if a.ndim != 2 or len(a) != n:
        raise _fail(where, param, p, f"{len(a) if a.ndim else 0} points, not {n}")
    if a.shape[1] != 3:
        raise _fail(where, param, p, f"{a.shape[1]} coordinates per point, not 3")
    if np.isinf(a).any():
        raise _fail(where, param, p, "infinite coordinates")
    return a


def write_landmarks(path: str | os.PathLike, points: np.ndarray) -> Path:
    """Write (N, 3) points as JSON (a list), PTS or LJSON (version 2) by suffix (for tests and
    for handing landmarks to other tools). Written atomically."""
    from vhr.io.atomic import write_text

    p = Path(path)
    a = np.asarray(points, dtype=np.float64)
    rows = [[None if not np.isfinite(c) else float(c) for c in r] for r in a]
    suffix = p.suffix.lower()
    if suffix == ".pts":
        text = f"version: 1\nn_points: {len(a)}\n{{\n" + "".join(
            " ".join(f"{c:.9g}" for c in r) + "\n" for r in a) + "}\n"
    elif suffix == ".ljson":
        text = json.dumps({"version": 2, "labels": [], "landmarks": {"points": rows, "connectivity": []}})
    elif suffix == ".json":
        text = json.dumps(rows)
    else:
        raise InputError(f"write_landmarks(): 'path' must end in one of {', '.join(FORMATS)}, got {os.fspath(p)!r}")
    write_text(p, text)
    return p
