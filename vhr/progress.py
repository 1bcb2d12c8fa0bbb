"""Progress bars (tqdm) that ``--quiet`` and ``VHR_NO_PROGRESS=1`` switch off."""

from __future__ import annotations

import os
import sys


def progress(iterable=None, **kw):
    """``tqdm(iterable, **kw)``; off under --quiet, VHR_NO_PROGRESS=1, or when stderr is not a terminal."""
    from tqdm.auto import tqdm

    asked_off = bool(kw.pop("disable", False))
    disable = asked_off or os.environ.get("VHR_NO_PROGRESS") == "1" or not sys.stderr.isatty()
    return tqdm(iterable, disable=disable, dynamic_ncols=True, leave=False, **kw)
