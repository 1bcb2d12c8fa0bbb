"""Commands that end in a ``key=value`` line print it last, on stdout and stderr together.

Scripts read the last line of a command's output; a log line after it (a timing, a
warning) breaks them. Each command runs in a subprocess with stderr merged into stdout,
logging at INFO (no ``-q``), in a configuration small enough for the test suite.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np

KEY_LINE = re.compile(r"^[A-Za-z_][\w.-]*=\S+( [A-Za-z_][\w.-]*=\S+)*$")


def run_merged(args: list[str], tmp_path, timeout: int = 900) -> tuple[int, list[str]]:
    """(exit code, non-empty output lines) of ``python -m vhr.cli ARGS``, stderr into stdout."""
    env = dict(os.environ, VHR_NO_PROGRESS="1", VHR_CACHE_DIR=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, "-m", "vhr.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                       text=True, env=env, timeout=timeout, cwd=tmp_path)
    return r.returncode, [ln for ln in r.stdout.splitlines() if ln.strip()]


def key_values(line: str) -> dict[str, str]:
    assert KEY_LINE.match(line), f"not a key=value line: {line!r}"
    return dict(kv.split("=", 1) for kv in line.split())


def test_validate_stage(tmp_path):
    rc, lines = run_merged(["validate", "stage", "--subject", "sphere", "--res", "16", "--spp", "2",
                            "--json", str(tmp_path / "v.json")], tmp_path)
    assert rc == 0, "\n".join(lines[-20:])
    assert any(ln.startswith("INFO ") for ln in lines), "logging was not on: the test would prove nothing"
    kv = key_values(lines[-1])
    assert list(kv) == ["linearity_rel_err", "env_err_41", "env_err_146", "env_err_931"]
    assert all(np.isfinite(float(v)) and float(v) >= 0 for v in kv.values())
    assert json.loads((tmp_path / "v.json").read_text())["res"] == 16


def test_validate_skin(tmp_path):
    """``vhr validate skin`` at a tiny configuration: the table, then its key line last (the
    numbers at 256 px face maps mean little; the 4K run is in docs/skin.md's note)."""
    rc, lines = run_merged(["validate", "skin", "--texture-res", "256", "--spp", "4", "--size", "96",
                            "--json", str(tmp_path / "s.json"), "--out", str(tmp_path / "o")], tmp_path)
    assert rc == 0, "\n".join(lines[-20:])
    rec = json.loads((tmp_path / "o" / "results.json").read_text())
    assert rec["name"] == "skin-seed0-textureres256-spp4-size96"
    kv = key_values(lines[-1])
    assert list(kv) == ["face_mm_per_texel", "pore_recall", "pore_precision", "flow_epe_ratio"]
    assert 0.9 < float(kv["face_mm_per_texel"]) < 1.4          # 16x the 4K texel (0.07 mm)
    assert all(0.0 <= float(kv[k]) <= 1.0 for k in ("pore_recall", "pore_precision"))
    assert float(kv["flow_epe_ratio"]) > 0
    assert abs(rec["summary"]["pore_precision"] - float(kv["pore_precision"])) < 1e-3
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["val_seed"] == 1000 and len(data["seams"]) == 2
    rc, lines = run_merged(["validate", "skin", "--texture-res", "1000"], tmp_path)
    assert rc == 2 and "power of two" in lines[-1]


def test_relight_evaluate(tmp_path):
    """``vhr relight evaluate`` in its smallest configuration (--fast at 32 px, 2 video frames,
    2 spp, 2 epochs; it renders, trains and scores for real): the table, then the key line
    last, after the ``evaluate took`` log line."""
    rc, lines = run_merged(["relight", "evaluate", "--fast", "--size", "32", "--frames", "2", "--spp", "2",
                            "--epochs", "2", "--out", str(tmp_path / "o")], tmp_path)
    assert rc == 0, "\n".join(lines[-20:])
    assert any(ln.startswith("INFO vhr.relight: evaluate took") for ln in lines), "\n".join(lines[-20:])
    kv = key_values(lines[-1])
    assert list(kv) == ["psnr_olat", "psnr_relit", "psnr_sh", "psnr_nearest"]
    assert all(np.isfinite(float(v)) and 0 < float(v) < 100 for v in kv.values())
    rec = json.loads((tmp_path / "o" / "results.json").read_text())
    assert rec["name"] == "relight-fast-size32-frames2-spp2-epochs2" and rec["key_line"] == lines[-1]
    page = (tmp_path / "o" / "report.html").read_text()          # the page: key line, table, relit frames
    assert lines[-1] in page and "<table>" in page and 'src="relit.png"' in page
    assert (tmp_path / "o" / "relit.png").stat().st_size > 1000 and "examples" not in rec["results"]
