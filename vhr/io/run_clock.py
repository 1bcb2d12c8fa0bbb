"""The wall time of an evaluation over every invocation that worked on it.

Long evaluations (``vhr recon evaluate-sequence``: an hour or more) keep their finished
work in a folder and resume where a killed or stopped run left off, so the time of the
last invocation alone says little about what the result cost. :class:`RunClock` keeps a
small ledger beside that work (one entry per invocation: when it started, at which
commit, how long it has run), rewritten atomically every ``interval_s`` seconds by a
daemon thread, so that a run killed without warning loses at most that much of its
time; :func:`vhr.io.results.write_results` reports the sum and the count.

A ledger cannot know about work done before it existed: a folder whose work predates it
reports only the invocations it saw.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from vhr.io.atomic import atomic_path

log = logging.getLogger("vhr.io")


@dataclass(frozen=True)
class Invocation:
    """One entry of the ledger: ``started`` (UTC, ISO 8601), ``commit`` (as
    :func:`vhr.io.results.provenance` names it) and ``seconds`` of wall time."""

    started: str
    commit: str
    seconds: float


_UNREADABLE = (OSError, ValueError, KeyError, TypeError)


def _parse(path: Path) -> list[Invocation]:
    """The ledger's invocations; raises one of :data:`_UNREADABLE` when it cannot be read."""
    doc = json.loads(path.read_text())
    return [Invocation(str(e["started"]), str(e["commit"]), float(e["seconds"])) for e in doc["invocations"]]


def read_ledger(path: str | Path) -> list[Invocation]:
    """The invocations of the ledger ``path`` without starting a clock: [] when there is
    none or it cannot be read (left where it is)."""
    try:
        return _parse(Path(path))
    except _UNREADABLE:
        return []


class RunClock:
    """Wall time across resumed invocations, kept in the JSON ledger ``path``.

    Use as a context manager around the work (``with RunClock(folder / "clock.json") as
    clock: ...``); :attr:`total_s` and :attr:`invocations` include this invocation up to
    now. A ledger that cannot be read (hand-edited, truncated) is kept beside as
    ``<name>.unreadable`` and started afresh, with a warning in the log, rather than stopping
    the evaluation.
    """

    def __init__(self, path: str | Path, *, interval_s: float = 10.0) -> None:
        if not interval_s > 0:
            raise ValueError(f"RunClock(): 'interval_s' must be > 0, got {interval_s!r}")
        self.path = Path(path)
        self.interval_s = float(interval_s)
        self._before: list[Invocation] = []
        self._t0: float | None = None
        self._t1: float | None = None
        self._started = ""
        self._commit = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # -- the ledger ---------------------------------------------------------------------
    def _read(self) -> list[Invocation]:
        if not self.path.is_file():
            return []
        try:
            return _parse(self.path)
        except _UNREADABLE as exc:
            kept = self.path.with_name(self.path.name + ".unreadable")
            try:                                 # nothing lost: the old ledger is kept beside
                os.replace(self.path, kept)
            except OSError:
                kept = self.path
            log.warning("run clock %s unreadable (%s): kept as %s, started afresh", self.path, exc, kept.name)
            return []

    def _write(self) -> None:
        with self._lock:
            doc = {"invocations": [asdict(e) for e in self.invocations]}
            try:
                with atomic_path(self.path) as tmp:
                    tmp.write_text(json.dumps(doc, indent=1) + "\n")
            except OSError:  # the folder went away (a test's tmp dir): the time is not worth a crash
                self._stop.set()

    def _tick(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._write()

    # -- the clock ----------------------------------------------------------------------
    def start(self) -> RunClock:
        """Read the ledger, add this invocation and start the periodic rewrite."""
        from vhr.io.results import provenance

        if self._thread is not None:
            raise RuntimeError("RunClock.start(): already started")
        prov = provenance()
        self._before = self._read()
        self._started, self._commit = prov.date, prov.commit
        self._t0, self._t1 = time.perf_counter(), None
        self._stop.clear()
        self._write()
        self._thread = threading.Thread(target=self._tick, name="vhr-run-clock", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the rewrite and write this invocation's final time."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()
        self._thread = None
        self._t1 = time.perf_counter()
        self._write()

    def __enter__(self) -> RunClock:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def seconds(self) -> float:
        """This invocation's wall time so far (until :meth:`stop`)."""
        if self._t0 is None:
            return 0.0
        return (time.perf_counter() if self._t1 is None else self._t1) - self._t0

    @property
    def invocations(self) -> list[Invocation]:
        """Every invocation in the ledger, this one (up to now) last."""
        now = [] if self._t0 is None else [Invocation(self._started, self._commit, self.seconds)]
        return [*self._before, *now]

    @property
    def total_s(self) -> float:
        """The wall time of every invocation in the ledger, this one included."""
        return float(sum(e.seconds for e in self.invocations))
