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
