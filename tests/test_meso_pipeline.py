"""vhr.meso data and evaluation side: dataset build (cached, atomic), train / infer / evaluate
and the ``vhr meso`` CLI, at tiny sizes (128 atlas, 64 px cameras, a few epochs)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from vhr.cli import main  # noqa: E402
from vhr.errors import InputError  # noqa: E402
from vhr.meso import dataset as mds  # noqa: E402
from vhr.meso import evaluate as mev  # noqa: E402
from vhr.meso import model as mmod  # noqa: E402
from vhr.meso import train as mtr  # noqa: E402
from vhr.meso.ceiling import ORACLES  # noqa: E402
from vhr.meso.settings import Settings  # noqa: E402

TINY = Settings(scale=2, t2d_epochs=2, t2d_width=4, sr_epochs=1, sr_steps=2, sr_batch=2, sr_patch=16,
                sr_overlap=4)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("meso") / "data"
    rc = main(["meso", "dataset", "--identities", "3", "--expressions", "2", "--res", "128", "--width", "64",
               "--spp", "2", "--cameras", "1,2,3,4,8,9", "--out", str(out), "-q"])
    assert rc == 0
    return out


def test_dataset_layout_split_and_cache(data_dir):
    ds = mds.Dataset.open(data_dir)
    assert ds.res == 128
    assert ds.manifest["train_seeds"] == [0, 1] and ds.manifest["test_seeds"] == [2]
    assert set(ds.names("train")).isdisjoint(ds.names("test"))
    assert all(n.startswith(("id000", "id001")) for n in ds.names("train"))
    s = ds.load(ds.names("test")[0])
    for k in ("texture", "disp_total", "disp_medium", "disp_high", "pigment", "skin", "face", "seen"):
        assert k in s
    assert s["texture"].shape == (128, 128, 3) and np.isfinite(s["texture"]).all()
    assert np.allclose(s["disp_medium"] + s["disp_high"], s["disp_total"], atol=1e-5)
    assert s["seen"][s["face"]].mean() > 0.7            # the rig sees the face
    assert not s["pigment"][~s["skin"]].any()
    assert not list(data_dir.rglob("*.part*"))            # atomic writes leave nothing behind
    # a rebuild with the same settings reuses every sample
    stamp = {p.name: p.stat().st_mtime_ns for p in (data_dir / "samples").glob("*.npz")}
    mds.build(data_dir, mds.DatasetConfig(identities=3, expressions=2, res=128, width=64, spp=2,
                                                 cameras=(1, 2, 3, 4, 8, 9)),
              show_progress=False)
    assert stamp == {p.name: p.stat().st_mtime_ns for p in (data_dir / "samples").glob("*.npz")}
    # each sample keeps the seconds it took to make, through the rebuild that reused it
    cost = mds.render_seconds(mds.Dataset.open(data_dir))
    assert cost["samples"] == cost["timed"] == 6 and cost["total_s"] > 0
    assert cost["per_sample_s"] == pytest.approx(cost["total_s"] / 6)
    assert cost == mds.render_seconds(ds)
    text = mev.cost_text({"dataset": cost, "seeds": {"0": {"train_full_s": 60.0, "train_single_s": 30.0}},
                          "total_s": 120.0})
    assert "6 samples took" in text and "1.5 min per seed (min 1.5, max 1.5)" in text and "2.0 min in all" in text
    text = mev.cost_text({"seeds": {"0": {"train_full_s": 60.0, "train_single_s": 30.0},
                                    "1": {"train_full_s": 1.0, "train_single_s": 1.0, "reused": True}},
                          "train_workers": 2, "train_wall_s": 90.0, "total_s": 120.0})
    assert "0.8 min per seed (min 0.0, max 1.5; the networks of 1 seed reused from an earlier run, their " in text
    assert "2 seeds at a time in 1.5 min)" in text
    # the extracted texture is the albedo times the stage light's shading: 1 where the skin faces
    # the horizon (the light is normalized so), brighter facing up, darker facing down
    ev = s["skin"] & s["face"] & (s["best_cos"] > 0.7)
    ratio = s["texture"][ev] / s["albedo"][ev].astype(np.float32)
    assert 0.75 < np.median(ratio) < 1.3
    assert np.median(np.abs(ratio - 1)) < 0.4


def test_occluded_albedo_renders_darker_cavities():
    """The dataset renders the micro-occluded albedo: darker where the relief is deep (the
    nasolabial fold of a smile), the same as the skin's albedo on flat skin; a map of the
    wrong shape is refused by render_parts."""
    from vhr import subject
    from vhr.subject.skin import make_skin

    subj = subject.make(2, "smile", texture_res=512)
    lit = mds.occluded_skin_albedo(subj)
    assert lit.shape == subj.albedo.shape and np.all(lit <= subj.albedo)
    _, parts = make_skin(2, subj.identity, subj.expression, 512, parts=True)
    fold = parts["nasolabial"] < 0.5 * parts["nasolabial"].min()
    flat = subj.skin.mask & (np.abs(subj.displacement_mm) < 0.005)
    ratio = lit.mean(-1) / np.maximum(subj.albedo.mean(-1), 1e-6)
    assert np.median(ratio[fold]) < np.median(ratio[flat]) - 0.005
    head = subj.render_parts(albedo=lit)[0]
    assert np.allclose(head.material.albedo, lit)
    with pytest.raises(InputError, match="albedo"):
        subj.render_parts(albedo=lit[:256])


def test_pigment_mask_is_dark_and_flat():
    from vhr import subject
    from vhr.meso.darkdeep import luminance

    subj = subject.make(3, "neutral", texture_res=128)
    m = mds.pigment_mask(subj)
    assert 0 < m.sum() < 0.2 * subj.skin.mask.sum()
    y = luminance(subj.albedo)
    assert y[m].mean() < y[subj.skin.mask & ~m].mean()
    # nothing within the anatomy margin of the lips (lighter than the skin: their surround would
    # make plain skin beside them look dark), eyelids, ears or mouth
    from vhr.subject.skin import surface_maps

    near = mds.anatomy_margin(128)
    lips = surface_maps(128).regions["lips"] >= 0.1
    assert not (m & near).any() and near[lips].all() and near.sum() > 1.3 * lips.sum()
    wider = mds.anatomy_margin(128, 2 * mds.ANATOMY_MARGIN_MM)
    assert wider.sum() > near.sum() and not (near & ~wider).any()


def test_dataset_config_errors():
    with pytest.raises(InputError):
        mds.DatasetConfig(identities=1)
    with pytest.raises(InputError, match="occlusion"):
        mds.DatasetConfig(occlusion=2)
    with pytest.raises(InputError):
        mds.DatasetConfig(res=100)
    with pytest.raises(InputError):
        mds.Dataset.open("/nonexistent/meso")
    with pytest.raises(InputError, match="'crop' must be None or one of"):
        mds.DatasetConfig(crop="eyes")
    # whole frames keep the key of the samples built before crops existed; a crop is another key
    assert "crop" not in mds.DatasetConfig().sample_key()
    assert mds.DatasetConfig(crop="face").sample_key()["crop"] == "face"


def test_face_cropped_cameras_extract_the_same_texture(monkeypatch):
    """crop="face": each camera renders only its face window (fewer pixels), and the texture
    extracted from the windows is the whole frames' texture on the face: they differ as two
    render seeds of the whole frames do, without a bias."""
    sizes = []
    real = mds._render_views
    shift = {"seed": 0}

    def spy(parts, cameras, cfg, seed):
        sizes.extend((c.width, c.height) for c in cameras)
        return real(parts, cameras, cfg, seed + shift["seed"])

    monkeypatch.setattr(mds, "_render_views", spy)
    kw = dict(identities=2, expressions=1, res=128, width=256, spp=8, cameras=(2, 3))
    whole = mds.make_sample(0, "neutral", mds.DatasetConfig(**kw))
    crop = mds.make_sample(0, "neutral", mds.DatasetConfig(**kw, crop="face"))
    shift["seed"] = 1
    other = mds.make_sample(0, "neutral", mds.DatasetConfig(**kw))
    (w0, h0), (w1, h1) = sizes[0], sizes[2]
    assert (w0, h0) == (256, 256) and w1 * h1 < 0.5 * w0 * h0
    ev = whole["skin"] & whole["face"] & (whole["best_cos"].astype(np.float32) > 0.6)
    assert crop["seen"][ev].mean() > 0.99
    t0, t1, t2 = (d["texture"][ev] for d in (whole, crop, other))
    d_crop, d_seed = np.median(np.abs(t1 - t0)), np.median(np.abs(t2 - t0))
    assert d_crop < 1.3 * d_seed, (d_crop, d_seed)
    assert abs(t1.mean() / t0.mean() - 1) < 0.01


def test_evaluate_train_infer_cli(data_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("VHR_RESULTS_MD", str(tmp_path / "results.md"))
    ds = mds.Dataset.open(data_dir)
    res = mev.evaluate(ds, tmp_path / "ev", TINY, show_progress=False)
    s = res["summary"]
    for m in mev.METHODS:
        assert m in s and np.isfinite(s[m]["l1_mm"]) and s[m]["texels"] > 0
    # the three-way split: identity 0 trains, 1 validates (every fit and choice), 2 is scored
    info = res["info"]
    assert (info["train_seeds"], info["val_seeds"], info["test_seeds"]) == ([0], [1], [2])
    v = res["validation"]
    assert set(v) == set(mev.METHODS) and not set(ORACLES) & set(v)
    assert res["best"]["l1"] == min(mev.BASELINES, key=lambda m: v[m]["l1_mm"])
    assert res["best"]["l1_pigment"] == min(mev.BASELINES, key=lambda m: v[m]["l1_pigment_mm"])
    assert info["dark_is_deep"]["fitted_on"] == "validation" and info["dark_is_deep_rms"]["criterion"] == "rms"
    assert info["darker_is_deeper"]["neutral"] == "the identity's own neutral texture"
    assert "nothing was chosen on test" in res["record"]["split"] and "validation: identities [1]" in res["record"]["split"]
    assert s["full"]["pigment_texels"] > 0
    # the ground-truth ceilings: knowing more of the detail can only lower the L1 on average
    assert set(ORACLES) <= set(s)
    assert s["oracle_wrinkles"]["l1_mm"] <= s["zero"]["l1_mm"] + 1e-6
    # (oracle_input_res need not beat zero here: at a 128 atlas every detail is sub-texel and
    # the bicubic of its box average rings; on the --fast data it does beat zero)
    assert np.isfinite(s["oracle_input_res"]["l1_mm"])
    # where the error lies: the wrinkle and flat texels partition the evaluated ones
    for m in ("full", "zero", "oracle_wrinkles"):
        r, n = s[m], s[m]["texels"]
        nw = r["wrinkle_texels"]
        assert 0 < nw < n
        assert r["l1_wrinkle_mm"] * nw + r["l1_flat_mm"] * (n - nw) == pytest.approx(r["l1_mm"] * n, rel=1e-6)
    assert s["oracle_wrinkles"]["l1_wrinkle_mm"] < s["zero"]["l1_wrinkle_mm"]
    line = mev.final_line(s, res["best"])
    assert [kv.split("=")[0] for kv in line.split()] == ["l1_mm", "l1_best_baseline_mm", "l1_pigment_mm",
                                                         "l1_pigment_darkdeep_rms_mm", "l1_pigment_best_baseline_mm"]
    kv = dict(x.split("=") for x in line.split())
    assert float(kv["l1_best_baseline_mm"]) == pytest.approx(s[res["best"]["l1"]]["l1_mm"], abs=6e-5)
    assert float(kv["l1_pigment_darkdeep_rms_mm"]) == pytest.approx(s["dark_is_deep_rms"]["l1_pigment_mm"], abs=6e-5)
    assert (tmp_path / "ev" / "report.html").is_file()
    assert json.loads((tmp_path / "ev" / "results.json").read_text())["info"]["test_seeds"] == [2]
    rec = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert rec["name"] == "meso" and rec["key_line"] == line and rec["methods"]["full"]["texels"] > 0
    assert "<!-- vhr-results:meso begin -->" in (tmp_path / "results.md").read_text()
    html = (tmp_path / "ev" / "report.html").read_text()
    # the report leads with the table and ends with the settings; its figures exist
    assert html.index("<table") < html.index("_maps.png") < html.index("Settings, fits and timings")
    assert (tmp_path / "ev" / "img" / f"{ds.names('test')[0]}_maps.png").is_file()
    assert html.index("_maps.png") < html.index("_pores.png") < html.index("Settings, fits and timings")
    assert (tmp_path / "ev" / "img" / f"{ds.names('test')[0]}_pores.png").is_file()
    assert "Cost: the dataset's 6 samples took" in (tmp_path / "results.md").read_text()

    # resumable training: a second call with more epochs continues the checkpoint
    train_d = mds.load_split(ds, "train", TINY.scale)
    ck = tmp_path / "m.pt"
    meta1 = mtr.train_model(train_d, ck, TINY)
    from dataclasses import replace

    meta2 = mtr.train_model(train_d, ck, replace(TINY, t2d_epochs=3))
    assert meta1["t2d_history"][-1]["epoch"] == 2 and meta2["t2d_history"][-1]["epoch"] == 3

    # the atlas prior: the training mean low-passed to the input texel, added to the networks'
    # output; a model trained without it stores zeros
    from vhr.meso import separation

    model = mmod.load_model(ck)
    expect = separation.split(train_d["total"].mean(0), mtr.hr_split_size(TINY.scale)).low
    np.testing.assert_allclose(model.prior, expect, atol=1e-6)
    x0 = train_d["tex_in"][0]
    bare = mmod.Model(model.t2d, model.sr, {**model.meta, "prior_mm": np.zeros_like(model.prior)})
    np.testing.assert_allclose(model.predict(x0) - bare.predict(x0), model.prior, atol=1e-6)
    np.testing.assert_allclose(model.predict(x0, use_sr=False) - bare.predict(x0, use_sr=False), model.prior,
                               atol=1e-6)
    mtr.train_model(train_d, tmp_path / "np.pt", replace(TINY, prior=False))
    assert not mmod.load_model(tmp_path / "np.pt").prior.any()
    # the median prior (Settings.prior_stat), and a checkpoint of the mean prior's targets is not resumed with it
    mtr.train_model(train_d, tmp_path / "med.pt", replace(TINY, prior_stat="median"))
    med = separation.split(np.median(train_d["total"], 0), mtr.hr_split_size(TINY.scale)).low
    np.testing.assert_allclose(mmod.load_model(tmp_path / "med.pt").prior, med, atol=1e-6)
    with pytest.raises(InputError, match="trained on other data"):
        mtr.train_model(train_d, ck, replace(TINY, t2d_epochs=3, prior_stat="median"))
    bad_prior = tmp_path / "bad_prior.pt"
    ckp = torch.load(ck, weights_only=True)
    ckp["prior_mm"] = torch.zeros(3, 3)
    torch.save(ckp, bad_prior)
    with pytest.raises(InputError, match="prior"):
        mmod.load_model(bad_prior)

    # infer through the CLI: a texture of the model's input size
    from vhr.io.images import read_exr, write_png

    n = model.input_size
    tex = tmp_path / "t.png"
    write_png(tex, train_d["tex_in"][0])
    out = tmp_path / "d.exr"
    assert main(["meso", "infer", "--texture", str(tex), "--model", str(ck), "--out", str(out), "-q"]) == 0
    d = read_exr(out)
    assert d.shape == (model.output_size, model.output_size)
    # bad input: wrong size, wrong channel count, missing checkpoint, another architecture
    import cv2

    small = tmp_path / "small.png"
    write_png(small, np.zeros((n // 2, n // 2, 3), np.float32))
    gray = tmp_path / "gray.png"
    cv2.imwrite(str(gray), np.zeros((n, n), np.uint8))
    from vhr.meso import texture2disp

    other = tmp_path / "other.pt"
    texture2disp.save(texture2disp.build(texture2disp.T2DConfig.small()), other)
    bad = tmp_path / "bad.pt"
    ckd = torch.load(ck, weights_only=True)
    ckd["t2d"]["config"]["ngf"] = 6                          # weights no longer fit the architecture
    torch.save(ckd, bad)
    for args in (["--texture", str(small), "--model", str(ck)], ["--texture", str(gray), "--model", str(ck)],
                 ["--texture", str(tex), "--model", str(tmp_path / "missing.pt")],
                 ["--texture", str(tex), "--model", str(other)], ["--texture", str(tex), "--model", str(bad)]):
        assert main(["meso", "infer", *args, "--out", str(tmp_path / "x.exr"), "-q"]) == 2, args
    with pytest.raises(InputError):
        mmod.load_model(other)

    # refine a test sample's prediction through the CLI (2 steps), then its bad input
    ref = tmp_path / "r.npz"
    name = ds.names("test")[0]
    assert main(["meso", "refine", "--data", str(data_dir), "--model", str(ck), "--sample", name, "--iterations",
                 "2", "--spp", "2", "--out", str(ref), "-q"]) == 0
    r = np.load(ref)
    assert r["refined_mm"].shape == (model.output_size, model.output_size) and r["losses"].shape == (2,)
    for args in (["--sample", "id999_smile", "--out", str(ref)], ["--sample", name, "--out", str(tmp_path / "r.txt")],
                 ["--sample", name, "--out", str(ref), "--views", "40"]):
        assert main(["meso", "refine", "--data", str(data_dir), "--model", str(ck), *args, "-q"]) == 2, args


def test_evaluate_cli_ends_with_its_key_line(data_dir, tmp_path, monkeypatch):
    """``vhr meso evaluate``: the key line is the last line on stdout and stderr together
    (a subprocess, INFO logging on), and the results section is named for the configuration
    (here --fast, --epochs, another dataset and --seeds; one seed and the --fast networks keep it
    short: the seed loop and the default settings are tested in test_meso_seeds and
    test_evaluate_default_configuration)."""
    import subprocess
    import sys

    monkeypatch.setenv("VHR_RESULTS_MD", str(tmp_path / "results.md"))
    work = tmp_path / "ev"
    r = subprocess.run([sys.executable, "-m", "vhr.cli", "meso", "evaluate", "--fast", "--data", str(data_dir), "--epochs", "1",
                        "--seeds", "1", "--out", str(work)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                       env=dict(os.environ, VHR_NO_PROGRESS="1"), timeout=900)
    assert r.returncode == 0, r.stdout[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    rec = json.loads((work / "results.json").read_text())
    assert rec["name"] == "meso-fast-epochs1-data-seeds1", rec["name"]
    assert rec["command"].startswith("vhr meso evaluate --fast --epochs 1 --data"), rec["command"]
    assert lines[-1] == rec["key_line"], lines[-5:]
    assert rec["key_line"] == mev.final_line(rec["methods"], rec["info"]["best_baseline"])
    assert [r["method"] for r in rec["table"]][:3] == ["full", "full_raw", "no_sr"]
    # the soft thresholds: fitted on validation for the networks and the fitted baselines, kept in the bundle
    sh = rec["info"]["shrink"]
    assert sh["fitted_on"] == "validation" and set(sh["0"]) == {"full", "single"} and "dark_is_deep" in sh["baselines"]
    for f in (sh["0"]["full"], sh["0"]["single"], sh["baselines"]["dark_is_deep"]):
        assert f["tau_mm"] >= 0 and f["l1_mm"] <= f["l1_raw_mm"]
    from vhr.meso.model import load_model

    assert load_model(work / "seed0" / "model.pt").shrink_mm == sh["0"]["full"]["tau_mm"]


def test_evaluate_work_folder_flag():
    """``vhr meso evaluate`` names its work folder ``--out`` like the other evaluate commands;
    ``--work`` is the same flag."""
    from vhr.cli import build_parser

    for flag in ("--out", "--work"):
        assert build_parser().parse_args(["meso", "evaluate", flag, "w"]).work == "w"


def test_evaluate_default_configuration():
    """``vhr meso evaluate`` without --fast: the 15 x 3 set in the 2K face chart from face-cropped
    4096 px cameras, SR x4, the --fast U-Net for 160 epochs, an input size the U-Net accepts."""
    from vhr.commands import meso as mcli

    cfg = mds.DatasetConfig(**mcli.FULL_DATA)
    assert (cfg.identities, cfg.expressions, cfg.res, cfg.held_out) == (15, 3, 2048, 3)
    assert (cfg.width, cfg.crop) == (4096, "face")
    st = mcli._settings(False)
    assert st == Settings.evaluation() and (st.t2d_epochs, st.scale) == (160, 4)
    assert ((cfg.res // 2) // st.scale) % 16 == 0
    assert mcli._settings(True, epochs=5).t2d_epochs == 5
    assert mcli._settings(False, seed_settings=True) == Settings()
    assert main(["meso", "train", "--data", "d", "--out", "o", "--fast", "--seed-settings", "-q"]) == 2


@pytest.mark.slow
def test_fast_evaluation_ordering(tmp_path, monkeypatch):
    """``vhr meso evaluate --fast`` end to end (renders its 7 x 3 set, trains, scores: about ten
    minutes on 2 cores): on the test identities the full method beats the training mean, which
    beats no detail at all; the last line is the key line."""
    monkeypatch.setenv("VHR_RESULTS_MD", str(tmp_path / "results.md"))
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")
    work = tmp_path / "ev"
    # one training seed keeps the slow suite near ten minutes; the 3-seed means are the command's default
    assert main(["meso", "evaluate", "--fast", "--seeds", "1", "--work", str(work), "-q"]) == 0
    rec = json.loads((work / "results.json").read_text())
    m = rec["methods"]
    assert m["full"]["l1_mm"] < m["train_mean"]["l1_mm"] < m["zero"]["l1_mm"], {k: m[k]["l1_mm"] for k in m}
    assert rec["info"]["test_seeds"] == [5, 6] and rec["info"]["val_seeds"] == [4]
    assert list(rec["summary"]) == list(mev.KEYS)
