"""Calibration files: OpenCV FileStorage, JSON and COLMAP text round trips."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.stage import calibration as cal
from vhr.stage.camera import Camera
from vhr.stage.presets import load_rig


@pytest.fixture
def np_rng():
    return np.random.default_rng(1234)


@pytest.fixture
def rig(np_rng) -> list[Camera]:
    """Presets plus random cameras: no distortion, k1..p2 only, and all five coefficients."""
    cams = load_rig("mvs-12")[:4] + load_rig("ndt-50")[::10]
    for i in range(6):
        R, _ = cv2.Rodrigues(np_rng.normal(size=3))
        W, H = int(np_rng.integers(100, 5000)), int(np_rng.integers(100, 5000))
        K = np.array([[np_rng.uniform(100, 9000), 0, np_rng.uniform(0, W)], [0, np_rng.uniform(100, 9000),
                      np_rng.uniform(0, H)], [0, 0, 1]])
        dist = np_rng.normal(scale=0.05, size=5)
        if i % 3 == 0:
            dist[:] = 0
        elif i % 3 == 1:
            dist[4] = 0
        cams.append(Camera(f"rand{i}", K=K, R=R, t=np_rng.normal(size=3) * 3, width=W, height=H, dist=dist,
                           fps=float(np_rng.uniform(1, 200)), exposure_ms=float(np_rng.uniform(0.1, 30)),
                           mono=bool(i % 2)))
    cams = [replace(c, name=f"{c.name}_{i}") for i, c in enumerate(cams)]
    return cams


def _max_err(a: list[Camera], b: list[Camera]) -> float:
    assert [c.name for c in a] == [c.name for c in b]
    for x, y in zip(a, b):
        assert (x.width, x.height, x.fps, x.exposure_ms, x.mono) == (y.width, y.height, y.fps, y.exposure_ms, y.mono)
    return max(max(np.abs(x.K - y.K).max(), np.abs(x.R - y.R).max(), np.abs(x.t - y.t).max(),
                   np.abs(x.dist - y.dist).max()) for x, y in zip(a, b))


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".xml"])
def test_opencv_round_trip_exact(tmp_path, rig, suffix):
    p = tmp_path / f"rig{suffix}"
    cal.write_opencv(p, rig)
    assert _max_err(rig, cal.read_opencv(p)) == 0.0
    assert [f.name for f in tmp_path.iterdir()] == [p.name]  # no temporary left behind
    if suffix == ".yaml":  # the usual OpenCV names, readable by plain cv2.FileStorage
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        node = fs.getNode("cameras").at(0)
        np.testing.assert_array_equal(node.getNode("camera_matrix").mat(), rig[0].K)
        assert node.getNode("image_width").real() == rig[0].width
        assert node.getNode("distortion_coefficients").mat().shape == (5, 1)
        fs.release()


def test_json_round_trip_exact(tmp_path, rig):
    p = tmp_path / "rig.json"
    cal.write_json(p, rig)
    assert _max_err(rig, cal.read_json(p)) == 0.0


def test_colmap_round_trip(tmp_path, rig):
    d = tmp_path / "sparse"
    cal.write_colmap(d, rig)
    assert sorted(f.name for f in d.iterdir()) == ["cameras.txt", "images.txt", "points3D.txt"]
    back = cal.read_colmap(d)
    err = _max_err(rig, back)
    print(f"COLMAP round trip max |difference| = {err:.2e}")
    assert err < 1e-12 * 10000  # float64 round-off on values up to ~1e4 (the +-0.5 shift, quaternions)
    X = np.random.default_rng(0).uniform(-0.3, 0.3, (20, 3))
    for a, b in zip(rig, back):
        np.testing.assert_allclose(b.project(X), a.project(X), atol=1e-9)
    assert cal.read_colmap(d / "cameras.txt")[0].name == rig[0].name


def test_colmap_conventions(tmp_path):
    cam = Camera.look_at("front", eye=[0, 0, 2], target=[0, 0, 0], width=640, height=480, fov_deg=50)
    cam2 = replace(cam, name="distorted", dist=np.array([0.1, -0.02, 0.001, 0.002, 0.0]))
    cam3 = replace(cam, name="full", dist=np.array([0.1, -0.02, 0.001, 0.002, 0.03]))
    cal.write_colmap(tmp_path, [cam, cam2, cam3])
    rows = [ln.split() for ln in (tmp_path / "cameras.txt").read_text().splitlines() if ln and ln[0] != "#"]
    assert [r[1] for r in rows] == ["PINHOLE", "OPENCV", "FULL_OPENCV"]
    # COLMAP's principal point of a centred image is (W/2, H/2); vhr's is ((W-1)/2, (H-1)/2)
    assert float(rows[0][6]) == 320.0 and float(rows[0][7]) == 240.0 and cam.K[0, 2] == 319.5
    assert len(rows[1]) == 4 + 8 and len(rows[2]) == 4 + 12
    img = [ln.split() for ln in (tmp_path / "images.txt").read_text().splitlines() if ln and ln[0] != "#"]
    q = np.array([float(x) for x in img[0][1:5]])
    np.testing.assert_allclose(cal.quaternion_to_rotation(q), cam.R, atol=1e-15)
    assert q[0] >= 0 and img[0][9] == "front.png" and img[0][8] == "1"
    np.testing.assert_allclose([float(x) for x in img[0][5:8]], cam.t)


def test_quaternions(np_rng):
    for _ in range(200):
        R, _ = cv2.Rodrigues(np_rng.normal(size=3) * 2)
        q = cal.rotation_to_quaternion(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(cal.quaternion_to_rotation(q), R, atol=2e-15)
    for R in (np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]), np.eye(3)):
        np.testing.assert_allclose(cal.quaternion_to_rotation(cal.rotation_to_quaternion(R)), R, atol=1e-15)


def test_dispatch(tmp_path, rig):
    for name in ("a.json", "b.yaml", "c.xml", "colmap"):
        cal.write_rig(tmp_path / name, rig)
        assert _max_err(rig, cal.read_rig(tmp_path / name)) < 1e-8
    with pytest.raises(InputError, match="'path'"):
        cal.read_rig(tmp_path / "nothing.txt")


def test_atomic_write_keeps_old_file(tmp_path, rig):
    p = tmp_path / "rig.json"
    cal.write_json(p, rig)
    before = p.read_text()
    with pytest.raises(InputError, match="unique names"):
        cal.write_json(p, [rig[0], rig[0]])
    skewed = replace(rig[0], K=rig[0].K + np.array([[0, 1.0, 0], [0, 0, 0], [0, 0, 0]]))
    with pytest.raises(InputError, match="skew"):
        cal.write_colmap(tmp_path / "colmap", [skewed])
    assert p.read_text() == before and sorted(f.name for f in tmp_path.iterdir()) == ["rig.json"]


def _write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_bad_opencv_files(tmp_path):
    with pytest.raises(InputError, match=r"missing\.yaml: no such file"):
        cal.read_opencv(tmp_path / "missing.yaml")
    p = _write(tmp_path / "garbage.yaml", "%YAML:1.0\n[[[ this is not : valid\n")
    with pytest.raises(InputError, match="garbage.yaml"):
        cal.read_opencv(p)
    p = _write(tmp_path / "nocams.yaml", "%YAML:1.0\n---\nfoo: 1\n")
    with pytest.raises(InputError, match="nocams.yaml: missing the 'cameras' sequence"):
        cal.read_opencv(p)
    p = _write(tmp_path / "badk.yaml", "%YAML:1.0\n---\ncameras:\n  - { image_width: 10, image_height: 10 }\n")
    with pytest.raises(InputError, match="badk.yaml: camera 0: 'camera_matrix'"):
        cal.read_opencv(p)


def test_bad_json_files(tmp_path, rig):
    bad = {
        "notjson.json": ("{cameras: ", "not valid JSON"),
        "empty.json": ('{"cameras": []}', "non-empty 'cameras'"),
        "missing.json": ('{"cameras": [{"K": [[1,0,0],[0,1,0],[0,0,1]]}]}', r"camera 0: missing \['R', 't', 'width', 'height'\]"),
        "shape.json": ('{"cameras": [{"K": [1, 2], "R": [[1,0,0],[0,1,0],[0,0,1]], "t": [0,0,0], "width": 4, "height": 4}]}',
                       r"'K' must have shape \(3, 3\)"),
        "notrot.json": ('{"cameras": [{"K": [[1,0,0],[0,1,0],[0,0,1]], "R": [[2,0,0],[0,1,0],[0,0,1]], "t": [0,0,0], '
                        '"width": 4, "height": 4}]}', "rotation"),
    }
    for name, (text, what) in bad.items():
        with pytest.raises(InputError, match=f"{name}.*{what}"):
            cal.read_json(_write(tmp_path / name, text))


def test_bad_colmap_files(tmp_path, rig):
    good = tmp_path / "good"
    cal.write_colmap(good, rig[:2])
    cams_txt = (good / "cameras.txt").read_text()
    imgs_txt = (good / "images.txt").read_text()
    with pytest.raises(InputError, match=r"cameras.txt: no such file"):
        cal.read_colmap(tmp_path / "none")
    cases = [
        (cams_txt.replace("PINHOLE", "FISHEYE_X"), imgs_txt, "cameras.txt: line .*model must be one of"),
        ("1 PINHOLE 10 10 1 2 3\n", imgs_txt, "cameras.txt: line 1: model PINHOLE needs 4 parameters, got 3"),
        ("1 PINHOLE ten 10 1 2 3 4\n", imgs_txt, "cameras.txt: line 1"),
        ("# nothing\n", imgs_txt, "cameras.txt: no cameras"),
        (cams_txt, "1 1 0 0 0 0 0 0 7 x.png\n\n", r"images.txt: line 1: CAMERA_ID 7 is not in cameras.txt"),
        (cams_txt, "1 2 0 0 0 0 0 0 1 x.png\n\n", "images.txt: line 1: QW QX QY QZ must be a unit quaternion"),
        (cams_txt, "1 1 0 0 0 0 0 1 x.png\n\n", "images.txt: line 1: expected"),
        (cams_txt, "# empty\n", "images.txt: no images"),
    ]
    for i, (c, m, what) in enumerate(cases):
        d = tmp_path / f"case{i}"
        _write(d / "cameras.txt", c)
        _write(d / "images.txt", m)
        with pytest.raises(InputError, match=what):
            cal.read_colmap(d)
    # a plain COLMAP model without vhr's comment lines reads with default timing
    d = tmp_path / "plain"
    _write(d / "cameras.txt", "\n".join(ln for ln in cams_txt.splitlines() if not ln.startswith("# vhr")) + "\n")
    _write(d / "images.txt", imgs_txt)
    plain = cal.read_colmap(d)
    assert plain[0].fps == 60.0 and np.array_equal(plain[0].K, cal.read_colmap(good)[0].K)
