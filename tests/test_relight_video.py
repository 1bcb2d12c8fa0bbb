"""``vhr relight video`` on video files: MP4 in and out through PyAV (``vhr[video]``), bad input."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("cv2")

from vhr.errors import InputError  # noqa: E402

S = 32


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    torch.set_num_threads(1)
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


def _model_dir(tmp_path):
    from vhr.relight.calibration import Calibration
    from vhr.relight.unet import UNet, UNetConfig, save_unet

    torch.manual_seed(0)
    d = tmp_path / "model"
    save_unet(UNet(UNetConfig(depth=3, base_width=4, max_width=8)), d / "final.pt")
    cal = Calibration(2.4, 1.9, 1.0, "dual", 0.0, tuple(tuple(r) for r in np.full((41, 3), 0.02)))
    (d / "calibration.json").write_text(json.dumps({**cal.to_dict(), "stage": "ndt-931", "size": [S, S]}))
    return d


def _frames(n=5, size=S):
    yy, xx = np.mgrid[:size, :size]
    out = []
    for t in range(n):
        img = np.full((size, size, 3), 20, np.uint8)
        img[(yy - size // 2) ** 2 + (xx - size // 2 + 1 - t) ** 2 < (size // 3) ** 2] = (200, 160, 140)
        out.append(img)
    return out


def _write_mp4(path, frames, fps=12):
    """A tiny MP4 written with PyAV directly (not with the code under test)."""
    av = pytest.importorskip("av")
    with av.open(str(path), mode="w") as c:
        s = c.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def _read_mp4(path):
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        rate = float(s.average_rate)
        return [f.to_ndarray(format="rgb24") for f in c.decode(s)], rate


def test_mp4_in_mp4_out(tmp_path):
    pytest.importorskip("av")
    from vhr.cli import main

    src = _write_mp4(tmp_path / "in.mp4", _frames(5))
    out = tmp_path / "relit.mp4"
    rc = main(["relight", "video", "--model", str(_model_dir(tmp_path)), "--frames", str(src), "--out", str(out),
               "--batch", "2", "--rotate-per-frame", "20", "-q"])
    assert rc == 0
    frames, rate = _read_mp4(out)
    assert len(frames) == 5 and frames[0].shape == (S, S, 3) and abs(rate - 12) < 1e-6   # the input's rate
    assert max(f.max() for f in frames) > 0
    assert not list(tmp_path.glob(".relit.*"))   # no temporary file left


def test_mp4_in_frames_out_matches_a_frame_folder(tmp_path):
    """A video's frames give what the same frames give as PNGs (the decoded pixels, relit)."""
    pytest.importorskip("av")
    from vhr.io.images import read_exr, write_png
    from vhr.relight.infer import load_relighter, relight_video

    src = _write_mp4(tmp_path / "in.mp4", _frames(3))
    decoded, _ = _read_mp4(src)
    folder = tmp_path / "frames"
    for t, f in enumerate(decoded):
        write_png(folder / f"f{t:04d}.png", f)
    rl = load_relighter(_model_dir(tmp_path))
    a = relight_video(rl, src, "courtyard", tmp_path / "a", show_progress=False)
    b = relight_video(rl, folder, "courtyard", tmp_path / "b", show_progress=False)
    assert a.frames == b.frames == 3 and len(a.files) == 3
    for t in range(3):
        np.testing.assert_allclose(read_exr(tmp_path / "a" / f"relit_{t:04d}.exr"),
                                   read_exr(tmp_path / "b" / f"relit_{t:04d}.exr"), rtol=1e-5, atol=1e-6)
    # a frame folder in, an MP4 out, at --fps
    c = relight_video(rl, folder, "courtyard", tmp_path / "c.mp4", show_progress=False, fps=24)
    frames, rate = _read_mp4(c.files[0])
    assert c.frames == 3 and len(frames) == 3 and abs(rate - 24) < 1e-6


def test_bad_video_input_is_one_line_exit_2(tmp_path, capsys):
    pytest.importorskip("av")
    from vhr.cli import main

    model = str(_model_dir(tmp_path))
    not_video = tmp_path / "notes.mp4"
    not_video.write_text("this is not a video\n")
    no_ext = tmp_path / "data.bin"
    no_ext.write_bytes(b"\x00" * 100)
    wrong_size = _write_mp4(tmp_path / "big.mp4", _frames(2, size=48))
    for frames, msg in ((tmp_path / "missing.mp4", "no such file"), (not_video, "must be a video file"),
                        (no_ext, "must be a video file"), (wrong_size, "size")):
        capsys.readouterr()
        rc = main(["relight", "video", "--model", model, "--frames", str(frames), "--out", str(tmp_path / "o.mp4"),
                   "-q"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and msg in err[0] and err[0].startswith("vhr relight: error:"), err
    assert not (tmp_path / "o.mp4").exists() and not list(tmp_path.glob(".o.*"))


def test_missing_pyav_names_the_extra(tmp_path, monkeypatch):
    from vhr.relight.video_io import VideoWriter, require_av

    monkeypatch.setitem(sys.modules, "av", None)   # import av raises ImportError
    with pytest.raises(InputError, match=r"pip install 'vhr\[video\]'"):
        require_av()
    with pytest.raises(InputError, match=r"vhr\[video\]"):
        VideoWriter(tmp_path / "x.mp4")
    from vhr.relight.infer import frame_source

    (tmp_path / "v.mp4").write_bytes(b"\x00")
    with pytest.raises(InputError, match=r"vhr\[video\]"):
        frame_source(tmp_path / "v.mp4")
