"""Frame-parallel, resumable work (vhr.recon.frames_parallel): the plain loop and Ray agree,
failures are retried and named, killed runs resume."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from vhr.commands.common import add_cluster_flags, cluster_kwargs
from vhr.errors import InputError
from vhr.io.atomic import atomic_dir
from vhr.recon.frames_parallel import (
    DONE,
    FrameError,
    cluster_session,
    frame_key,
    map_frames,
)


def _log(out: str, i) -> None:
    """One line per call of frame i (to count recomputations)."""
    with open(Path(out) / f"calls-{i}.log", "a") as fh:
        fh.write(f"{os.getpid()}\n")


def _calls(out, i) -> int:
    p = Path(out) / f"calls-{i}.log"
    return len(p.read_text().splitlines()) if p.exists() else 0


@dataclass(frozen=True)
class Square:
    """Writes out/<key>/x.npy atomically and returns a small dict; picklable for Ray.

    fail: frames that raise RuntimeError on their first call (a flag file remembers);
    always: frames that always raise; die: frames whose process exits on the first call
    (a worker killed mid-frame); bad_input: frames that raise InputError."""

    out: str
    fail: tuple = ()
    always: tuple = ()
    die: tuple = ()
    bad_input: tuple = ()

    def __call__(self, i):
        _log(self.out, i)
        flag = Path(self.out) / f"tried-{i}"
        first = not flag.exists()
        flag.touch()
        if i in self.always or (i in self.fail and first):
            raise RuntimeError(f"boom on {i}\nsecond line")
        if i in self.die and first:
            os._exit(1)
        if i in self.bad_input:
            raise InputError(f"bad settings for {i}")
        with atomic_dir(Path(self.out) / frame_key(i)) as tmp:
            np.save(tmp / "x.npy", np.arange(4.0) * i)
        return {"i": i, "square": i * i, "pid": os.getpid()}


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray session (2 CPUs) for the module; shut down at the end."""
    pytest.importorskip("ray")
    with cluster_session("local", workers=2):
        yield


def _files(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): np.load(p).tolist() for p in sorted(d.rglob("x.npy"))}


def test_none_and_local_agree(tmp_path, ray_local):
    items = [0, 1, 2, 3, 4]
    a, b = tmp_path / "a", tmp_path / "b"
    ra = map_frames(Square(str(a)), items, out_dir=a, cluster="none", show_progress=False)
    rb = map_frames(Square(str(b)), items, out_dir=b, cluster="local", workers=2, show_progress=False)
    strip = [{k: v for k, v in r.items() if k != "pid"} for r in ra]
    assert strip == [{"i": i, "square": i * i} for i in items]
    assert strip == [{k: v for k, v in r.items() if k != "pid"} for r in rb]
    assert _files(a) == _files(b) and len(_files(a)) == 5
    assert {r["pid"] for r in ra} == {os.getpid()} and os.getpid() not in {r["pid"] for r in rb}   # Ray workers
    assert all((b / frame_key(i) / DONE).is_file() for i in items) and not list(b.glob(".*part*"))
    # done frames are skipped, their results read back from the markers
    again = map_frames(Square(str(b)), items, out_dir=b, cluster="local", workers=2, show_progress=False)
    assert again == rb and all(_calls(b, i) == 1 for i in items)


@pytest.mark.parametrize("cluster", ["none", "local"])
def test_failed_run_resumes_without_recomputing(tmp_path, cluster, ray_local):
    fn = Square(str(tmp_path), fail=(2,))
    with pytest.raises(FrameError) as e:
        map_frames(fn, range(4), out_dir=tmp_path, cluster=cluster, workers=2, retries=0, show_progress=False)
    msg = str(e.value)
    assert "frame '0002'" in msg and "RuntimeError: boom on 2" in msg and "\n" not in msg, msg
    assert "3 of 4 frames are done" in msg
    assert [(tmp_path / frame_key(i) / DONE).is_file() for i in range(4)] == [True, True, False, True]
    res = map_frames(fn, range(4), out_dir=tmp_path, cluster=cluster, workers=2, retries=0, show_progress=False)
    assert [r["square"] for r in res] == [0, 1, 4, 9]
    assert [_calls(tmp_path, i) for i in range(4)] == [1, 1, 2, 1]          # only the failed frame again


@pytest.mark.parametrize("cluster", ["none", "local"])
def test_retries_and_errors_name_the_frame(tmp_path, cluster, ray_local):
    a = tmp_path / "a"
    res = map_frames(Square(str(a), fail=(1,)), range(3), out_dir=a, cluster=cluster, workers=2, retries=1,
                     show_progress=False)
    assert [r["square"] for r in res] == [0, 1, 4] and _calls(a, 1) == 2  # retried within the run
    b = tmp_path / "b"
    with pytest.raises(FrameError, match=r"frame '0001' failed after 3 tries: RuntimeError: boom on 1;"):
        map_frames(Square(str(b), always=(1,)), range(3), out_dir=b, cluster=cluster, workers=2, retries=2,
                   show_progress=False)
    assert _calls(b, 1) == 3 and (b / "0000" / DONE).is_file() and (b / "0002" / DONE).is_file()
    c = tmp_path / "c"
    with pytest.raises(InputError, match=r"frame '0002': bad settings for 2") as e:
        map_frames(Square(str(c), bad_input=(2,)), range(3), out_dir=c, cluster=cluster, workers=2,
                   show_progress=False)
    assert "\n" not in str(e.value) and _calls(c, 2) == 1                 # bad input is not retried


def test_dead_worker_is_retried(tmp_path, ray_local):
    res = map_frames(Square(str(tmp_path), die=(1,)), range(3), out_dir=tmp_path, cluster="local", workers=2,
                     retries=1, show_progress=False)
    assert [r["square"] for r in res] == [0, 1, 4] and _calls(tmp_path, 1) == 2


def test_keys_checks_and_flags(tmp_path, monkeypatch):
    assert frame_key(7) == "0007" and frame_key("a") == "a" and frame_key(Path("/x/frames/0003")) == "0003"
    with pytest.raises(InputError, match="'items' must be items with distinct keys"):
        map_frames(Square(str(tmp_path)), [1, 1], out_dir=tmp_path, cluster="none", show_progress=False)
    with pytest.raises(InputError, match="'retries'"):
        map_frames(Square(str(tmp_path)), [1], out_dir=tmp_path, cluster="none", retries=-1)
    with pytest.raises(InputError, match="'workers'"):
        map_frames(Square(str(tmp_path)), [1], out_dir=tmp_path, cluster="local", workers=0)
    monkeypatch.setitem(sys.modules, "ray", None)                              # as if Ray were not installed
    with pytest.raises(InputError, match="pip install ray"):
        map_frames(Square(str(tmp_path)), [1, 2], out_dir=tmp_path / "r", cluster="local", workers=2)
    monkeypatch.undo()
    p = argparse.ArgumentParser()
    add_cluster_flags(p)
    a = p.parse_args(["--cluster", "none", "--workers", "3"])
    assert cluster_kwargs(a) == {"cluster": "none", "workers": 3, "retries": 2}
    assert "ray://" in p.format_help() and "resumes" in p.format_help()
