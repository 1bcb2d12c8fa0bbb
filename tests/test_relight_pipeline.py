"""Chapter 5 data and evaluation side: simulated capture, baselines, inference, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("cv2")

from vhr.errors import InputError  # noqa: E402
from vhr.relight import baselines as bl  # noqa: E402
from vhr.relight.capture import DataConfig, build_dataset  # noqa: E402
from vhr.relight.dataset import RelightDataset, check_olat, load_dataset, load_heldout  # noqa: E402
from vhr.relight.masks import grabcut_mask, mask_iou  # noqa: E402

TINY = DataConfig(size=32, exemplars=2, frames=2, spp=2, video_spp=2, texture_res=64, probe_res=32, probe_spp=4)


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    torch.set_num_threads(1)
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("relight-data")
    return build_dataset(TINY, root, show_progress=False)


# -- the simulated capture ---------------------------------------------------------------------
def test_dataset_shapes_and_dtypes(tiny):
    ds = load_dataset(tiny)
    e, t, c, s = 2, 2, 41, 32
    assert ds.exemplar_olat.shape == (e, c, s, s, 3) and ds.exemplar_olat.dtype == np.float32
    assert ds.exemplar_encoded.shape == (e, s, s, 3) and ds.exemplar_encoded.dtype == np.float32
    assert ds.video_encoded.shape == (t, s, s, 3)
    assert 0.0 <= ds.video_encoded.min() and ds.video_encoded.max() <= 1.0
    # 8-bit camcorder codes
    assert np.allclose(ds.video_encoded * 255, np.round(ds.video_encoded * 255), atol=1e-3)
    for a in (ds.exemplar_alpha, ds.exemplar_grabcut, ds.video_alpha, ds.video_grabcut):
        assert a.dtype == np.float32 and a.min() >= 0 and a.max() <= 1
    assert ds.video_normals.shape == (t, s, s, 3)
    n = np.linalg.norm(ds.video_normals, axis=-1)
    assert np.allclose(n[ds.video_alpha > 0.99], 1.0, atol=1e-4)
    assert ds.interview_weights.shape == (c, 3) and (ds.interview_weights >= 0).all()
    assert ds.probe_latlong.shape[1] == 2 * ds.probe_latlong.shape[0]
    assert np.isfinite(ds.exemplar_olat).all() and ds.exemplar_olat.max() > 0
    # the held-out OLATs of the video frames are not part of what the method loads
    assert not any("heldout" in k for k in vars(ds))
    gt = load_heldout(tiny)
    assert gt.shape == (t, c, s, s, 3) and gt.dtype == np.float32
    man = ds.manifest
    assert man["hidden"]["g1"] == TINY.g1 and man["n_conditions"] == c
    assert len(man["video_poses"]) == t and len(man["exemplar_poses"]) == e


def test_dataset_is_cached(tiny):
    import time

    t0 = time.perf_counter()
    again = build_dataset(TINY, tiny.parent, show_progress=False)
    assert again == tiny and time.perf_counter() - t0 < 2.0


def test_grabcut_iou_reported(tiny):
    iou = load_dataset(tiny).manifest["grabcut_iou"]
    assert len(iou["exemplars"]) == 2 and len(iou["video"]) == 2
    assert 0.5 < iou["mean"] <= 1.0


def test_grabcut_on_a_disk():
    h = w = 48
    yy, xx = np.mgrid[:h, :w]
    disk = (yy - 24) ** 2 + (xx - 22) ** 2 < 14 ** 2
    img = np.zeros((h, w, 3))
    img[disk] = (0.8, 0.55, 0.4)
    img += np.random.default_rng(0).normal(0, 0.02, img.shape)
    m = grabcut_mask(np.clip(img, 0, 1))
    assert m.dtype == bool and mask_iou(m, disk) > 0.9
    assert mask_iou(disk, disk) == 1.0 and mask_iou(np.zeros((2, 2)), np.zeros((2, 2))) == 1.0


def test_grabcut_on_a_shrunk_frame():
    """max_size: GrabCut on the frame shrunk to that size, its mask scaled back to the frame."""
    h, w = 192, 160
    yy, xx = np.mgrid[:h, :w]
    disk = (yy - 100) ** 2 + (xx - 76) ** 2 < 60 ** 2
    img = np.zeros((h, w, 3))
    img[disk] = (0.8, 0.55, 0.4)
    img = np.clip(img + np.random.default_rng(1).normal(0, 0.02, img.shape), 0, 1)
    m = grabcut_mask(img, max_size=96)                       # half size: the edge one pixel coarser
    assert m.shape == (h, w) and m.dtype == bool and mask_iou(m, disk) > 0.95
    assert np.array_equal(grabcut_mask(img[:40, :40], max_size=48), grabcut_mask(img[:40, :40]))  # small: as is
    with pytest.raises(InputError, match="max_size"):
        grabcut_mask(img, max_size=8)


def test_calibration_runs(tiny):
    from vhr.relight.calibration import fit_calibration, linearize_frames

    ds = load_dataset(tiny)
    cal = fit_calibration(ds, "dual")
    assert np.isfinite([cal.g1, cal.g2, cal.scale]).all() and cal.scale > 0
    lin = linearize_frames(ds.video_encoded, cal)
    assert lin.shape == ds.video_encoded.shape and lin.dtype == np.float32
    single = fit_calibration(ds, "single")
    assert single.g1 == single.g2 == 2.2


# -- baselines -----------------------------------------------------------------------------------
def _band_limited(d, coef):
    """A positive radiance field of order <= 2 in the direction (..., 3)."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return coef[0] + coef[1] * y + coef[2] * x * z + coef[3] * (3 * y * y - 1) + coef[4] * x


def test_sh_baseline_exact_on_lambertian():
    from vhr.render.envmap import latlong_directions

    h = 256
    d, sa = latlong_directions(h)
    src_map = np.stack([_band_limited(d, c) for c in ([1.0, 0.5, 0.3, 0.1, 0.0], [1.2, 0.4, 0.2, 0.1, 0.1],
                                                      [0.9, 0.6, 0.3, 0.05, -0.1])], -1)
    dst_map = np.stack([_band_limited(d, c) for c in ([2.0, -0.3, 0.1, 0.2, 0.5], [1.5, 0.2, 0.0, 0.1, -0.4],
                                                      [1.0, 0.0, 0.4, -0.1, 0.2])], -1)
    assert src_map.min() > 0 and dst_map.min() > 0
    rng = np.random.default_rng(3)
    n = rng.normal(size=(6, 5, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    albedo = rng.uniform(0.2, 0.9, size=(6, 5, 3))

    def irradiance(env, nrm):   # brute force: integral of L(w) max(0, n.w) dw
        cos = np.clip(np.einsum("hwk,pk->phw", d, nrm.reshape(-1, 3)), 0, None)
        return np.einsum("phw,hwc->pc", cos * sa, env).reshape(*nrm.shape[:-1], 3)

    frame = albedo / np.pi * irradiance(src_map, n)
    truth = albedo / np.pi * irradiance(dst_map, n)
    out = bl.sh_relight(frame, n, bl.sh_project_latlong(src_map), bl.sh_project_latlong(dst_map))
    assert np.allclose(out, truth, rtol=2e-3, atol=1e-6)
    # the SH irradiance itself matches the brute-force integral
    e = bl.sh_irradiance(bl.sh_project_latlong(src_map), n)
    assert np.allclose(e, irradiance(src_map, n), rtol=2e-3)


def test_sh_baseline_with_the_matched_lighting_on_lambertian():
    """The SH baseline relit with the SH projection of the stage's 41-condition version of an
    HDRI (as the ground truth is relit, eq. 5.3: each condition its LEDs) matches that ground
    truth on a Lambertian surface up to the order-2 truncation, and closer than with the
    HDRI's own SH."""
    from vhr.render.envmap import downsample, env_weights
    from vhr.stage.presets import load_stage

    dome = load_stage("ndt-931")
    power = np.asarray(dome.condition_power, np.float64).reshape(-1)
    act = dome.active_leds
    led_d, led_c = np.asarray(dome.led_directions)[act], np.asarray(dome.condition_of_led)[act]
    rng = np.random.default_rng(0)
    n = rng.normal(size=(40, 40, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    albedo = rng.uniform(0.2, 0.9, size=(40, 40, 3))
    src = bl.sh_project_lights(np.array([[0.2, 0.9, 0.3], [0.0, -1.0, 0.0]]), np.array([[1.0, 0.9, 0.8], [0.5] * 3]))
    src[0] += 1.0 / 0.282095                      # ambient: the interview irradiance stays positive
    frame = albedo / np.pi * bl.sh_irradiance(src, n)
    # each condition's unit-power irradiance: the mean over its LEDs of max(0, n . d)
    cos = np.clip(np.einsum("hwk,lk->lhw", n, led_d), 0, None)
    unit = np.stack([cos[led_c == c].mean(0) for c in range(dome.n_conditions)])
    cond_sh = bl.condition_sh(dome)

    def psnr(a, g):
        return 10 * np.log10(g.max() ** 2 / np.mean((a - g) ** 2))

    for h in ("courtyard", "forest", "sunset"):
        w = env_weights(dome, downsample(h, 256)) / power[:, None]
        b = 1.0 / w.max()
        w = w * b                                  # as scoring.hdri_weights: normalized by the powers, scaled
        truth = albedo / np.pi * np.einsum("ck,chw->hwk", w * power[:, None], unit)   # the 41 OLATs relit
        matched = bl.sh_relight(frame, n, src, bl.sh_project_conditions(cond_sh, w, power))
        own = bl.sh_relight(frame, n, src, b * bl.sh_project_latlong(downsample(h, 64)))
        assert psnr(matched, truth) > 38, h
        assert psnr(matched, truth) > psnr(own, truth) + 1.0, h
    # (C, 3) directions: each condition one point light
    dirs = np.asarray(dome.condition_directions)
    np.testing.assert_allclose(bl.sh_project_conditions(dirs, w[:, 0], power),
                               bl.sh_project_lights(dirs, w[:, :1] * power[:, None] * np.ones((1, 3))))
    np.testing.assert_allclose(bl.sh_project_conditions(bl.sh_basis(dirs), w, power),
                               bl.sh_project_conditions(dirs, w, power), rtol=1e-12)
    with pytest.raises(InputError, match="weights"):
        bl.sh_project_conditions(cond_sh, w[:5], power)


def test_sh_olat_matches_point_light_projection():
    n = np.zeros((2, 2, 3))
    n[..., 2] = 1.0
    frame = np.full((2, 2, 3), 0.5)
    src = bl.sh_project_lights(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 1.0, 1.0]]))
    olat = bl.sh_olat(frame, n, src, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), np.ones((2, 3)))
    assert olat.shape == (2, 2, 2, 3)
    assert np.allclose(olat[0], frame, rtol=1e-6)       # the same light as the source
    assert olat[1].max() <= olat[0].max() * 0.2          # the light from behind: little (SH ringing)


def test_nearest_exemplar_and_warp():
    rng = np.random.default_rng(0)
    ex = rng.uniform(0.0, 1.0, size=(3, 32, 32, 3)).astype(np.float32)
    masks = np.ones((3, 32, 32))
    k, dist = bl.nearest_exemplar(ex[2], masks[2], ex, masks)
    assert k == 2 and dist.shape == (3,) and dist[2] < 1e-9
    olat = rng.uniform(size=(41, 32, 32, 3)).astype(np.float32)
    assert np.allclose(bl.warp_olat(olat, np.zeros((32, 32, 2), np.float32)), olat, atol=1e-6)
    shift = np.zeros((32, 32, 2), np.float32)
    shift[..., 0] = 1.0
    assert np.allclose(bl.warp_olat(olat, shift)[:, :, :-1], olat[:, :, 1:], atol=1e-5)
    out, kk = bl.nearest_olat(ex[1], masks[1], ex, masks, np.stack([olat] * 3))
    assert out.shape == olat.shape and kk == 1


# -- bad input -------------------------------------------------------------------------------------
def test_olat_set_with_the_wrong_count():
    with pytest.raises(InputError, match="41 conditions"):
        check_olat(np.zeros((40, 8, 8, 3)))
    with pytest.raises(InputError, match="exemplar_olat"):
        z = np.zeros
        RelightDataset(z((1, 40, 8, 8, 3)), z((1, 8, 8, 3)), z((1, 8, 8)), z((1, 8, 8)), z((1, 8, 8, 3)),
                       z((1, 8, 8, 3)), z((1, 8, 8)), z((1, 8, 8)), z((1, 8, 8, 3)), z((40, 3)), z((40, 3)),
                       z((4, 8, 3)), z((40,)), z((40, 3)), manifest={"n_conditions": 41})


def test_missing_manifest(tmp_path):
    with pytest.raises(InputError, match="manifest.json"):
        load_dataset(tmp_path)
    with pytest.raises(InputError, match="manifest.json"):
        load_heldout(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"kind": "something else"}))
    with pytest.raises(InputError, match="vhr.relight.dataset"):
        load_dataset(tmp_path)


def _tiny_model_dir(tmp_path, depth=3, size=(32, 32)):
    from vhr.relight.calibration import Calibration
    from vhr.relight.unet import UNet, UNetConfig, save_unet

    torch.manual_seed(0)
    model = UNet(UNetConfig(depth=depth, base_width=4, max_width=8))
    d = tmp_path / f"model-d{depth}"
    save_unet(model, d / "final.pt")
    cal = Calibration(2.4, 1.9, 1.0, "dual", 0.0, tuple(tuple(r) for r in np.full((41, 3), 0.02)))
    (d / "calibration.json").write_text(json.dumps({**cal.to_dict(), "stage": "ndt-931", "size": list(size)}))
    return d


def test_checkpoint_of_another_architecture(tmp_path):
    from vhr.relight.infer import load_relighter
    from vhr.relight.unet import UNetConfig

    d = _tiny_model_dir(tmp_path, depth=3)
    rl = load_relighter(d, expect=UNetConfig(depth=3, base_width=4, max_width=8))
    assert rl.model.config.depth == 3 and rl.size == (32, 32)
    with pytest.raises(InputError, match="architecture"):
        load_relighter(d / "final.pt", expect=UNetConfig(depth=4, base_width=4, max_width=8))
    (d / "calibration.json").unlink()
    with pytest.raises(InputError, match="calibration.json"):
        load_relighter(d)
    with pytest.raises(InputError, match="checkpoint"):
        load_relighter(tmp_path / "nothing.pt")


def test_frames_of_the_wrong_size(tmp_path):
    from vhr.io.images import write_png
    from vhr.relight.infer import load_relighter, relight_video

    rl = load_relighter(_tiny_model_dir(tmp_path))
    with pytest.raises(InputError, match="size"):
        rl.predict(np.zeros((1, 48, 48, 3), np.float32), np.ones((1, 48, 48)))
    frames = tmp_path / "frames"
    write_png(frames / "f0000.png", np.full((48, 48, 3), 0.3, np.float32))
    with pytest.raises(InputError, match="size"):
        relight_video(rl, frames, "courtyard", tmp_path / "out", show_progress=False)
    with pytest.raises(InputError, match="frames"):
        relight_video(rl, tmp_path / "no-such-dir", "courtyard", tmp_path / "out", show_progress=False)


def test_video_cli_end_to_end(tmp_path):
    from vhr.cli import main
    from vhr.io.images import read_exr, write_png

    d = _tiny_model_dir(tmp_path)
    frames = tmp_path / "frames"
    yy, xx = np.mgrid[:32, :32]
    for t in range(3):
        img = np.zeros((32, 32, 3), np.float32)
        img[(yy - 16) ** 2 + (xx - 15 - t) ** 2 < 100] = 0.6
        write_png(frames / f"f{t:04d}.png", img, linear=False)
    out = tmp_path / "relit"
    rc = main(["relight", "video", "--model", str(d / "final.pt"), "--frames", str(frames), "--hdri", "courtyard",
               "--out", str(out), "--rotate-per-frame", "30", "--batch", "2", "-q"])
    assert rc == 0
    imgs = [read_exr(out / f"relit_{t:04d}.exr") for t in range(3)]
    assert all(i.shape == (32, 32, 3) and np.isfinite(i).all() for i in imgs)
    assert (out / "relit_0002.png").is_file()
    # wrong-size frames through the CLI: one line, exit code 2
    write_png(frames / "f0003.png", np.zeros((16, 16, 3), np.float32))
    assert main(["relight", "video", "--model", str(d), "--frames", str(frames), "--out", str(out), "-q"]) == 2


def test_fast_metrics_match_the_reference():
    """The evaluation's float32 SSIM and capped PSNR against the float64 masked_* of the same home."""
    from vhr.relight.metrics import masked_psnr, masked_ssim, psnr_images, ssim_images

    rng = np.random.default_rng(0)
    g = rng.uniform(size=(2, 24, 20, 3)).astype(np.float32)
    p = np.clip(g + rng.normal(0, 0.1, g.shape), 0, 1).astype(np.float32)
    m = np.zeros((2, 24, 20))
    m[:, 4:20, 3:17] = 1

    def t(x):
        return torch.as_tensor(np.transpose(x, (0, 3, 1, 2))).double()

    assert np.allclose(ssim_images(p, g, m), masked_ssim(t(p), t(g), torch.as_tensor(m)), atol=1e-5)
    assert np.allclose(psnr_images(p, g, m), masked_psnr(t(p), t(g), torch.as_tensor(m)), atol=1e-4)


def test_cli_leaves_registered():
    from vhr.cli import build_parser

    p = build_parser()
    a = p.parse_args(["relight", "evaluate", "--fast"])
    assert a.fast and callable(a.func)
    a = p.parse_args(["relight", "train", "--data", "d", "--out", "o"])
    assert a.variant == "full"
    a = p.parse_args(["relight", "olat", "--olat", "x", "--out", "y"])   # the render group's leaf is kept
    assert callable(a.func)


def test_shift_flag_reaches_the_config_and_the_section():
    from vhr.cli import build_parser
    from vhr.commands.relight import _eval_config, _overrides
    from vhr.relight.config import default_config, fast_config

    p = build_parser()
    a = p.parse_args(["relight", "evaluate"])
    assert _eval_config(a).shift_px == default_config().shift_px == 24 and "shift-px" not in _overrides(a)
    a = p.parse_args(["relight", "evaluate", "--fast", "--shift-px", "0"])
    assert _eval_config(a).shift_px == fast_config().shift_px == 0 and _overrides(a)["shift-px"] == 0
    a = p.parse_args(["relight", "train", "--data", "d", "--out", "o", "--shift-px", "8"])
    assert _eval_config(a).shift_px == 8


def test_train_and_predict_tiny(tiny, tmp_path):
    from dataclasses import replace

    from vhr.relight.calibration import fit_calibration
    from vhr.relight.config import fast_config
    from vhr.relight.infer import load_relighter, predict_olat
    from vhr.relight.variants import train_variant

    ds = load_dataset(tiny)
    cal = fit_calibration(ds)
    cfg = replace(fast_config(), data=TINY, split=None, depth=3, base_width=4, max_width=8, epochs=2,
                  supervised_epochs=1, video_epochs=1)
    model, ckdir = train_variant(ds, cal, cfg, "full", show_progress=False, checkpoint_dir=tmp_path / "m")
    assert (ckdir / "final.pt").is_file() and (ckdir / "calibration.json").is_file()
    pred = predict_olat(model, ds.video_encoded, ds.video_grabcut, batch=2)
    assert pred.shape == (2, 41, 32, 32, 3) and np.isfinite(pred).all() and (pred >= 0).all()
    rl = load_relighter(ckdir)
    assert rl.size == (32, 32) and abs(rl.calibration.g1 - cal.g1) < 1e-12


def test_interview_image_noise_is_independent_of_the_olats():
    """The interview-lit image comes from a second OLAT render (other seeds): its render
    noise differs from the returned OLAT set's, its expectation is the same."""
    from vhr.relight.capture import _render_pose
    from vhr.render.subjects import resolve_subject
    from vhr.stage.patterns import interview
    from vhr.stage.presets import load_rig, load_stage

    dome = load_stage("ndt-931")
    cam = load_rig("mvs-12", width=24)[0]
    parts = resolve_subject("sphere")[0]
    w = interview(dome).condition_weights(dome)
    st, inter, _, _ = _render_pose(parts, dome, cam, w, 2, 5, independent=True)
    st2, inter2, _, _ = _render_pose(parts, dome, cam, w, 2, 5, independent=False)
    relit = np.einsum("ck,chwk->hwk", w, st)
    assert np.allclose(st, st2) and np.allclose(inter2, relit, rtol=1e-5, atol=1e-7)
    fg = relit.mean(-1) > 0.05 * relit.max()
    assert fg.sum() > 20
    diff = np.abs(inter - relit)[fg].mean() / relit[fg].mean()
    assert 1e-3 < diff < 0.5                      # other noise, same picture
    assert abs(inter[fg].mean() / relit[fg].mean() - 1) < 0.1


def test_evaluate_cli_ends_with_the_key_line(tmp_path):
    """``vhr relight evaluate`` writes results.json and its docs/results.md section, and its
    key line is the last line on stdout and stderr together (the evaluation itself is
    replaced by a canned result)."""
    import os
    import subprocess
    import sys
    from dataclasses import asdict

    from vhr.relight.config import fast_config
    from vhr.relight.evaluate import METHODS, beats
    from vhr.relight.scoring import summarize

    cfg = asdict(fast_config())

    def split(v, n):
        return {k: summarize([v] * n) for k in ("olat_psnr", "olat_ssim", "relit_psnr", "relit_ssim", "feat")} | {
            "relit_psnr_by_hdri": {h: summarize([v] * n) for h in cfg["hdris"]}}
    rows = {m: {sp: split(21.0 + i, 1 if "+" in m or m.startswith("sh") else 3)
                for sp in ("transductive", "inductive", "pooled")} for i, m in enumerate(METHODS)}
    res = {"rows": rows, "beats": beats(rows), "times": {"total": 1.0}, "config": cfg, "dataset": str(tmp_path),
           "seeds": [0, 1, 2], "frames": {"transductive": [0], "choose": [1], "inductive": [2]},
           "choice": {"full": {"lr": 1e-3, "lr_scores": {"0.001": 20.0}, "epochs": {"0": 6}, "scores": {}}}}
    (tmp_path / "res.json").write_text(json.dumps(res))
    script = (
        "import json, sys\n"
        "import vhr.relight.evaluate as ev\n"
        f"res = json.load(open({str(tmp_path / 'res.json')!r}))\n"
        "ev.evaluate = lambda cfg, root=None, show_progress=True: res\n"
        "from vhr.cli import main\n"
        f"sys.exit(main(['relight', 'evaluate', '--fast', '--epochs', '3', '--out', {str(tmp_path / 'out')!r}]))\n")
    env = {**os.environ, "VHR_RESULTS_MD": str(tmp_path / "results.md")}
    p = subprocess.run([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                       env=env, timeout=300)
    assert p.returncode == 0, p.stdout
    line = "psnr_olat=21.00 psnr_relit=21.00 psnr_sh=25.00 psnr_nearest=24.00"
    assert p.stdout.strip().splitlines()[-1] == line
    rec = json.loads((tmp_path / "out" / "results.json").read_text())
    assert rec["name"] == "relight-fast-epochs3" and rec["key_line"] == line
    assert rec["command"] == "vhr relight evaluate --fast --epochs 3" and len(rec["table"]) == len(METHODS)
    assert "<!-- vhr-results:relight-fast-epochs3 begin -->" in (tmp_path / "results.md").read_text()


def test_report_html_page(tmp_path):
    """report.html: the key line and table first, relit frames with error maps, the choose
    frames' training curves with the baselines, the settings last; figures are PNGs."""
    from vhr.relight.report_html import write_report_html

    rng = np.random.default_rng(0)
    gt = rng.uniform(0, 0.5, (2, 16, 16, 3))
    ex = {"frames": [0, 5], "splits": ["transductive", "inductive"], "hdri": "courtyard",
          "alpha": np.ones((2, 16, 16)), "input": rng.uniform(0, 1, (2, 16, 16, 3)),
          "images": {"ground truth": gt, "full (seed 0)": gt + 0.01, "sh-lambert": gt * 0.9}}
    res = {"choice": {"full": {"curves": {0: {"epochs": [1, 2, 3], "scores": [20.0, 22.0, 21.0]},
                                          1: {"epochs": [1, 2, 3], "scores": [19.0, 21.5, 22.5]}}}}}
    rec = {"name": "relight-test", "command": "vhr relight evaluate", "commit": "abc", "date": "today",
           "machine": "m", "key_line": "psnr_olat=1.00 psnr_relit=2.00 psnr_sh=3.00 psnr_nearest=4.00",
           "table": [{"method": "full", "relit_psnr_pooled": "2.00 ± 0.10"}], "split": "train / choose / score",
           "config": {"depth": 5, "output_stride": 2}}
    page = write_report_html(tmp_path, rec, res, ex, ["beats (pooled ...): sh-lambert: NO"], {"sh-lambert": 21.0})
    text = page.read_text()
    assert text.index(rec["key_line"]) < text.index("relit.png") < text.index("choose_curves.png") \
        < text.index("output_stride")
    assert "2.00 ± 0.10" in text and "sh-lambert: NO" in text
    for name in ("relit.png", "choose_curves.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert not list(tmp_path.glob("*.tmp*"))
    (tmp_path / "choose_curves.png").unlink()
    write_report_html(tmp_path, rec, {"choice": {}}, None, [], None)      # nothing chosen, no examples
    assert not (tmp_path / "choose_curves.png").exists() and "relit.png" not in (tmp_path / "report.html").read_text()
