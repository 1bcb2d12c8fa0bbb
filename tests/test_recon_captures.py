"""Capture folders (vhr.recon.captures): round trip and bad-input errors; the rasteriser."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.io.images import write_exr
from vhr.recon.captures import read_captures, read_template
from vhr.stage.calibration import write_rig
from vhr.stage.presets import load_rig


def _fake_capture(d, n=3, width=32, template=False, sizes=None):
    cams = load_rig("mvs-12", width=width)[:n]
    write_rig(d / "calibration.yaml", cams)
    rng = np.random.default_rng(0)
    for i, c in enumerate(cams):
        h, w = (c.height, c.width) if sizes is None else sizes[i]
        write_exr(d / "images" / f"{c.name}.exr", rng.random((h, w)).astype(np.float32))
    if template:
        from vhr.subject.template import load_template

        t = load_template()
        np.savez(d / "template.npz", vertices=t.vertices, faces=t.faces)
    return cams


def test_read_captures_roundtrip(tmp_path):
    cams = _fake_capture(tmp_path, 3)
    lm = {cams[0].name: np.zeros((68, 2)).tolist(), cams[1].name: None}
    (tmp_path / "landmarks.json").write_text(json.dumps(lm))
    c = read_captures(tmp_path)
    assert c.n_views == 3 and c.images[0].shape == (32, 32) and c.images[0].dtype == np.float32
    assert [x.name for x in c.cameras] == [x.name for x in cams]
    assert np.isfinite(c.landmarks2d[0]).all() and np.isnan(c.landmarks2d[1]).all()


def test_read_captures_count_mismatch(tmp_path):
    cams = _fake_capture(tmp_path, 3)
    (tmp_path / "images" / f"{cams[2].name}.exr").unlink()
    with pytest.raises(InputError, match="3 cameras but images/ holds 2"):
        read_captures(tmp_path)


def test_read_captures_sizes_differ(tmp_path):
    _fake_capture(tmp_path, 2, sizes=[(32, 32), (16, 16)])
    with pytest.raises(InputError, match="one size"):
        read_captures(tmp_path)


def test_read_captures_size_vs_calibration(tmp_path):
    _fake_capture(tmp_path, 2, sizes=[(16, 16), (16, 16)])
    with pytest.raises(InputError, match="calibrated size"):
        read_captures(tmp_path)


def test_read_captures_missing_calibration(tmp_path):
    _fake_capture(tmp_path, 2)
    (tmp_path / "calibration.yaml").unlink()
    with pytest.raises(InputError, match="calibration"):
        read_captures(tmp_path)


def test_read_template_other_topology(tmp_path):
    _fake_capture(tmp_path, 2, template=True)
    assert read_template(tmp_path).vertices.shape[1] == 3
    np.savez(tmp_path / "template.npz", vertices=np.zeros((100, 3)), faces=np.zeros((10, 3), int))
    with pytest.raises(InputError, match="topology"):
        read_template(tmp_path)


def test_colmap_calibration(tmp_path):
    cams = _fake_capture(tmp_path, 2)
    (tmp_path / "calibration.yaml").unlink()
    write_rig(tmp_path / "colmap", cams)
    c = read_captures(tmp_path)
    assert np.allclose(c.cameras[1].K, cams[1].K)
    shutil.rmtree(tmp_path / "colmap")


def test_rasterize_matches_projection():
    from vhr.recon.correspond import rasterize
    from vhr.stage.camera import Camera

    cam = Camera.look_at("c", [0, 0, 1.0], [0, 0, 0], width=64, height=64, fov_deg=40)
    # a square at z = 0 facing the camera, split in two triangles
    V = np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    r = rasterize(cam, V, F)
    p = cam.project(V)
    lo, hi = p.min(0), p.max(0)
    ys, xs = np.nonzero(r.mask)
    assert xs.min() >= lo[0] - 1 and xs.max() <= hi[0] + 1 and ys.min() >= lo[1] - 1 and ys.max() <= hi[1] + 1
    assert abs(r.mask.sum() - np.prod(hi - lo)) < 0.1 * np.prod(hi - lo)
    assert np.allclose(r.depth[r.mask], 1.0)
    pts = r.interpolate(V, F)[r.mask]
    # reprojection of interpolated points is the pixel centre
    assert np.abs(cam.project(pts) - np.c_[xs, ys]).max() < 1e-6
    assert r.front.all()
    # a second, nearer triangle occludes
    V2 = np.vstack([V, [[-0.05, -0.05, 0.2], [0.05, -0.05, 0.2], [0.0, 0.05, 0.2]]])
    F2 = np.vstack([F, [[4, 5, 6]]])
    r2 = rasterize(cam, V2, F2)
    assert (r2.face == 2).sum() > 10 and np.allclose(r2.depth[r2.face == 2], 0.8)
