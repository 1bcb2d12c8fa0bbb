"""CLI smoke tests and bad input for olat / relight / validate / stage / demo (in-process)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhr.cli import build_parser, main


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


def _leaves(parser, prefix=()):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _leaves(sub, prefix + (name,))
            return
    yield prefix


def test_every_command_has_help(capsys):
    leaves = list(_leaves(build_parser()))
    assert ("olat", "render") in leaves and ("relight", "olat") in leaves and ("validate", "stage") in leaves
    assert ("demo",) in leaves
    for leaf in leaves:
        with pytest.raises(SystemExit) as e:
            main([*leaf, "--help"])
        assert e.value.code == 0
        assert "usage:" in capsys.readouterr().out


@pytest.fixture(scope="module")
def olat_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "olat"
    rc = main(["olat", "render", "--subject", "sphere", "--res", "16", "--spp", "2", "--cameras", "0,3",
               "--out", str(out), "-q"])
    assert rc == 0
    return out


def test_olat_render_writes_the_set(olat_dir):
    man = json.loads((olat_dir / "manifest.json").read_text())
    assert man["dome"]["n_conditions"] == 41 and len(man["cameras"]) == 2
    assert len(man["files"]) == 82 and all((olat_dir / f).is_file() for f in man["files"])
    assert (olat_dir / "olat_grid_cam00.png").is_file()
    assert man["units"]["length"] == "m" and man["spp"] == 2
    from vhr.render.olat import OLATSet

    s = OLATSet.load(olat_dir)
    assert s.images.shape == (2, 41, 16, 16, 3) and s.images.max() > 0


@pytest.mark.parametrize("source", [["--hdri", "studio", "--rotate", "90"], ["--pattern", "interview"]])
def test_relight_olat(olat_dir, tmp_path, source):
    out = tmp_path / "relit"
    assert main(["relight", "olat", "--olat", str(olat_dir), *source, "--out", str(out), "-q"]) == 0
    from vhr.io.images import read_exr

    img = read_exr(out / "relit_cam00.exr")
    assert img.shape == (16, 16, 3) and img.max() > 0 and np.isfinite(img).all()
    assert (out / "relit_cam03.png").is_file() and json.loads((out / "weights.json").read_text())["weights"]


def _bad(capsys, argv, needle):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and needle in err[0], err


def test_bad_input_gives_one_line_and_exit_2(capsys, tmp_path, olat_dir):
    out = tmp_path / "o"
    base = ["olat", "render", "--subject", "sphere", "--res", "16", "--spp", "1", "--out", str(out)]
    _bad(capsys, [*base, "--stage", "nope"], "'name' must be one of")
    _bad(capsys, [*base[:-2], "--spp", "0", "--out", str(out)], "'--spp' must be >= 1")
    _bad(capsys, [*base[:6], "--res", "-4", "--out", str(out)], "'--res' must be >= 8")
    _bad(capsys, [*base, "--cameras", "0,99"], "'--cameras' must be indices in [0, 11]")
    _bad(capsys, ["olat", "render", "--subject", str(tmp_path / "missing.obj"), "--out", str(out)], "existing OBJ/PLY")
    # an OBJ without UVs
    obj = tmp_path / "nouv.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    _bad(capsys, ["olat", "render", "--subject", str(obj), "--out", str(out)], "has no UV coordinates")
    # an unreadable texture
    obj2 = tmp_path / "uv.obj"
    obj2.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    bad_png = tmp_path / "tex.png"
    bad_png.write_bytes(b"not a png")
    _bad(capsys, ["olat", "render", "--subject", str(obj2), "--albedo", str(bad_png), "--out", str(out)],
         "not a readable image")
    assert not out.exists()
    # relight: missing OLAT dir, HDRI that is not 2:1
    _bad(capsys, ["relight", "olat", "--olat", str(tmp_path / "none"), "--out", str(out)], "manifest.json")
    from vhr.io.images import write_exr

    sq = tmp_path / "square.exr"
    write_exr(sq, np.ones((8, 8, 3), np.float32))
    _bad(capsys, ["relight", "olat", "--olat", str(olat_dir), "--hdri", str(sq), "--out", str(out)], "2:1 lat-long")
    _bad(capsys, ["relight", "olat", "--olat", str(olat_dir), "--hdri", "moon", "--out", str(out)], "'hdri' must be one of")
    assert not out.exists()
    assert not list(tmp_path.glob(".*part*"))  # no temporary leftovers


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["olat", "render"])
    assert e.value.code == 2
    assert "--out" in capsys.readouterr().err


def test_long_options_are_not_abbreviated(capsys):
    """``--work`` is an unknown flag, not ``--workers`` (which would read a folder as a count)."""
    with pytest.raises(SystemExit) as e:
        main(["recon", "evaluate-sequence", "--fast", "--work", "somewhere"])
    assert e.value.code == 2
    assert "unrecognized arguments: --work somewhere" in capsys.readouterr().err


def test_pattern_nan_and_range():
    from vhr.errors import InputError
    from vhr.stage.patterns import Pattern

    with pytest.raises(InputError, match="NaN/Inf at LED 1"):
        Pattern(np.array([0.0, np.nan, 0.5]))
    with pytest.raises(InputError, match=r"in \[0, 1\]"):
        Pattern(np.array([0.0, 1.5]))


def test_stage_list_and_calib(capsys, tmp_path):
    assert main(["stage", "list"]) == 0
    out = capsys.readouterr().out
    assert "ndt-931" in out and "mvs-12" in out and "ndt-50" in out
    assert main(["stage", "calib", "--rig", "mvs-12", "--res", "64", "--out", str(tmp_path / "rig.yaml")]) == 0
    from vhr.stage.calibration import read_rig

    assert len(read_rig(tmp_path / "rig.yaml")) == 12
