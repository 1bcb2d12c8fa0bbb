"""Settings for the whole test session."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

# Scratch folders this session made (and so removes at its end); folders the user named
# through the environment are theirs and are kept.
_SCRATCH: list[str] = []


def pytest_configure(config) -> None:
    # Evaluations run by tests write their docs/results.md section to a scratch page, never
    # to the repository's docs/results.md (which only real `vhr ... evaluate` runs write).
    if "VHR_RESULTS_MD" not in os.environ:
        scratch = tempfile.mkdtemp(prefix="vhr-results-")
        _SCRATCH.append(scratch)
        os.environ["VHR_RESULTS_MD"] = str(Path(scratch) / "results.md")
    # The skin cache (vhr.subject.cache) of the session: a fresh folder, never the user's.
    if "VHR_CACHE_DIR" not in os.environ:
        scratch = tempfile.mkdtemp(prefix="vhr-cache-")
        _SCRATCH.append(scratch)
        os.environ["VHR_CACHE_DIR"] = scratch
        os.environ["_VHR_TEST_CACHE"] = scratch
    # pytest-xdist workers inherit the session's scratch cache; each takes a folder of its own
    # inside it (removed with it), so no test sees another process's cache entries come and go.
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker and os.environ.get("_VHR_TEST_CACHE") == os.environ.get("VHR_CACHE_DIR"):
        own = Path(os.environ["_VHR_TEST_CACHE"]) / worker
        own.mkdir(exist_ok=True)
        os.environ["VHR_CACHE_DIR"] = str(own)


def pytest_unconfigure(config) -> None:
    # The session cache holds about 650 MB of skins; left behind, a few dozen runs fill /tmp.
    for scratch in _SCRATCH:
        shutil.rmtree(scratch, ignore_errors=True)
    _SCRATCH.clear()
