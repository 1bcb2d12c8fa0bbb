"""Evaluation results in one generated place: ``results.json`` and ``docs/results.md``.

Every ``vhr ... evaluate`` calls :func:`write_results` once at its end. It writes the
machine-readable ``results.json`` into the evaluation's output folder and replaces that
evaluation's section of ``docs/results.md`` (command, commit, date, machine, split,
configuration, table, key line), so that the README and the docs link one page that
nobody edits by hand. The page is found as:

1. ``$VHR_RESULTS_MD`` when set (an empty value writes no page);
2. ``docs/results.md`` of the source checkout vhr runs from (a ``pyproject.toml`` beside
   the package naming project ``vhr``), the developer's case;
3. otherwise no page (an installed wheel has no docs folder): the JSON alone.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import platform
import re
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from vhr.io.atomic import atomic_path

if TYPE_CHECKING:
    from vhr.io.run_clock import RunClock

log = logging.getLogger("vhr.results")

_HEAD = """# Results

Written by the `vhr ... evaluate` commands (`vhr.io.results`), one section per
evaluation and configuration; do not edit by hand: rerun the command in a section to
refresh it. Timings depend on the machine named in each section.
"""
_BEGIN = "<!-- vhr-results:{} begin -->"
_END = "<!-- vhr-results:{} end -->"


@dataclass(frozen=True)
class Provenance:
    """Where and when a result was made: ``commit`` (short hash, ``-dirty`` with local
    changes, ``unknown`` outside git), ``date`` (UTC, ISO 8601) and ``machine`` (CPU model,
    logical cores, OS)."""

    commit: str
    date: str
    machine: str


def _source_root() -> Path | None:
    root = Path(__file__).resolve().parents[2]
    pp = root / "pyproject.toml"
    try:
        if pp.is_file() and re.search(r'^name\s*=\s*"vhr"', pp.read_text(), re.M):
            return root
    except OSError:
        return None
    return None


def _git(root: Path, *args: str) -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def _cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo; elsewhere what ``platform`` knows)."""
    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.is_file() else []
    names = [ln.split(":", 1)[1].strip() for ln in lines if ln.lower().startswith("model name")]
    return names[0] if names else (platform.processor() or platform.machine())


def provenance() -> Provenance:
    """The :class:`Provenance` of a result made now, in this process."""
    root = _source_root()
    commit = "unknown"
    if root is not None:
        head = _git(root, "rev-parse", "--short", "HEAD")
        if head:
            dirty = _git(root, "status", "--porcelain", "--untracked-files=no")
            commit = head + ("-dirty" if dirty else "")
    date = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    gpu = os.environ.get("VHR_VARIANT", "")
    machine = f"{_cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"
    if gpu.startswith("cuda"):
        machine += f", variant {gpu}"
    return Provenance(commit=commit, date=date, machine=machine)


def results_md_path() -> Path | None:
    """The ``docs/results.md`` this process writes, or None (see the module docstring)."""
    env = os.environ.get("VHR_RESULTS_MD")
    if env is not None:
        return Path(env) if env.strip() else None
    root = _source_root()
    return root / "docs" / "results.md" if root is not None and (root / "docs").is_dir() else None


def _cell(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "n/a"
        return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.3e}"
    return str(v).replace("|", "\\|")


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """A GitHub markdown table of ``rows`` (dicts; columns in first-seen key order)."""
    if not rows:
        return "(no rows)"
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_cell(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def key_line(summary: Mapping[str, Any]) -> str:
    """The ``key=value`` line an evaluation prints last (floats to 4 significant digits)."""
    return " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in summary.items())


def section_markdown(name: str, record: Mapping[str, Any]) -> str:
    """The markdown section of one evaluation record (as written to ``results.json``)."""
    cfg = ", ".join(f"{k}={v}" for k, v in record.get("config", {}).items())
    parts = [f"## {name}", "",
             f"- command: `{record['command']}`",
             f"- commit {record['commit']}, {record['date']}",
             f"- machine: {record['machine']}",
             f"- split: {record['split']}"]
    if cfg:
        parts.append(f"- configuration: {cfg}")
    runs = record.get("invocations") or []
    if record.get("seconds") is not None and len(runs) > 1:
        commits = sorted({r["commit"] for r in runs}, key=[r["commit"] for r in runs].index)
        parts.append(f"- took {record['seconds']:.0f} s in {len(runs)} invocations (it resumes from its work "
                     f"folder; the last {runs[-1]['seconds']:.0f} s; "
                     f"{'commit' if len(commits) == 1 else 'commits'} {', '.join(commits)})")
    elif record.get("seconds") is not None:
        parts.append(f"- took {record['seconds']:.0f} s")
    reused = record.get("reused_s") or {}
    if reused:
        known = sum(v for v in reused.values() if v is not None)
        parts.append(f"- reused cached work that took {'at least ' if None in reused.values() else ''}{known:.0f} s "
                     "when it was done (" + ", ".join(f"{k} {'untimed' if v is None else f'{v:.0f} s'}"
                                                      for k, v in reused.items()) + ")")
    parts += ["", markdown_table(record["table"]), "", f"`{record['key_line']}`"]
    if record.get("notes"):
        parts += ["", record["notes"]]
    return "\n".join(parts)


def update_results_md(path: Path, name: str, section: str) -> Path:
    """Replace (or append) the section ``name`` of the page at ``path``; sections stay sorted
    by name. Written atomically."""
    path = Path(path)
    text = path.read_text() if path.is_file() else _HEAD
    pat = re.compile(re.escape(_BEGIN.format("X")).replace("X", r"(?P<n>[^ ]+)") + r"\n(?P<body>.*?)\n"
                     + re.escape(_END.format("X")).replace("X", r"(?P=n)"), re.S)
    sections = {m.group("n"): m.group("body") for m in pat.finditer(text)}
    head = text[:m.start()] if (m := pat.search(text)) else text
    sections[name] = section
    body = "\n\n".join(f"{_BEGIN.format(n)}\n{sections[n]}\n{_END.format(n)}" for n in sorted(sections))
    with atomic_path(path) as tmp:
        tmp.write_text(head.rstrip() + "\n\n" + body + "\n")
    return path


def write_results(name: str, out_dir: str | os.PathLike, *, command: str, split: str,
                  table: Sequence[Mapping[str, Any]], summary: Mapping[str, Any],
                  config: Mapping[str, Any] | None = None, seconds: float | None = None,
                  notes: str = "", extra: Mapping[str, Any] | None = None, clock: RunClock | None = None,
                  reused: Mapping[str, float | None] | None = None) -> dict:
    """Write ``out_dir/results.json`` and the section ``name`` of ``docs/results.md``.

    ``name``: the section key, e.g. ``relight-fast`` (letters, digits, ``-``, ``_``, ``.``);
    ``command``: the command line that reproduces it; ``split``: which data trained, chose
    the settings and was scored; ``table``: rows (dicts) of the printed table; ``summary``:
    the key line's values; ``extra``: anything more for the JSON only; ``clock``: the
    :class:`~vhr.io.run_clock.RunClock` of an evaluation that resumes, whose total over its
    invocations becomes ``seconds`` (and each invocation a row of ``invocations``);
    ``reused``: {what: seconds} of cached work this result was made from, timed when that
    work was done by earlier invocations (e.g. a data set, trained networks; None: done but
    not timed), written beside ``seconds`` (``reused_s`` in the JSON). Returns
    the record.
    """
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise ValueError(f"write_results(): 'name' must be letters, digits, '-', '_' or '.', got {name!r}")
    prov = provenance()
    runs = [] if clock is None else [asdict(e) for e in clock.invocations]
    if runs and seconds is None:
        seconds = sum(r["seconds"] for r in runs)
    record = {"name": name, "command": command, "commit": prov.commit, "date": prov.date,
              "machine": prov.machine, "split": split, "config": dict(config or {}),
              "seconds": None if seconds is None else float(seconds), **({"invocations": runs} if runs else {}),
              **({"reused_s": {str(k): None if v is None else float(v) for k, v in reused.items()}}
                 if reused else {}),
              "table": [dict(r) for r in table], "summary": dict(summary),
              "key_line": key_line(summary), "notes": notes, **dict(extra or {})}
    out = Path(out_dir)
    with atomic_path(out / "results.json") as tmp:
        tmp.write_text(json.dumps(record, indent=2, default=_json_default) + "\n")
    md = results_md_path()
    if md is not None:
        try:
            update_results_md(md, name, section_markdown(name, record))
            log.debug("wrote section %s of %s", name, md)
        except OSError as exc:  # a read-only checkout still gets its results.json
            log.warning("could not update %s: %s", md, exc)
    return record


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
