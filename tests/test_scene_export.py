"""``vhr scene export``: stock Mitsuba renders the exported XML to vhr's own image."""

from __future__ import annotations

import shutil
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from vhr.cli import main


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


def _rel_l1(a, b) -> float:
    return float(np.abs(a - b).sum() / max(np.abs(b).sum(), 1e-12))


@pytest.mark.parametrize("pattern", ["flat", "olat:7"])
def test_stock_mitsuba_renders_vhr_image(tmp_path, pattern):
    from vhr import backend
    from vhr.commands.scene import _pattern
    from vhr.io.images import read_exr
    from vhr.render.olat import render_patterns
    from vhr.render.subjects import resolve_subject
    from vhr.stage.presets import load_rig, load_stage

    out = tmp_path / "scene"
    assert main(["scene", "export", "--subject", "default", "--texture-res", "128", "--pattern", pattern,
                 "--camera", "2", "--res", "32", "--spp", "16", "--out", str(out), "-q"]) == 0
    xml = out / "scene.xml"
    types = {e.get("type") for e in ET.parse(xml).iter() if e.get("type")}
    assert not any(t.startswith("vhr") for t in types), types  # stock plugins only
    mi = backend.init()
    dome = load_stage("ndt-931")
    cam = load_rig("mvs-12", width=32)[2]
    parts, _ = resolve_subject("default", None, texture_res=128)
    pat = _pattern(dome, pattern)
    ref0, ref1 = (render_patterns(parts, dome, cam, [pat], spp=16, seed=s)[0] for s in (0, 3))
    scene = mi.load_file(str(xml))
    same = np.asarray(mi.render(scene))[..., :3]  # the XML's sampler seed 0: vhr's samples
    assert _rel_l1(same, ref0) < 2e-3
    other = np.asarray(mi.render(scene, seed=3))[..., :3]
    noise = _rel_l1(ref1, ref0)
    assert _rel_l1(other, ref0) < 1.25 * noise + 1e-3
    assert other.mean() == pytest.approx(ref0.mean(), rel=max(0.05, noise / 4))
    if pattern == "flat" and shutil.which("mitsuba"):  # the `mitsuba` command, too
        r = subprocess.run(["mitsuba", str(xml), "-o", str(tmp_path / "cmd.exr")], capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert _rel_l1(read_exr(tmp_path / "cmd.exr"), ref0) < 2e-3


def test_bad_pattern_and_camera(tmp_path, capsys):
    assert main(["scene", "export", "--pattern", "olat:99", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert "'--pattern' must be olat:<N> with N in [0, 40]" in err and "\n" not in err
    assert main(["scene", "export", "--camera", "40", "--out", str(tmp_path / "s")]) == 2
    assert "'--cameras'" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_register_plugins_makes_the_olat_integrator_loadable():
    """``vhr.register_plugins()`` after ``mi.set_variant`` is the one call a scene naming
    ``vhr_olat`` needs (here a fresh process, so nothing of vhr's backend ran before)."""
    import subprocess
    import sys

    code = ("import mitsuba as mi, vhr\n"
            "mi.set_variant('llvm_ad_rgb')\n"
            "try:\n"
            "    mi.load_dict({'type': 'vhr_olat', 'emitter_ids': '0,1', 'bank_sizes': '1,1'})\n"
            "    raise SystemExit('vhr_olat loaded before register_plugins()')\n"
            "except RuntimeError:\n"
            "    pass\n"
            "vhr.register_plugins()\n"
            "i = mi.load_dict({'type': 'vhr_olat', 'emitter_ids': '0,1', 'bank_sizes': '1,1'})\n"
            "print(type(i).__name__)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "OLAT" in r.stdout, r.stdout
