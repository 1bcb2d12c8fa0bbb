"""vhr.backend: variant choice and the clear libLLVM error."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from vhr import backend
from vhr.errors import BackendError


def test_finds_a_recent_libllvm_here():
    found = backend.find_libllvm()
    assert found is not None and found[1] >= backend.MIN_LLVM


def test_only_old_llvm_gives_the_install_hint(tmp_path, monkeypatch):
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"")
    (tmp_path / "libLLVM-14.so").write_bytes(b"")
    monkeypatch.setattr(backend, "_LIB_DIRS", (str(tmp_path),))
    monkeypatch.setattr(backend.glob, "glob", lambda pat, _g=backend.glob.glob: _g(pat) if str(tmp_path) in pat else [])
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    assert backend.find_libllvm() is None
    with pytest.raises(BackendError, match="apt-get install -y libllvm19"):
        backend._prepare_llvm()


def test_missing_llvm_path_is_one_line_not_a_crash(tmp_path):
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=str(tmp_path / "nope.so"), VHR_VARIANT="llvm_ad_rgb",
               VHR_NO_PROGRESS="1")
    r = subprocess.run([sys.executable, "-m", "vhr.cli", "olat", "render", "--subject", "sphere", "--res", "16",
                        "--spp", "1", "--cameras", "0", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 3, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and "apt-get install -y libllvm19" in lines[0]
    assert not (tmp_path / "out").exists()


def test_unknown_variant_is_refused():
    with pytest.raises(BackendError, match="'variant' must be one of"):
        backend.init("no_such_variant")


def test_variant_override(monkeypatch):
    monkeypatch.setenv("VHR_VARIANT", "scalar_rgb")
    assert backend.pick_variant() == "scalar_rgb"
