"""``vhr validate polarization`` ends in its key=value line, stderr merged, logging on."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

KEY_LINE = re.compile(r"^pol_sum_rel_err=\S+ cross_specular_frac=\S+$")


def test_validate_polarization_last_line(tmp_path):
    env = dict(os.environ, VHR_NO_PROGRESS="1", VHR_CACHE_DIR=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, "-m", "vhr.cli", "validate", "polarization", "--res", "16", "--spp", "2",
                        "--views", "2", "--json", str(tmp_path / "p.json")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                       text=True, env=env, timeout=600, cwd=tmp_path)
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert r.returncode == 0, "\n".join(lines[-20:])
    assert KEY_LINE.match(lines[-1]), lines[-1]
    kv = dict(x.split("=", 1) for x in lines[-1].split())
    data = json.loads((tmp_path / "p.json").read_text())
    assert abs(float(kv["pol_sum_rel_err"]) - data["pol_sum_rel_err"]) <= 1e-3 * max(data["pol_sum_rel_err"], 1e-3)
    assert float(kv["cross_specular_frac"]) == max(data["cross_frac"].values()) or \
        abs(float(kv["cross_specular_frac"]) - max(data["cross_frac"].values())) < 1e-3
    assert max(data["ma2007_frac"].values()) < 1e-3  # the renderer's exact case


def test_validate_polarization_bad_flag(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vhr.cli", "validate", "polarization", "--res", "4"],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode != 0
    assert "--res" in r.stdout and "Traceback" not in r.stdout
