"""``vhr view``: the live WebGL2 relighting page, in headless Chromium, against ``relight``.

The browser tests drive Debian's ``chromium`` with ``chromium-driver`` and Selenium
(installed by ``scripts/setup.sh``); WebGL2 is ANGLE on SwiftShader. They skip, with the
reason, where those are missing, except under CI (``CI`` set), where that fails. ``-s`` shows the measured numbers.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from vhr.cli import main
from vhr.render.viewer import browser as B

CANVAS_TOL = 0.02  # relative L1 of the canvas (8-bit sRGB, decoded) vs relight()


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


def _rel_l1(a, b) -> float:
    return float(np.abs(a - b).sum() / max(np.abs(b).sum(), 1e-12))


def _synthetic(dome, H, W, seed=0):
    """An in-memory OLAT set of smooth random images (C, H, W, 3) with a real dome."""
    from vhr.render.olat import OLATSet, camera_manifest
    from vhr.stage.presets import load_rig

    man = {"dome": dome.summary(), "cameras": [camera_manifest(load_rig("mvs-12", width=W)[2])]}
    rng = np.random.default_rng(seed)
    C = dome.n_conditions
    yy, xx = np.mgrid[0:H, 0:W] / max(H, W)
    f = rng.uniform(1, 6, (C, 1, 1, 3))
    ph = rng.uniform(0, 6.3, (C, 1, 1, 3))
    img = 0.5 + 0.5 * np.sin(f * xx[None, :, :, None] * 6 + ph) * np.cos(f * yy[None, :, :, None] * 4)
    img = img * dome.condition_power[:, None, None, None] * rng.uniform(0.2, 1.0, (C, 1, 1, 1))
    return dome, OLATSet(img[None].astype(np.float32), man)


@pytest.fixture(scope="module")
def olat_dir(tmp_path_factory):
    """A small rendered set: the digital human, 41 conditions, two cameras, 40 px, 4 spp."""
    out = tmp_path_factory.mktemp("view") / "olat"
    assert main(["olat", "render", "--subject", "default", "--res", "40", "--spp", "4", "--cameras", "2,4",
                 "--texture-res", "256", "--no-png", "--out", str(out), "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def driver():
    why = B.missing()
    if why and os.environ.get("CI"):  # the README's test command installs them: a miss in CI is a bug
        pytest.fail(f"no headless browser in CI: {why} (scripts/setup.sh installs chromium, chromium-driver, selenium)")
    if why:
        pytest.skip(f"no headless browser: {why}")
    with B.headless_chromium(timeout_s=90) as d:
        yield d


def _expected(vs, camera, weights, exposure, solo=None, muted=()):
    from vhr.render.relighting import relight

    w = np.array(weights, dtype=np.float64)
    if solo is not None:
        keep = np.zeros(len(w), bool)
        keep[solo] = True
        w[~keep] = 0
    w[list(muted)] = 0
    return np.clip(relight(vs.images[camera], w, vs.power) * exposure, 0.0, 1.0)


def _canvas_linear(d, panel=0):
    from vhr.io.images import srgb_decode

    return srgb_decode(B.read_canvas(d, panel) / 255.0)


def test_viewer_weights_are_env_weights_at_whole_columns(olat_dir):
    from vhr.render.envmap import downsample, env_weights, integral
    from vhr.render.viewer.data import hdri_tables, load_viewer_set, viewer_weights

    vs = load_viewer_set(olat_dir)
    dome = vs.dome()
    hdri = downsample("sunset", 128)  # the same computation as at 512 rows, 16x cheaper
    cond, contrib = hdri_tables(vs, hdri)
    for rot in (0.0, 90.0, -33.75):  # multiples of 360 / 256
        ref = env_weights(dome, hdri, rot)
        np.testing.assert_allclose(viewer_weights(cond, contrib, vs.n_conditions, rot), ref, rtol=1e-6,
                                   atol=1e-9 * ref.max())  # contrib is float32
    # between whole columns: the blend of the two neighbours, close to the exact projection
    w = viewer_weights(cond, contrib, vs.n_conditions, 37.3)
    assert _rel_l1(w, env_weights(dome, hdri, 37.3)) < 0.05  # 1.4 degree columns here, 0.35 at 1024
    # the built-in maps go to the page at their own 512 x 1024
    cond, contrib = hdri_tables(vs, "sunset")
    assert cond.shape == (512, 1024) and contrib.shape == (512, 1024, 3)
    assert cond.max() < vs.n_conditions
    np.testing.assert_allclose(contrib.sum((0, 1), dtype=np.float64), integral("sunset"), rtol=1e-5)


def test_page_relights_like_relight(olat_dir, driver, tmp_path):
    """HDRI + rotation, solo, mute, a second camera, the ground truth beside, a loaded map."""
    from vhr.io.images import write_exr
    from vhr.render.envmap import env_weights, load_hdri
    from vhr.render.relighting import relight
    from vhr.render.viewer.data import hdri_tables, load_viewer_set, viewer_weights, write_reference
    from vhr.render.viewer.server import make_server

    vs0 = load_viewer_set(olat_dir)
    gt = relight(vs0.images[1], env_weights(vs0.dome(), load_hdri("forest"), 45.0), vs0.power)
    write_reference(olat_dir, vs0.cameras[1], "forest", 45.0, gt, label="test reference")
    vs = load_viewer_set(olat_dir)
    assert len(vs.references) == 1
    errs = {}
    with B.serving(make_server(vs, port=0)) as url:
        B.open_viewer(driver, url)
        B.set_state(driver, hdri="courtyard", rotate=90.0, stops=0.0)
        w = B.page_weights(driver)
        ref_w = viewer_weights(*hdri_tables(vs, "courtyard"), vs.n_conditions, 90.0)  # = env_weights (above)
        np.testing.assert_allclose(w, ref_w, rtol=1e-6, atol=1e-9 * ref_w.max())
        e = B.page_exposure(driver)
        errs["courtyard 90"] = _rel_l1(_canvas_linear(driver), _expected(vs, 0, ref_w, e))

        B.set_state(driver, rotate=-127.3, stops=1.5)  # between columns, 1.5 stops brighter
        cond, contrib = hdri_tables(vs, "courtyard")
        w = viewer_weights(cond, contrib, vs.n_conditions, -127.3)
        np.testing.assert_allclose(B.page_weights(driver), w, rtol=1e-6, atol=1e-9 * w.max())
        e2 = B.page_exposure(driver)
        assert e2 == pytest.approx(e * 2 ** 1.5)
        errs["courtyard -127.3 +1.5 stops"] = _rel_l1(_canvas_linear(driver), _expected(vs, 0, w, e2))

        solo = _expected(vs, 0, w, 1.0, solo=7)  # exposed so that it reads: 99.5th percentile at 0.8
        B.set_state(driver, solo=7, stops=float(np.log2(0.8 / np.percentile(solo, 99.5) / e)))
        e3 = B.page_exposure(driver)
        errs["solo 7"] = _rel_l1(_canvas_linear(driver), _expected(vs, 0, w, e3, solo=7))
        B.set_state(driver, solo=-1, muted=[0, 5, 20], stops=0.0)
        errs["mute 0,5,20"] = _rel_l1(_canvas_linear(driver), _expected(vs, 0, w, e, muted=(0, 5, 20)))

        B.set_state(driver, muted=[], reference=0)  # camera 1, forest at 45 degrees, side by side
        e4 = B.page_exposure(driver)
        w = B.page_weights(driver)
        np.testing.assert_allclose(w, viewer_weights(*hdri_tables(vs, "forest"), vs.n_conditions, 45.0), rtol=1e-6)
        errs["reference: relit"] = _rel_l1(_canvas_linear(driver, 0), _expected(vs, 1, w, e4))
        errs["reference: ground truth panel"] = _rel_l1(_canvas_linear(driver, 1), np.clip(vs.references[0]["image"] * e4, 0, 1))

        # a map loaded from disk through the page's file input; a map that is not 2:1 is refused
        from selenium.webdriver.common.by import By

        bad = tmp_path / "square.exr"
        write_exr(bad, np.ones((32, 32, 3), np.float32))
        driver.find_element(By.ID, "hdri-file").send_keys(str(bad))
        deadline = time.time() + 30
        while "2:1" not in (msg := driver.find_element(By.ID, "status").text) and time.time() < deadline:
            time.sleep(0.1)
        assert "'hdri' must be a 2:1 lat-long map" in msg and "\n" not in msg
        rng = np.random.default_rng(3)
        mine = rng.uniform(0, 2, (64, 128, 3)).astype(np.float32)
        good = tmp_path / "mine.exr"
        write_exr(good, mine)
        driver.find_element(By.ID, "hdri-file").send_keys(str(good))
        deadline = time.time() + 30
        while "mine rotated" not in driver.find_element(By.ID, "status").text and time.time() < deadline:
            time.sleep(0.1)
        assert "mine rotated" in driver.find_element(By.ID, "status").text
        rot = float(driver.execute_script("return vhrViewer.rotate"))
        assert rot == 45.0  # a whole number of the 128-wide map's columns: exactly env_weights
        ref_w = env_weights(vs.dome(), mine, rot)
        np.testing.assert_allclose(B.page_weights(driver), ref_w, rtol=1e-5)
    print("\ncanvas vs relight (relative L1): " + ", ".join(f"{k} {v:.4%}" for k, v in errs.items()))
    for k, v in errs.items():
        assert v < CANVAS_TOL, (k, v)


def test_page_with_931_and_146_conditions(driver):
    from vhr.render.viewer.data import from_olat, hdri_tables, viewer_weights
    from vhr.render.viewer.server import make_server
    from vhr.stage.presets import load_stage

    for dome in (load_stage("ndt-931").regroup(931), load_stage("ndt-146")):
        dome, olat = _synthetic(dome, 12, 16, seed=1)
        vs = from_olat(olat)
        assert vs.n_conditions in (931, 146) and vs.n_conditions == dome.n_conditions
        with B.serving(make_server(vs, port=0, hdri="sunrise", rotate_deg=20.0)) as url:
            B.open_viewer(driver, url + "?weights=texture")  # the path for sets beyond the uniforms
            cond, contrib = hdri_tables(vs, "sunrise")
            w = viewer_weights(cond, contrib, vs.n_conditions, 20.0)
            np.testing.assert_allclose(B.page_weights(driver), w, rtol=1e-6, atol=1e-9 * w.max())
            err = _rel_l1(_canvas_linear(driver), _expected(vs, 0, w, B.page_exposure(driver)))
            print(f"\n{vs.n_conditions} conditions: canvas vs relight {err:.4%}")
            assert err < CANVAS_TOL


def test_frame_time_41x512x512(driver):
    """The frame time of a 41 x 512 x 512 relight in this browser (printed; -s shows it)."""
    from vhr.render.viewer.data import from_olat
    from vhr.render.viewer.server import make_server
    from vhr.stage.presets import load_stage

    dome, olat = _synthetic(load_stage("ndt-931"), 512, 512, seed=2)
    vs = from_olat(olat)
    assert vs.images.shape == (1, 41, 512, 512, 3)
    with B.serving(make_server(vs, port=0, hdri="courtyard", rotate_deg=0.0)) as url:
        t = time.perf_counter()
        B.open_viewer(driver, url)
        load_s = time.perf_counter() - t
        r = B.benchmark(driver, frames=5)
        e = B.page_exposure(driver)
        err = _rel_l1(_canvas_linear(driver), _expected(vs, 0, B.page_weights(driver), e))
    print(f"\nviewer 41x512x512: frame {r['median_ms']:.1f} ms median (min {r['min_ms']:.1f}, max {r['max_ms']:.1f}) "
          f"over {r['frames']} frames, weights of one rotation {r['weights_ms']:.1f} ms, page load {load_s:.1f} s, "
          f"canvas vs relight {err:.4%}, renderer {r['renderer']}")
    assert np.isfinite(r["median_ms"]) and r["median_ms"] > 0
    assert err < CANVAS_TOL


# -- the command, without a browser -------------------------------------------------------------

def test_bad_folders_are_one_line_errors(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["view", str(empty), "--no-browser", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "'OLAT_DIR' must be a folder written by 'vhr olat render'" in err and "\n" not in err
    assert main(["view", str(tmp_path / "nope"), "--no-browser", "--port", "0"]) == 2
    assert "'OLAT_DIR'" in capsys.readouterr().err
    (empty / "manifest.json").write_text(json.dumps({"dome": {"n_conditions": 2}, "cameras": [{"name": "cam00"}],
                                                     "files": ["cam00/olat_000.exr", "cam00/olat_001.exr"]}))
    assert main(["view", str(empty), "--no-browser", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "2 missing" in err and "\n" not in err


def test_port_in_use_and_bad_hdri(olat_dir, tmp_path, capsys):
    from vhr.io.images import write_exr

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        assert main(["view", str(olat_dir), "--no-browser", "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"'--port' must be a free port on 127.0.0.1, got {port} (in use)" in err and "\n" not in err
    bad = tmp_path / "tall.exr"
    write_exr(bad, np.ones((16, 16, 3), np.float32))
    assert main(["view", str(olat_dir), "--no-browser", "--port", "0", "--hdri", str(bad)]) == 2
    assert "'hdri' must be a 2:1 lat-long map" in capsys.readouterr().err
    assert main(["view", str(olat_dir), "--no-browser", "--port", "0", "--camera", "5"]) == 2
    assert "'--camera' must be in [0, 1]" in capsys.readouterr().err


def test_server_routes_and_upload_errors(olat_dir):
    from vhr.render.viewer.data import load_viewer_set
    from vhr.render.viewer.server import make_server

    vs = load_viewer_set(olat_dir)
    with B.serving(make_server(vs, port=0)) as url:
        meta = json.load(urllib.request.urlopen(url + "api/meta", timeout=10))
        assert meta["n_conditions"] == 41 and meta["cameras"] == vs.cameras and meta["start"]["hdri"] == "studio"
        assert {h["id"] for h in meta["hdris"]} >= {"studio", "courtyard"}
        raw = urllib.request.urlopen(url + "api/olat/1", timeout=10)
        tex = np.frombuffer(raw.read(), "<f2").reshape(41, 40, 40, 3).astype(np.float64)
        scale = float(raw.headers["X-Vhr-Scale"])
        np.testing.assert_allclose(tex * scale * vs.power[:, None, None, None], vs.images[1], rtol=2e-3, atol=1e-7)
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "viewer.js" in page
        for bad in ("api/olat/9", "api/hdri/nope", "nothing"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(url + bad, timeout=10)
            assert e.value.code == 404
        req = urllib.request.Request(url + "api/hdri?name=x.png", data=b"1234", method="POST")
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=10)
        assert e.value.code == 400 and "'hdri' must be an .exr or .hdr" in json.load(e.value)["error"]


def test_ctrl_c_stops_the_server(olat_dir):
    env = dict(os.environ, VHR_NO_PROGRESS="1", PYTHONUNBUFFERED="1")
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    # the server's own Ctrl-C, whatever the test run's: a run started in the background of a
    # non-interactive shell ignores SIGINT, and a child would inherit that and never stop
    p = subprocess.Popen([sys.executable, "-m", "vhr.cli", "view", str(olat_dir), "--port", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        url = None
        deadline = time.time() + 60
        while time.time() < deadline and url is None:
            line = p.stdout.readline()
            if not line:
                break
            if "serving http://" in line:
                url = line.split("serving ")[1].split()[0]
        assert url, p.stderr.read()
        assert json.load(urllib.request.urlopen(url + "api/meta", timeout=10))["n_conditions"] == 41
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
        assert p.returncode == 0, err
        assert "vhr view: stopped" in out and "Traceback" not in err
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def test_static_assets_are_package_data():
    import tomllib
    from pathlib import Path

    from vhr.render.viewer.server import STATIC

    for name in ("index.html", "viewer.js", "viewer.css"):
        assert (STATIC / name).is_file()
    cfg = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert "static/*" in cfg["tool"]["setuptools"]["package-data"]["vhr.render.viewer"]
