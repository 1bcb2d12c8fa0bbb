"""vhr.subject.cache under another process's writes: entries that appear or vanish meanwhile."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np

import vhr.subject.cache as C


def _skin(value: float):
    a = np.full((2, 2), value, np.float32)
    return SimpleNamespace(**{n: a for n in C._ARRAYS}, spots=[], wrinkle_weights={}, chart="face", pores=None)


def test_an_entry_written_meanwhile_by_another_process_is_kept(tmp_path, monkeypatch):
    real = os.rename

    def rename(src, dst):          # another process puts the same entry in place just before us
        if Path(dst).name == "abc" and Path(src).name.startswith(".tmp-abc"):
            C.os.rename = real
            other = tmp_path / ".tmp-other"
            other.mkdir()
            (other / "meta.pkl").write_text("theirs")
            real(other, dst)
        return real(src, dst)

    monkeypatch.setattr(C.os, "rename", rename)
    C._write(tmp_path, "abc", {"k": 1}, _skin(1.0))
    assert (tmp_path / "abc" / "meta.pkl").read_text() == "theirs"          # theirs kept, no error
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]  # ours cleaned up


def test_an_existing_entry_is_replaced_whole(tmp_path):
    (tmp_path / "abc").mkdir()
    (tmp_path / "abc" / "meta.pkl").write_text("unreadable")
    C._write(tmp_path, "abc", {"k": 1}, _skin(2.0))
    assert np.load(tmp_path / "abc" / "albedo.npy")[0, 0] == 2.0 and (tmp_path / "abc" / "meta.pkl").stat().st_size > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["abc"]


def test_eviction_skips_entries_that_vanish(tmp_path):
    (tmp_path / "keep").mkdir()

    class Root:                     # a listing that names folders another process has just removed
        def iterdir(self):
            return iter([tmp_path / ".tmp-gone", tmp_path / "gone", tmp_path / "keep"])

    C._evict(Root(), "keep")        # no FileNotFoundError
    assert (tmp_path / "keep").is_dir()
