"""The protocol of ``vhr relight evaluate`` (issue 19): the three-way split of the video
frames, choices made on the choose frames only, the seeds' mean and spread, "beats"."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("cv2")

from vhr.errors import InputError  # noqa: E402
from vhr.relight.capture import DataConfig, build_dataset  # noqa: E402
from vhr.relight.config import (  # noqa: E402
    PRESETS,
    EvalConfig,
    fast_config,
    preset_config,
    split_frames,
)

TINY3 = DataConfig(size=32, exemplars=2, frames=3, spp=2, video_spp=2, texture_res=64, probe_res=32, probe_spp=4)


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    torch.set_num_threads(1)
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


@pytest.fixture(scope="module")
def tiny3(tmp_path_factory):
    root = tmp_path_factory.mktemp("relight-data3")
    return build_dataset(TINY3, root, show_progress=False)


def _tiny_cfg(**kw):
    return replace(fast_config(), data=TINY3, depth=3, base_width=4, max_width=8, epochs=4, supervised_epochs=1,
                   video_epochs=1, split=(1, 1, 1), seeds=2, lrs=(1e-3, 3e-4), **kw)


def test_split_frames_are_disjoint_time_blocks():
    for name in PRESETS:
        cfg = preset_config(name)
        p = split_frames(cfg)
        allf = p["transductive"] + p["choose"] + p["inductive"]
        assert allf == list(range(cfg.data.frames)), name          # blocks in time order, every frame once
        assert p["transductive"] and p["inductive"] and p["choose"], name
        assert cfg.seeds >= 3, name
    assert split_frames(replace(fast_config(), split=None))["transductive"] == list(range(16))
    with pytest.raises(InputError, match="split"):
        EvalConfig(data=TINY3, split=(1, 1, 2))                    # 4 != 3 frames
    with pytest.raises(InputError, match="split"):
        EvalConfig(data=TINY3, split=(0, 3, 0))                    # nothing scored
    with pytest.raises(InputError, match="seeds"):
        EvalConfig(seeds=0)


def test_split_rescaled_for_other_frame_counts():
    from vhr.cli import build_parser
    from vhr.commands.relight import _eval_config, _rescale_split

    assert _rescale_split((6, 4, 6), 16) == (6, 4, 6)
    assert _rescale_split((6, 4, 6), 2) == (1, 0, 1)
    for f in range(1, 40):
        s = _rescale_split((6, 4, 6), f)
        assert sum(s) == f and s[0] >= 1 and min(s) >= 0
    a = build_parser().parse_args(["relight", "evaluate", "--fast", "--frames", "2", "--seeds", "5"])
    cfg = _eval_config(a)
    assert cfg.split == (1, 0, 1) and cfg.lrs == () and cfg.seeds == 5   # nothing to choose on: no grid
    a = build_parser().parse_args(["relight", "evaluate", "--preset", "seed"])
    assert _eval_config(a).data.size == 512 and _eval_config(a).depth == 10


def test_summary_and_beats_use_mean_minus_spread():
    from vhr.relight.evaluate import beats
    from vhr.relight.scoring import summarize

    s = summarize([24.0, 25.0, 26.0])
    assert s["mean"] == 25.0 and abs(s["std"] - 1.0) < 1e-12 and (s["min"], s["max"]) == (24.0, 26.0)
    assert summarize([3.0])["std"] == 0.0

    def row(v):
        return {"pooled": {"relit_psnr": summarize(v)}}
    rows = {"full": row([24.0, 25.0, 26.0]), "nearest+flow": row([23.5]), "sh-lambert": row([23.9])}
    b = beats(rows)["pooled"]
    assert b["nearest+flow"]["beats"] and abs(b["nearest+flow"]["margin_low"] - 0.5) < 1e-9
    assert b["sh-lambert"]["beats"] and abs(b["sh-lambert"]["margin"] - 1.1) < 1e-9      # 25 - 1 > 23.9
    rows["sh-lambert"] = row([24.1])                                                       # 25 - 1 < 24.1
    assert not beats(rows)["pooled"]["sh-lambert"]["beats"] and beats(rows)["pooled"]["sh-lambert"]["margin"] > 0
    rows["sh-lambert"] = {"pooled": {"relit_psnr": summarize([23.0, 23.6])}}              # its spread counts too
    assert abs(beats(rows)["pooled"]["sh-lambert"]["margin_low"] - (24 - 23.3 - np.std([23.0, 23.6], ddof=1))) < 1e-9


def test_feature_distance_uses_layers_no_loss_uses():
    import inspect

    from vhr.relight.losses import EfficientNetFeatures
    from vhr.relight.scoring import EVAL_FEATURE_LAYERS

    loss_layers = inspect.signature(EfficientNetFeatures).parameters["layers"].default
    assert not set(EVAL_FEATURE_LAYERS) & set(loss_layers)


def test_selector_keeps_the_best_checkpoint_and_caches_it(tiny3, tmp_path):
    from vhr.relight.calibration import fit_calibration
    from vhr.relight.dataset import load_dataset
    from vhr.relight.variants import selection_of, train_variant

    ds = load_dataset(tiny3)
    cal = fit_calibration(ds)
    cfg = _tiny_cfg()
    scores = iter([1.0, 5.0, 2.0, 0.0])
    seen = []

    def selector(model):
        seen.append({k: v.clone() for k, v in model.state_dict().items()})
        return next(scores)

    m, ck = train_variant(ds, cal, cfg, "full", show_progress=False, checkpoint_dir=tmp_path / "m",
                          video_frames=[0], selector=selector, select_key="test")
    sel = selection_of(ck)
    assert sel["epochs"] == [2, 4] and sel["best_epoch"] == 4 and sel["complete"]   # a cycle is 2 epochs
    assert all(torch.equal(v, seen[1][k]) for k, v in m.state_dict().items())
    # with a weight average (the --fast preset's) the average is what is scored and kept
    last = torch.load(ck / "last.pt", weights_only=True)                   # saved after epoch 4
    assert cfg.ema > 0 and all(torch.equal(v, last["averaged"]["state_dict"][k]) for k, v in seen[1].items())
    assert not all(torch.equal(v, last["model"]["state_dict"][k]) for k, v in seen[1].items())
    # cached: the selector is not called again, the best checkpoint comes back
    m2, _ = train_variant(ds, cal, cfg, "full", show_progress=False, checkpoint_dir=tmp_path / "m",
                          video_frames=[0], selector=lambda _: pytest.fail("retrained"), select_key="test")
    assert all(torch.equal(v, m.state_dict()[k]) for k, v in m2.state_dict().items())
    scores = iter([3.0, 1.0])
    _, ck = train_variant(ds, cal, cfg, "full", show_progress=False, checkpoint_dir=tmp_path / "m2",
                          video_frames=[0], selector=lambda _: next(scores), select_key="test")
    assert selection_of(ck)["best_epoch"] == 2 and json.loads((ck / "selection.json").read_text())["complete"]


def test_scored_frames_are_read_after_every_choice(tiny3, monkeypatch):
    """evaluate() trains on the transductive frames only, reads the choose frames' ground
    truth for the choices and the scored frames' only after the last training run."""
    import vhr.relight.evaluate as ev

    log = []
    real_heldout, real_train, real_base, real_all = ev.load_heldout, ev.train_variant, ev.baseline_olat_relit, \
        ev.all_baselines

    def heldout(path, frames=None):
        log.append(("heldout", list(frames)))
        return real_heldout(path, frames)

    def train(ds, c, cfg, variant, **kw):
        log.append(("train", variant, kw["seed"], kw["lr"], list(kw["video_frames"])))
        return real_train(ds, c, cfg, variant, **kw)

    def base(ds, cal, lin, frames, ws, sh_form="projection"):
        log.append(("baseline", list(frames), sh_form))
        return real_base(ds, cal, lin, frames, ws, sh_form=sh_form)

    def all_base(ds, cal, lin, frames, ws, sh_forms=ev.SH_FORMS):
        log.append(("all baselines", list(frames), tuple(sh_forms)))
        return real_all(ds, cal, lin, frames, ws, sh_forms=sh_forms)

    monkeypatch.setattr(ev, "load_heldout", heldout)
    monkeypatch.setattr(ev, "train_variant", train)
    monkeypatch.setattr(ev, "baseline_olat_relit", base)
    monkeypatch.setattr(ev, "all_baselines", all_base)
    res = ev.evaluate(_tiny_cfg(), root=tiny3.parent, show_progress=False, log_fn=lambda *_: None)
    assert log[0] == ("heldout", [1])                              # the choose frame, before training
    trains = [e for e in log if e[0] == "train"]
    assert len(trains) == 3 * (2 + 1)                              # per variant: 2 lrs on seed 0, then seed 1
    assert all(e[4] == [0] for e in trains)                        # the video epochs see the transductive frame
    last_train = max(i for i, e in enumerate(log) if e[0] == "train")
    sh = res["sh_form"]                                            # the SH baseline's best form on the choose frame
    assert set(sh["choose_scores"]) == set(ev.SH_FORMS) and sh["form"] == max(sh["choose_scores"],
                                                                             key=sh["choose_scores"].get)
    assert log[last_train + 1:] == [("all baselines", [1], ev.SH_FORMS),   # nearest+flow once, SH in each form
                                    ("heldout", [0, 2]), ("baseline", [0, 2], sh["form"]),  # scored: once, last
                                    ("all baselines", [0, 2], (sh["form"],))]
    for v, c in res["choice"].items():
        assert f"{c['lr']:g}" == max(c["lr_scores"], key=c["lr_scores"].get)   # the best on the choose frame
        assert [e[3] for e in trains if e[1] == v and e[2] == 1] == [c["lr"]]   # seed 1 uses the chosen lr
    rows = res["rows"]
    assert set(rows["full"]) == {"transductive", "inductive", "pooled"}
    assert len(rows["full"]["pooled"]["relit_psnr"]["values"]) == 2 and rows["sh-lambert"]["pooled"]["relit_psnr"]["std"] == 0
    p = rows["full"]
    assert abs(p["pooled"]["relit_psnr"]["mean"] - np.mean([p["transductive"]["relit_psnr"]["mean"],
                                                            p["inductive"]["relit_psnr"]["mean"]])) < 1e-9
    from vhr.relight.report import format_report

    out = format_report(res).splitlines()
    assert out[-1].startswith("psnr_olat=") and any(ln.startswith("beats (inductive") for ln in out)
    assert out[-1].split()[1] == f"psnr_relit={p['pooled']['relit_psnr']['mean']:.2f}"


def test_all_baselines_equal_one_call_per_form(tiny3):
    """all_baselines (nearest+flow once, the SH baseline in every form) gives what
    baseline_olat_relit gives form by form, bit for bit; unknown forms are refused."""
    import vhr.relight.evaluate as ev
    from vhr.relight.calibration import fit_calibration, linearize_frames
    from vhr.relight.dataset import load_dataset
    from vhr.relight.scoring import hdri_weights

    ds = load_dataset(tiny3)
    cal = fit_calibration(ds, "dual")
    lin = linearize_frames(ds.video_encoded, cal)
    ws, _ = hdri_weights(ds, fast_config().hdris)
    every, picks = ev.all_baselines(ds, cal, lin, [0, 2], ws)
    assert set(every["sh-lambert"]) == set(ev.SH_FORMS)
    for form in ev.SH_FORMS:
        one, picks1 = ev.baseline_olat_relit(ds, cal, lin, [0, 2], ws, sh_form=form)
        assert picks1 == picks
        for name, (olat, rel) in (("nearest+flow", every["nearest+flow"]), ("sh-lambert", every["sh-lambert"][form])):
            assert np.array_equal(one[name][0], olat)
            assert set(one[name][1]) == set(rel) and all(np.array_equal(one[name][1][h], rel[h]) for h in rel)
    with pytest.raises(InputError, match="sh_forms"):
        ev.all_baselines(ds, cal, lin, [0], ws, sh_forms=("projection", "spherical"))


def test_reused_work_counts_only_what_earlier_invocations_did(tmp_path, monkeypatch):
    """vhr relight evaluate's cost: the cached data set and the runs' ledger entries from before
    this invocation; a run trained now, or before runs kept a ledger, is not reused time."""
    import time

    from vhr.relight.evaluate import reused_work
    from vhr.relight.variants import CLOCK

    data = tmp_path / "data"
    data.mkdir()
    (data / "manifest.json").write_text(json.dumps({"seconds": 73.0}))
    runs = [tmp_path / n for n in ("old", "mixed", "now", "untimed")]
    for d in runs:
        d.mkdir()
    entry = lambda started, s: {"started": started, "commit": "abc", "seconds": s}  # noqa: E731
    start = "2026-12-17T12:00:00+00:00"
    (runs[0] / CLOCK).write_text(json.dumps({"invocations": [entry("2026-12-16T10:00:00+00:00", 300.0)]}))
    (runs[1] / CLOCK).write_text(json.dumps({"invocations": [entry("2026-12-17T11:00:00+00:00", 100.0),
                                                              entry("2026-12-17T12:00:05+00:00", 50.0)]}))
    (runs[2] / CLOCK).write_text(json.dumps({"invocations": [entry("2026-12-17T12:00:10+00:00", 280.0)]}))
    out = reused_work(data, [*runs, runs[0], None], start, time.time())   # a run listed twice counts once
    assert out == {"data set": 73.0, "training, 2 runs": 400.0, "training, 1 run from before the ledgers": None}
    assert reused_work(data, [runs[2]], start, 0.0) == {}        # the data set was written by this invocation
    from vhr.io import results as R

    page = tmp_path / "results.md"
    monkeypatch.setenv("VHR_RESULTS_MD", str(page))
    R.write_results("x", tmp_path / "o", command="c", split="s", table=[], summary={"k": 1}, seconds=12.0,
                    reused={"data set": 73.0, "training, 2 runs": 400.0})
    assert "- took 12 s\n- reused cached work that took 473 s when it was done (data set 73 s, training, 2 runs " \
           "400 s)" in page.read_text()
    rec = R.write_results("x", tmp_path / "o", command="c", split="s", table=[], summary={"k": 1}, seconds=12.0,
                          reused=out)
    assert rec["reused_s"]["training, 1 run from before the ledgers"] is None
    assert "reused cached work that took at least 473 s when it was done (data set 73 s, training, 2 runs 400 s, " \
           "training, 1 run from before the ledgers untimed)" in page.read_text()


def test_relit_loss_lightings_are_never_the_scored_ones(tiny3):
    """The relighting term's lightings: each training HDRI at its headings, normalized as the
    scored ones, none of which may be among them."""
    from vhr.relight.config import TRAINING_HDRIS
    from vhr.relight.dataset import load_dataset
    from vhr.relight.scoring import hdri_weights, training_lightings

    with pytest.raises(InputError, match="relit_hdris"):
        replace(fast_config(), relit_loss=1.0, relit_hdris=("studio", "forest"))
    assert not set(TRAINING_HDRIS) & set(fast_config().hdris)
    ds = load_dataset(tiny3)
    w = training_lightings(ds, ("studio", "city"), 3)
    assert w.shape == (6, ds.n_conditions, 3) and np.isfinite(w).all() and (w >= 0).all()
    assert not np.allclose(w[0], w[1])                       # another heading, other weights
    assert np.allclose(w[0], hdri_weights(ds, ("studio",))[0]["studio"], rtol=1e-6)
