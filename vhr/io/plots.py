"""Matplotlib for the reports: imported lazily, drawn off-screen, figures saved atomically.

One home for the two things every report module needs (a headless ``pyplot`` and a PNG
written under a temporary name and renamed when complete), so that no report leaves a
half-written figure and no command pays matplotlib's import unless it draws.
"""

from __future__ import annotations

from pathlib import Path

from vhr.io.atomic import atomic_path

__all__ = ["pyplot", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the off-screen Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, **savefig_kw) -> Path:
    """Save ``fig`` as a PNG at ``path`` (atomic) and close it; return the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", **savefig_kw)
    pyplot().close(fig)
    return path
