"""Camera crops (a region of interest at full sensor sampling): geometry, bad windows,
Mitsuba's film crop window against the same window of a full render, crop_to, and the
cropped captures of vhr.recon.captures / ``vhr recon capture --crop``."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.stage.camera import Camera
from vhr.stage.presets import load_rig


def _random_camera(rng, distorted: bool) -> Camera:
    R, _ = cv2.Rodrigues(rng.normal(size=3))
    W, H = int(rng.integers(64, 2048)), int(rng.integers(64, 2048))
    f = rng.uniform(0.5, 3.0) * W
    K = np.array([[f, 0.0, rng.uniform(0.3, 0.7) * W], [0.0, f, rng.uniform(0.3, 0.7) * H], [0.0, 0.0, 1.0]])
    dist = rng.normal(scale=[0.1, 0.05, 0.001, 0.001, 0.01]) if distorted else np.zeros(5)
    return Camera("rand", K=K, R=R, t=rng.normal(size=3), width=W, height=H, dist=dist)


def _random_window(rng, w: int, h: int) -> tuple[int, int, int, int]:
    cw, ch = int(rng.integers(1, w + 1)), int(rng.integers(1, h + 1))
    return int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1)), cw, ch


def _points_in_front(rng, cam: Camera, n: int) -> np.ndarray:
    px = np.c_[rng.uniform(0, cam.width, n), rng.uniform(0, cam.height, n)]
    Xc = np.c_[px, np.ones(n)] @ np.linalg.inv(cam.K).T * rng.uniform(0.5, 10.0, (n, 1))
    return (Xc - cam.t) @ cam.R


@pytest.mark.parametrize("distorted", [False, True])
def test_crop_projects_at_the_pixel_minus_the_offset(distorted):
    """project() of a crop = the full camera's pixel - (x0, y0); rays through a crop pixel
    are the full camera's rays through pixel + (x0, y0); crops compose; uncropped() and
    the sensor window give the full camera back."""
    rng = np.random.default_rng(11)
    for _ in range(40):
        cam = _random_camera(rng, distorted)
        x0, y0, w, h = _random_window(rng, cam.width, cam.height)
        c = cam.crop(x0, y0, w, h)
        assert (c.width, c.height, c.sensor, c.window) == (w, h, (cam.width, cam.height, x0, y0), (x0, y0, w, h))
        assert c.sensor_size == (cam.width, cam.height) and cam.window == (0, 0, cam.width, cam.height)
        np.testing.assert_allclose(c.K[:2, 2], cam.K[:2, 2] - [x0, y0], atol=1e-9)
        X = _points_in_front(rng, cam, 100)
        np.testing.assert_allclose(c.project(X), cam.project(X) - [x0, y0], atol=1e-8)
        px = rng.uniform(0, [w, h], (50, 2))
        xy = cam.world_to_camera(cam.rays(px + [x0, y0])[0] + cam.rays(px + [x0, y0])[1])
        inner = np.abs(xy[:, :2] / xy[:, 2:]).max(1) < 0.5  # inside distortion's invertible range
        o, d = c.rays(px[inner])
        o2, d2 = cam.rays(px[inner] + [x0, y0])
        np.testing.assert_allclose(o, o2, atol=1e-12)
        np.testing.assert_allclose(d, d2, atol=1e-9)
        # a crop of a crop is the window of the same full sensor
        a, b, ww, hh = _random_window(rng, w, h)
        cc = c.crop(a, b, ww, hh)
        assert cc.sensor == (cam.width, cam.height, x0 + a, y0 + b)
        one = cam.crop(x0 + a, y0 + b, ww, hh)
        np.testing.assert_allclose(cc.K, one.K, atol=1e-9)
        np.testing.assert_allclose(cc.project(X), cam.project(X) - [x0 + a, y0 + b], atol=1e-8)
        full = cc.uncropped()
        assert full.sensor is None and (full.width, full.height) == (cam.width, cam.height)
        np.testing.assert_allclose(full.K, cam.K, atol=1e-9)


@pytest.mark.parametrize("args,param", [
    ((-1, 0, 10, 10), "x0"), ((0, -3, 10, 10), "y0"), ((60, 0, 10, 10), "x0"), ((0, 35, 10, 10), "y0"),
    ((0, 0, 0, 10), "width"), ((0, 0, 10, -2), "height"), ((0, 0, 65, 10), "width"), ((0, 0, 10, 41), "height"),
    ((1.5, 0, 10, 10), "x0"), ((0, 2.0, 10, 10), "y0"), ((0, 0, "10", 10), "width"), ((0, 0, 10, True), "height"),
])
def test_crop_bad_windows(args, param):
    cam = Camera.look_at("c", eye=[0, 0, 2], target=[0, 0, 0], width=64, height=40, fov_deg=30)
    with pytest.raises(InputError, match=f"crop\\(\\): '{param}' must be") as e:
        cam.crop(*args)
    assert "\n" not in str(e.value)
    # an inconsistent sensor given directly
    with pytest.raises(InputError, match="'sensor' must be"):
        Camera("c", K=cam.K, R=cam.R, t=cam.t, width=64, height=40, sensor=(63, 40, 0, 0))
    with pytest.raises(InputError, match="'sensor' must be"):
        Camera("c", K=cam.K, R=cam.R, t=cam.t, width=64, height=40, sensor=(64, 40, 0.5, 0))


def test_crop_to_covers_the_points():
    rng = np.random.default_rng(5)
    cam = Camera.look_at("c", eye=[0.2, 0.1, 1.0], target=[0, 0, 0], width=640, height=480, fov_deg=40)
    P = rng.normal(scale=0.05, size=(500, 3))
    behind = cam.center + 0.5 * (cam.center - P[:20])  # behind the camera: ignored
    c = cam.crop_to(np.vstack([P, behind]), margin_px=10, multiple=16)
    px = cam.project(P)
    x0, y0, w, h = c.window
    assert w % 16 == 0 and h % 16 == 0
    assert x0 <= px[:, 0].min() - 10 + 0.5 and px[:, 0].max() + 10 - 0.5 <= x0 + w
    assert y0 <= px[:, 1].min() - 10 + 0.5 and px[:, 1].max() + 10 - 0.5 <= y0 + h
    assert w - 16 < np.ptp(px[:, 0]) + 22 and h - 16 < np.ptp(px[:, 1]) + 22  # tight up to the rounding
    assert np.all((c.project(P) >= -0.5) & (c.project(P) < [w - 0.5, h - 0.5]))
    # one fixed size, centred on the points' box
    s = cam.crop_to(P, margin_px=0, size=(100, 60))
    assert (s.width, s.height) == (100, 60)
    mid = (px.min(0) + px.max(0)) / 2 + 0.5
    np.testing.assert_allclose(np.array(s.window[:2]) + [50, 30], mid, atol=1.0)
    # clipped to the sensor: points beyond the left edge
    Q = np.vstack([P, cam.rays(np.array([[-200.0, 240.0]]))[1] * 1.0 + cam.center])
    e = cam.crop_to(Q, margin_px=4)
    assert e.window[0] == 0 and e.window[0] + e.width <= 640
    with pytest.raises(InputError, match="'points_world' must be some points in front"):
        cam.crop_to(behind)
    with pytest.raises(InputError, match="'points_world' must be points that project into"):
        cam.crop_to(cam.center + cam.rays(np.array([[-500.0, -500.0]]))[1])
    with pytest.raises(InputError, match="'multiple'"):
        cam.crop_to(P, multiple=0)
    with pytest.raises(InputError, match="'size'"):
        cam.crop_to(P, size=(641, 10))


def test_scaled_crop_and_mitsuba_dict():
    import vhr.backend

    vhr.backend.init()
    cam = load_rig("mvs-12", width=512)[3]
    c = cam.crop(100, 150, 200, 120)
    s = c.scaled(100)
    X = np.random.default_rng(2).uniform(-0.1, 0.1, (30, 3))
    assert s.sensor is None and (s.width, s.height) == (100, 60)
    np.testing.assert_allclose(s.project(X), (c.project(X) + 0.5) * 0.5 - 0.5, atol=1e-9)
    d, full = c.to_mitsuba(spp=4), cam.to_mitsuba(spp=4)
    assert d["film"] == dict(full["film"], crop_offset_x=100, crop_offset_y=150, crop_width=200, crop_height=120,
                             sample_border=True)
    for k in ("fov", "principal_point_offset_x", "principal_point_offset_y"):
        assert d[k] == pytest.approx(full[k], abs=1e-12)
    assert "crop_width" not in full["film"]


def test_calibration_keeps_the_cropped_geometry(tmp_path):
    """A cropped rig written and read back (JSON, OpenCV YAML, COLMAP) projects the same."""
    from vhr.stage.calibration import read_rig, write_rig

    cams = load_rig("mvs-12", width=256)[:3]
    cams = [cams[0].crop(10, 20, 100, 120), cams[1], cams[2].crop(5, 6, 50, 60).crop(1, 2, 30, 40)]
    X = np.random.default_rng(4).uniform(-0.1, 0.1, (20, 3))
    for name in ("rig.json", "rig.yaml", "colmap"):
        write_rig(tmp_path / name, cams)
        for a, b in zip(cams, read_rig(tmp_path / name)):
            assert (a.width, a.height) == (b.width, b.height)
            np.testing.assert_allclose(b.project(X), a.project(X), atol=1e-9)
            assert a.sensor == b.sensor


# -- Mitsuba: a crop renders the same pixels as that window of the full frame -----------------
def _env() -> np.ndarray:
    """A sky brighter at the top and on one side: shading varies across the sphere."""
    v, u = np.mgrid[0:16, 0:32] + 0.5
    lum = 0.2 + 1.5 * (v < 6) + 0.8 * (u < 10)
    return np.repeat(lum[..., None], 3, axis=2).astype(np.float32)


def test_crop_render_equals_the_window_of_the_full_render():
    import vhr.render as R
    from vhr.render.subjects import sphere_parts

    parts = sphere_parts(0.1)
    base = Camera.look_at("c", eye=[0.15, 0.1, 0.55], target=[0, 0, 0], width=256, height=256, fov_deg=40)
    K = base.K.copy()
    K[0, 2], K[1, 2] = 141.3, 117.8  # an off-centre principal point
    cam = Camera("c", K=K, R=base.R, t=base.t, width=256, height=256)
    x0, y0, w, h = 150, 90, 64, 48  # over the sphere's silhouette and the small ball
    crop = cam.crop(x0, y0, w, h)
    spp = 64
    full_a = R.render_envmap(parts, cam, _env(), spp=spp, seed=1)[..., 0]
    full_b = R.render_envmap(parts, cam, _env(), spp=spp, seed=2)[..., 0]
    img = R.render_envmap(parts, crop, _env(), spp=spp, seed=1)[..., 0]
    assert img.shape == (h, w)
    win = full_a[y0:y0 + h, x0:x0 + w]
    assert win.std() > 0.05 and (win == 0).mean() > 0.05  # the window holds a silhouette
    # as close to the window as a second seed of the full frame is (not exact: Mitsuba
    # seeds its sampler per sample index, and the crop's indices differ)
    noise = np.abs(full_b - full_a)[y0:y0 + h, x0:x0 + w].mean()
    err = np.abs(img - win).mean()
    # coverage (box filter, nearly noise-free) pins the geometry: a one-pixel shift shows
    a_full, _ = R.render_alpha_normals(parts, cam, spp=64)
    a_crop, _ = R.render_alpha_normals(parts, crop, spp=64)
    a_win = a_full[y0:y0 + h, x0:x0 + w]
    a_err = np.abs(a_crop - a_win).mean()
    a_off = np.abs(a_crop - a_full[y0:y0 + h, x0 + 1:x0 + 1 + w]).mean()
    v, u = np.mgrid[:h, :w]
    cent = [np.array([(a * u).sum(), (a * v).sum()]) / a.sum() for a in (a_crop, a_win)]
    print(f"shaded: crop vs window |diff| {err:.2e}, seed to seed {noise:.2e}; coverage: {a_err:.2e}, "
          f"one px off {a_off:.2e}, centroid shift {np.abs(cent[0] - cent[1]).max():.3f} px")
    assert err < 1.25 * noise
    assert a_err < 0.01 and a_off > 5 * a_err
    np.testing.assert_allclose(cent[0], cent[1], atol=0.02)
    # a world point lands at its full-frame pixel minus the offset
    X = np.array([[0.0, 0.0, 0.1], [0.11, 0.05, 0.06]])
    np.testing.assert_allclose(crop.project(X), cam.project(X) - [x0, y0], atol=1e-9)


# -- captures ---------------------------------------------------------------------------------
def test_write_captures_window(tmp_path):
    from vhr.recon.captures import read_captures, write_captures
    from vhr.render.subjects import sphere_parts

    parts = sphere_parts(0.1)
    full = load_rig("mvs-12", width=128)
    lm = np.random.default_rng(0).uniform(0, 128, (2, 68, 2))
    caps = write_captures(tmp_path / "win", parts, width=128, views=(2, 3), spp=4, light="uniform",
                          calibration="calibration.json", crop=(30, 20, 64, 80), landmarks2d=lm, show_progress=False)
    back = read_captures(tmp_path / "win")
    assert [im.shape for im in back.images] == [(80, 64)] * 2
    for c, f in zip(back.cameras, (full[2], full[3])):
        np.testing.assert_allclose(c.K[:2, 2], f.K[:2, 2] - [30, 20], atol=1e-9)
    np.testing.assert_allclose(back.landmarks2d, lm - [30, 20])
    assert caps.cameras[0].sensor == (128, 128, 30, 20)
    man = json.loads((tmp_path / "win" / "capture.json").read_text())
    assert man["crop"] == {"mode": "window", "sensor": [128, 128],
                           "windows": {full[2].name: [30, 20, 64, 80], full[3].name: [30, 20, 64, 80]}}
    assert back.images[0].max() > 0  # the sphere is in the window
    with pytest.raises(InputError, match="'x0' must be"):
        write_captures(tmp_path / "bad", parts, width=128, views=(0, 1), crop=(100, 0, 64, 64), show_progress=False)
    with pytest.raises(InputError, match="'crop' must be"):
        write_captures(tmp_path / "bad", parts, width=128, views=(0, 1), crop="nose", show_progress=False)
    assert not (tmp_path / "bad").exists()
    # a scan that is not in vhr's frame has no face to crop to
    far = [type(p)(p.name, p.vertices + [1.0, 0.0, 0.0], p.faces, material=p.material) for p in parts]
    with pytest.raises(InputError, match="'subject' must be a scan in vhr's frame"):
        write_captures(tmp_path / "bad", far, width=128, views=(0, 1), crop="face", show_progress=False)


def test_face_points_and_crop_rig():
    """The face box of the (moved) template: posed positions, one window size for the rig,
    every face point inside every camera's window."""
    from types import SimpleNamespace

    from vhr.render.crop import crop_rig, face_points
    from vhr.subject.landmarks import landmark_ids
    from vhr.subject.template import load_template

    t = load_template()
    R, _ = cv2.Rodrigues(np.array([0.0, 0.2, 0.0]))
    shift = np.array([0.01, -0.02, 0.005])
    P0 = face_points(SimpleNamespace(vertices=t.vertices, landmark_ids=landmark_ids()))
    P = face_points(SimpleNamespace(vertices=t.vertices @ R.T + shift, landmark_ids=landmark_ids()))
    np.testing.assert_allclose(P, P0 @ R.T + shift, atol=1e-12)
    mm = P0 * 1000.0
    assert len(P0) > 1000 and np.abs(mm[:, 0]).max() < 78.5 and mm[:, 2].min() > -78  # jaw landmarks at 78
    assert mm[:, 1].min() < -105 and mm[:, 1].max() > 80 and mm[:, 2].max() > 40  # chin, forehead, nose
    rig = load_rig("mvs-12", width=1024)
    cams = crop_rig(rig, "face", P)
    assert len({(c.width, c.height) for c in cams}) == 1 and cams[0].width % 8 == 0
    for c, f in zip(cams, rig):
        px = c.project(P)
        assert np.all((px > 0) & (px < [c.width - 1, c.height - 1]))
        np.testing.assert_allclose(px, f.project(P) - c.window[:2], atol=1e-9)
    frac = cams[0].width * cams[0].height / 1024**2
    print(f"face window {cams[0].width}x{cams[0].height} of 1024x1024 ({frac:.0%} of the pixels)")
    assert 0.1 < frac < 0.5
    with pytest.raises(InputError, match="'crop' must be"):
        crop_rig(rig, (0, 0, 10), P)


def test_write_captures_face(tmp_path):
    from vhr.recon.captures import read_captures, write_captures
    from vhr.subject import make

    subj = make(3, "smile", texture_res=256)
    write_captures(tmp_path / "face", subj, width=256, views=(0, 4), spp=2, light="uniform", crop="face",
                   show_progress=False)
    back = read_captures(tmp_path / "face")
    c = back.cameras[0]
    assert back.images[0].shape == (c.height, c.width) and c.width * c.height < 0.5 * 256**2
    man = json.loads((tmp_path / "face" / "capture.json").read_text())
    assert man["crop"]["mode"] == "face" and man["width"] == 256
    for c, im in zip(back.cameras, back.images):
        print(f"{c.name}: window {man['crop']['windows'][c.name]}, {np.mean(im > 0):.0%} of the pixels lit")
        assert np.mean(im > 0) > 0.6  # mostly face
        px = c.project(subj.landmarks)  # the landmarks are inside the window
        assert np.all((px > 0) & (px < [c.width - 1, c.height - 1]))


def test_cli_crop_flag(tmp_path, capsys):
    from vhr.cli import main

    with pytest.raises(SystemExit) as e:  # argparse's type check
        main(["recon", "capture", "--out", str(tmp_path / "o"), "--crop", "1,2,3", "-q"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--crop must be 'face' or x0,y0,w,h" in err[0]
    rc = main(["recon", "capture", "--out", str(tmp_path / "o"), "--width", "64", "--views", "0,1",
               "--crop", "0,0,65,10", "-q"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'width' must be in [1, 64]" in err[0]
