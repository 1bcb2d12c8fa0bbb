"""``vhr recon``: bad input exits with code 2 and a one-line message."""

from __future__ import annotations

import numpy as np

from vhr.cli import main


def test_frame_missing_captures(tmp_path, capsys):
    rc = main(["recon", "frame", "--captures", str(tmp_path / "nope"), "--template", str(tmp_path),
               "--out", str(tmp_path / "o"), "-q"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "captures" in err[0]


def test_frame_count_mismatch(tmp_path, capsys):
    from vhr.io.images import write_exr
    from vhr.stage.calibration import write_rig
    from vhr.stage.presets import load_rig

    cams = load_rig("mvs-12", width=16)[:3]
    write_rig(tmp_path / "cap" / "calibration.json", cams)
    for c in cams[:2]:
        write_exr(tmp_path / "cap" / "images" / f"{c.name}.exr", np.zeros((16, 16), np.float32))
    rc = main(["recon", "frame", "--captures", str(tmp_path / "cap"), "--template", str(tmp_path / "cap"),
               "--out", str(tmp_path / "o"), "-q"])
    assert rc == 2
    assert "3 cameras but images/ holds 2" in capsys.readouterr().err


def test_frame_bad_template_topology(tmp_path, capsys):
    from vhr.io.images import write_exr
    from vhr.stage.calibration import write_rig
    from vhr.stage.presets import load_rig

    cams = load_rig("mvs-12", width=16)[:2]
    for sub in ("cap", "tpl"):
        write_rig(tmp_path / sub / "calibration.yaml", cams)
        for c in cams:
            write_exr(tmp_path / sub / "images" / f"{c.name}.exr", np.zeros((16, 16), np.float32))
    np.savez(tmp_path / "tpl" / "template.npz", vertices=np.zeros((10, 3)))
    rc = main(["recon", "frame", "--captures", str(tmp_path / "cap"), "--template", str(tmp_path / "tpl"),
               "--out", str(tmp_path / "o"), "-q"])
    assert rc == 2
    assert "topology" in capsys.readouterr().err


def test_evaluate_bad_expression(tmp_path, capsys):
    rc = main(["recon", "evaluate", "--fast", "--expressions", "grin", "--out", str(tmp_path), "-q"])
    assert rc == 2
    assert "expressions" in capsys.readouterr().err


def test_frame_negative_iterations(tmp_path):
    rc = main(["recon", "frame", "--captures", str(tmp_path), "--template", str(tmp_path), "--out",
               str(tmp_path / "o"), "--iterations", "-1", "-q"])
    assert rc == 2
