"""``vhr recon capture-gradients`` and ``vhr recon refine``: a small end-to-end run and bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from vhr.cli import main


@pytest.fixture()
def fake_capture(tmp_path):
    """A polarized capture folder's layout with blank 16 px images (the errors come before any
    rendering) and a frame folder with the template's own mesh."""
    from vhr.io.images import write_exr
    from vhr.stage.calibration import write_rig
    from vhr.stage.patterns import GRADIENT_AXES
    from vhr.stage.presets import load_rig
    from vhr.subject.template import load_template

    cams = load_rig("mvs-12", width=16)[:2]
    pol = tmp_path / "pol"
    write_rig(pol / "calibration.yaml", cams)
    for a in GRADIENT_AXES:
        for p in ("cross", "parallel"):
            for c in cams:
                write_exr(pol / "gradients" / f"{a}_{p}" / f"{c.name}.exr", np.ones((c.height, c.width), np.float32))
    (pol / "capture.json").write_text(json.dumps({"format": "vhr-captures", "views": [c.name for c in cams],
                                                  "polarization": {"axes": list(GRADIENT_AXES),
                                                                   "led_transmission": 0.5}}))
    (tmp_path / "frame").mkdir()
    np.savez(tmp_path / "frame" / "result.npz", vertices=load_template().vertices)
    return tmp_path


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory):
    """A 2-view, 64 px polarized gradient capture of seed 3 smiling, and a frame folder whose
    result.npz holds its exact mesh plus a 1 mm push along +z."""
    import vhr.subject as S

    d = tmp_path_factory.mktemp("refine")
    rc = main(["recon", "capture-gradients", "--subject", "seed:3:smile", "--views", "1,2", "--width", "64",
               "--spp", "4", "--out", str(d / "pol"), "-q"])
    assert rc == 0
    v = S.make(3, "smile", 256).vertices + np.array([0.0, 0.0, 1e-3])
    (d / "frame").mkdir()
    np.savez(d / "frame" / "result.npz", vertices=v)
    return d


@pytest.mark.slow
def test_refine_writes_mesh_and_log(small_capture, capsys):
    d = small_capture
    rc = main(["recon", "refine", "--frame", str(d / "frame"), "--gradients", str(d / "pol"), "--out",
               str(d / "out"), "--method", "render", "--budget", "4", "-q"])
    assert rc == 0, capsys.readouterr().err
    info = json.loads((d / "out" / "refine.json").read_text())
    assert info["method"] == "render"
    assert info["iterations"] >= 1 and info["stopped"] == "time_budget" and np.isfinite(info["losses"]).all()
    assert (d / "out" / "mesh.obj").is_file()
    with np.load(d / "out" / "result.npz") as r:
        assert r["vertices"].shape == r["stage_input"].shape
        assert np.abs(r["vertices"] - r["stage_input"]).max() > 0


@pytest.mark.slow
def test_refine_normals_writes_mesh_and_log(small_capture, capsys):
    d = small_capture
    rc = main(["recon", "refine", "--frame", str(d / "frame"), "--gradients", str(d / "pol"), "--out",
               str(d / "out-nf"), "-q"])
    assert rc == 0, capsys.readouterr().err
    info = json.loads((d / "out-nf" / "refine.json").read_text())
    assert info["method"] == "normals" and info["triangles_with_target"] > 0
    assert len(info["residual_deg"]) == 16 and np.isfinite(info["residual_deg"]).all()
    with np.load(d / "out-nf" / "result.npz") as r:
        assert np.abs(r["vertices"] - r["stage_input"]).max() > 0


def test_refine_bad_input(fake_capture, tmp_path, capsys):
    d = fake_capture
    base = ["recon", "refine", "--frame", str(d / "frame"), "--out", str(tmp_path / "o"), "-q"]
    assert main(base + ["--gradients", str(d / "pol"), "--method", "render", "--budget", "0"]) == 2
    assert "'--budget' must be > 0" in capsys.readouterr().err
    assert main(base + ["--gradients", str(tmp_path / "none")]) == 2
    assert "'--gradients' must be a capture folder" in capsys.readouterr().err
    broken = tmp_path / "broken"
    shutil.copytree(d / "pol", broken)
    next((broken / "gradients" / "z_cross").glob("*.exr")).unlink()
    assert main(base + ["--gradients", str(broken)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mismatched pattern counts" in err[0]
    flat = tmp_path / "flat"
    shutil.copytree(d / "pol", flat)
    man = json.loads((flat / "capture.json").read_text())
    del man["polarization"]
    (flat / "capture.json").write_text(json.dumps(man))
    assert main(base + ["--gradients", str(flat)]) == 2
    assert "has no polarized pairs" in capsys.readouterr().err
    np.savez(tmp_path / "result.npz", vertices=np.zeros((10, 3)))
    assert main(["recon", "refine", "--frame", str(tmp_path), "--gradients", str(d / "pol"), "--out",
                 str(tmp_path / "o"), "-q"]) == 2
    assert "template topology" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
