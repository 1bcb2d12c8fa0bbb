"""vhr.recon.sequence_report: the evaluation page's plots."""

from __future__ import annotations

import numpy as np

from vhr.recon.sequence_report import LOG_SPREAD, series_figure, wants_log_axis


def test_log_axis_only_for_a_wide_positive_spread():
    t = np.ones(5)
    assert wants_log_axis({"phase5": 0.8 * t, "tracking": 40.0 * t})            # a drifting baseline
    assert not wants_log_axis({"phase5": 0.8 * t, "phase2": 3.7 * t})           # the same scale
    assert not wants_log_axis({"a": 0.8 * t, "b": 0.8 * LOG_SPREAD * t})        # exactly the factor: linear
    assert not wants_log_axis({"a": np.array([-1.0, 1.0]), "b": 100 * t})       # a signed series
    assert wants_log_axis({"a": np.array([np.nan, 1.0, 1.0]), "b": 50 * t})     # NaN frames are left out
    assert not wants_log_axis({})


def test_series_figure_writes_a_png(tmp_path):
    t = np.linspace(0, 2, 6)
    out = series_figure(tmp_path / "img" / "corr.png", t, {"phase5": np.full(6, 0.8), "tracking": 10 + 10 * t},
                        "correspondence", "mm", marks=np.arange(6) % 4 == 1)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not list((tmp_path / "img").glob(".*part*"))
