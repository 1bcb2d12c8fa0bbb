"""Named sequences (vhr.subject.sequence), performance folders (vhr.recon.performance) and
``vhr recon capture-sequence`` (issue 16: sequences as input)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

import vhr.cli
from vhr.errors import InputError
from vhr.recon.performance import read_performance, write_performance
from vhr.subject.sequence import (
    SEQUENCES,
    SequenceSettings,
    make_named_sequence,
    make_sequence,
    motion_summary,
)

TINY = dict(width=64, views=(0, 1), spp=1, texture_res=64, template_seed=3, show_progress=False)


def _channels(frames):
    """(T, 11): angles (deg), translation (mm), gaze of the left eye (deg), jawOpen, blink, smile."""
    return np.column_stack([np.array([f.angles_deg for f in frames]), 1000 * np.array([f.translation for f in frames]),
                            np.array([f.gaze[0] for f in frames]),
                            np.array([[f.expression.get(k, 0.0) for k in ("jawOpen", "eyeBlinkLeft", "mouthSmileLeft")]
                                      for f in frames])])


@pytest.mark.parametrize("name", list(SEQUENCES))
def test_named_sequences_cover_the_motion_at_12_and_40_frames(name):
    for seed in (0, 3, 11):
        for n in (12, 40):
            fr = make_named_sequence(seed, name, n)
            m = motion_summary(fr)
            assert len(fr) == n and fr[0].time == 0.0 and fr[-1].time == pytest.approx(SEQUENCES[name].duration_s)
            assert m["rotation_deg"] >= 20.0 and m["translation_m"] >= 0.05, (seed, n, m)
            assert m["jaw_open"] >= 0.99 and m["blink"] >= 0.99 and m["blinks"] >= 2 and m["gaze_deg"] >= 10.0, m
            for f in fr:
                assert np.allclose(f.rotation @ f.rotation.T, np.eye(3)) and np.linalg.det(f.rotation) > 0
                assert all(0.0 <= w <= 1.0 for w in f.expression.values())
                assert np.abs(f.gaze).max() <= 40.0


def test_named_sequences_are_smooth_samples_of_one_curve():
    """Second differences / h^2 never exceed the dense curve's |f''| (the mean value theorem
    for a smooth curve; noise -- "sizzling" -- would grow as 1/h^2), and the 40-frame
    sequence moves little between neighbours."""
    for name in SEQUENCES:
        dense = _channels(make_named_sequence(3, name, 2001))
        bound = np.abs(np.diff(dense, 2, axis=0)).max(0) * 2000.0 ** 2
        for n in (12, 40):
            c = _channels(make_named_sequence(3, name, n))
            curv = np.abs(np.diff(c, 2, axis=0)).max(0) * (n - 1.0) ** 2
            assert np.all(curv <= 1.05 * bound + 1e-9), (name, n, curv / bound)
        assert np.abs(np.diff(dense[:, :3], 2, axis=0)).max() < 1e-3         # no noise at all
        c40 = _channels(make_named_sequence(3, name, 40))
        assert np.abs(np.diff(c40[:, :3], axis=0)).max() < 6.0                # degrees per frame


def test_named_sequences_seeded_and_checked():
    a, b = make_named_sequence(5, "talk", 12), make_named_sequence(5, "talk", 12)
    assert [f.to_dict() for f in a] == [f.to_dict() for f in b]
    assert not np.allclose(a[3].angles_deg, make_named_sequence(6, "talk", 12)[3].angles_deg)
    custom = SequenceSettings("slow", head_deg=(20.0, 0.0, 0.0))
    assert motion_summary(make_named_sequence(0, custom, 12))["rotation_deg"] > 30
    with pytest.raises(InputError, match="'sequence' must be one of default, talk"):
        make_named_sequence(0, "dance", 12)
    with pytest.raises(InputError, match="'frames'"):
        make_named_sequence(0, "default", 0)
    assert len(make_sequence(3, 4, fps=24, max_rotation_deg=30.0)) == 4   # the random kind is kept


@pytest.fixture(scope="module")
def perf(tmp_path_factory):
    d = tmp_path_factory.mktemp("perf") / "p"
    p = write_performance(d, 3, "default", 3, **TINY)
    return p


def _mtimes(d):
    return {p.relative_to(d): p.stat().st_mtime_ns for p in d.rglob("*") if p.is_file()}


def test_write_performance_layout_and_ground_truth(perf):
    d = perf.path
    assert perf.n_frames == 3 and perf.keys == ["0000", "0001", "0002"] and len(perf.cameras) == 2
    assert (d / "template" / "template.npz").is_file() and perf.template_dir == d / "template"
    assert perf.rotations.shape == (3, 3, 3) and perf.translations.shape == (3, 3)
    assert perf.eye_pivots.shape == (3, 2, 3) and perf.eye_radii.shape == (3, 2) and perf.gaze_deg.shape == (3, 2, 2)
    fr = make_named_sequence(3, "default", 3)
    for i, f in enumerate(fr):
        v, piv, _ = f.geometry(3)
        assert np.allclose(perf.eye_pivots[i], piv) and np.allclose(perf.rotations[i], f.rotation)
        assert np.allclose(perf.ground_truth_vertices(i), v, atol=1e-9)
        cap = perf.captures(i)
        assert cap.n_views == 2 and cap.images[0].shape == (64, 64) and cap.landmarks2d.shape == (2, 68, 2)
        assert cap.manifest["subject"]["expression"] == pytest.approx(f.expression)
    assert perf.expressions[1] == pytest.approx(fr[1].expression)
    tpl = perf.template()
    assert tpl.vertices.shape == perf.ground_truth_vertices(0).shape
    m = json.loads((d / "performance.json").read_text())
    assert m["sequence"]["name"] == "default" and m["subject"]["seed"] == 3 and m["views"] == [0, 1]
    assert not list(d.rglob("*.part*"))                                       # nothing half-written


def test_write_performance_resumes(perf, tmp_path):
    d = tmp_path / "p"
    shutil.copytree(perf.path, d)
    before = _mtimes(d)
    write_performance(d, 3, "default", 3, **TINY)
    assert _mtimes(d) == before                                               # nothing re-rendered
    shutil.rmtree(d / "frames" / "0001")                                      # as if killed before frame 1 ended
    write_performance(d, 3, "default", 3, **TINY)
    after = _mtimes(d)
    redone = {k for k in after if before.get(k) != after[k]}
    assert redone and all(str(k).startswith("frames/0001/") for k in redone), redone
    with pytest.raises(InputError, match="holds another performance.*width 64"):
        write_performance(d, 3, "default", 3, **{**TINY, "width": 96})


def test_read_performance_errors(perf, tmp_path):
    def copy(name):
        d = tmp_path / name
        shutil.copytree(perf.path, d)
        return d

    with pytest.raises(InputError, match="performance.json"):
        read_performance(tmp_path)
    d = copy("one")
    m = json.loads((d / "performance.json").read_text())
    m["frames"] = m["frames"][:1]
    (d / "performance.json").write_text(json.dumps(m))
    with pytest.raises(InputError, match="at least 2 frames.* has 1") as e:
        read_performance(d)
    assert "\n" not in str(e.value)
    d = copy("missing")
    shutil.rmtree(d / "frames" / "0002")
    with pytest.raises(InputError, match="frame '0002' is missing"):
        read_performance(d)
    d = copy("notemplate")
    shutil.rmtree(d / "template")
    with pytest.raises(InputError, match="template.*is missing"):
        read_performance(d)
    assert read_performance(d, need_template=False).template_dir is None
    from vhr.stage.calibration import read_rig, write_rig
    from vhr.stage.presets import load_rig

    d = copy("rigs")
    f1 = d / "frames" / "0001"
    write_rig(f1 / "calibration.yaml", load_rig("mvs-12", width=64)[2:4])   # other cameras, same count
    with pytest.raises(InputError, match="frame '0001' has camera .* where frame '0000'") as e:
        read_performance(d)
    assert "\n" not in str(e.value)
    cams = read_rig(d / "frames" / "0000" / "calibration.yaml")
    cams[1] = dataclasses.replace(cams[1], t=cams[1].t + 0.01)
    write_rig(f1 / "calibration.yaml", cams)
    with pytest.raises(InputError, match="camera 'cam\\w+' of frame '0001' has another calibration"):
        read_performance(d)
    (f1 / "images" / f"{cams[1].name}.exr").unlink()
    write_rig(f1 / "calibration.yaml", cams[:1])
    with pytest.raises(InputError, match="frame '0001'"):
        read_performance(d)


def test_write_performance_bad_input(tmp_path):
    with pytest.raises(InputError, match="'frames' must be an int >= 2"):
        write_performance(tmp_path / "a", 3, "default", 1, **TINY)
    with pytest.raises(InputError, match="'sequence'"):
        write_performance(tmp_path / "b", 3, "ballet", 4, **TINY)
    with pytest.raises(InputError, match="'views'"):
        write_performance(tmp_path / "c", 3, "default", 4, **{**TINY, "views": (0, 40)})
    assert not any((tmp_path / n).exists() for n in "abc")


def test_cli_capture_sequence(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        vhr.cli.main(["recon", "capture-sequence", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--sequence" in out and "--cluster" in out and "--workers" in out and "talk" in out
    for bad, says in ((["--sequence", "dance"], "dance"), (["--subject", "seed:3:smile"], "no expression"),
                      (["--workers", "0"], "--workers must be >= 1")):
        with pytest.raises(SystemExit) as e:                                   # argparse: one line, exit 2
            vhr.cli.main(["recon", "capture-sequence", *bad, "--out", str(tmp_path / "x"), "-q"])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and says in err and len(err.splitlines()) == 1, err
    assert vhr.cli.main(["recon", "capture-sequence", "--frames", "1", "--out", str(tmp_path / "z"), "-q"]) == 2
    assert "'--frames' must be >= 2" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in "xz")
    out = tmp_path / "perf"
    args = ["recon", "capture-sequence", "--subject", "seed:3", "--sequence", "talk", "--frames", "2", "--width", "64",
            "--views", "0,1", "--spp", "1", "--texture-res", "64", "--template-seed", "3", "--cluster", "none",
            "--out", str(out), "-q"]
    assert vhr.cli.main(args) == 0
    assert "wrote 2 frames x 2 views of seed:3 (talk)" in capsys.readouterr().out
    p = read_performance(out)
    assert p.n_frames == 2 and p.manifest["sequence"]["name"] == "talk"
