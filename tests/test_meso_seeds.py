"""``vhr meso evaluate --seeds N``: a trained result is the mean and spread over training seeds.

Fast: the aggregation over fake per-seed summaries (mean, sample std, min/max, seed-independent
baselines with no spread), the goal check (method mean + std against baseline mean - std), the
results table, and ``--seeds 0`` as a one-line error. Slow: a tiny rendered dataset evaluated
with two seeds (one split and one set of baselines, two trained model folders, a rerun reuses them).
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from vhr.cli import main
from vhr.errors import InputError
from vhr.meso import evaluate as mev
from vhr.meso.report import COLUMNS


def _row(l1, pig, **more):
    r = {k: 0.0 for k in COLUMNS}
    r.update({"l1_mm": l1, "l1_pigment_mm": pig, "texels": 100, "pigment_texels": 10, **more})
    return r


def _per_seed():
    base = {"train_mean": _row(0.012, 0.006), "zero": _row(0.013, 0.005), "dark_is_deep": _row(0.0125, 0.0055),
            "dark_is_deep_rms": _row(0.02, 0.015)}
    return [{"full": _row(0.010, 0.004, angular_deg=1.0), "no_sr": _row(0.011, 0.0045), "single": _row(0.0115, 0.005),
             **base},
            {"full": _row(0.012, 0.006, angular_deg=3.0), "no_sr": _row(0.011, 0.0045), "single": _row(0.0125, 0.005),
             **base},
            {"full": _row(0.011, 0.005, angular_deg=2.0), "no_sr": _row(0.011, 0.0045), "single": _row(0.0120, 0.005),
             **base, "only_here": _row(1.0, 1.0)}]


def test_aggregate_is_mean_and_sample_std_over_seeds():
    agg = mev.aggregate(_per_seed())
    assert agg["seeds"] == 3
    assert "only_here" not in agg["mean"]                  # only methods every seed has
    f = agg["mean"]["full"]
    assert f["l1_mm"] == pytest.approx(0.011) and f["l1_pigment_mm"] == pytest.approx(0.005)
    assert f["angular_deg"] == pytest.approx(2.0) and f["texels"] == 100 and f["pigment_texels"] == 10
    assert agg["std"]["full"]["l1_mm"] == pytest.approx(np.std([0.010, 0.012, 0.011], ddof=1))
    assert agg["std"]["full"]["angular_deg"] == pytest.approx(1.0)
    assert agg["min"]["full"]["l1_mm"] == pytest.approx(0.010) and agg["max"]["full"]["l1_mm"] == pytest.approx(0.012)
    # a method that does not depend on the seed: no spread
    assert agg["std"]["zero"]["l1_mm"] == 0.0 and agg["min"]["zero"] == agg["max"]["zero"]
    # one seed: the seed's own values, std 0
    one = mev.aggregate(_per_seed()[:1])
    assert one["mean"]["full"]["l1_mm"] == pytest.approx(0.010) and one["std"]["full"]["l1_mm"] == 0.0
    with pytest.raises(InputError, match="per_seed"):
        mev.aggregate([])


def test_key_line_is_the_mean_and_goals_take_the_spread_against_the_method():
    agg = mev.aggregate(_per_seed())
    best = mev.choose_best_baselines(_per_seed()[0])       # validation stand-in: the baselines only matter
    assert best == {"l1": "train_mean", "l1_pigment": "zero", "l1_named": "train_mean"}
    line = mev.final_line(agg["mean"], best)
    assert line == ("l1_mm=0.0110 l1_best_baseline_mm=0.0120 l1_pigment_mm=0.0050 "
                    "l1_pigment_darkdeep_rms_mm=0.0150 l1_pigment_best_baseline_mm=0.0050")
    assert mev.seed_line(0, _per_seed()[0], best).startswith("seed=0 l1_mm=0.0100 ")
    g = mev.goal_checks(agg, best)
    assert [c["baseline"] for c in g] == ["train_mean", "dark_is_deep_rms", "zero", "train_mean"]
    sd = np.std([0.010, 0.012, 0.011], ddof=1)
    assert g[0]["method_hi"] == pytest.approx(0.011 + sd) and g[0]["baseline_lo"] == pytest.approx(0.012)
    assert g[0]["ratio"] == pytest.approx(0.011 / 0.012) and not g[0]["beats"]
    assert g[1]["target"] == 0.33 and g[1]["beats"] == (0.005 + 0.001 <= 0.33 * 0.015)
    # a method far better than every baseline beats all three
    good = [{**s, "full": _row(0.001, 0.001)} for s in _per_seed()]
    assert all(c["beats"] for c in mev.goal_checks(mev.aggregate(good), best))
    # ... but not when its spread reaches the target
    noisy = [{**s, "full": _row(x, 0.001)} for s, x in zip(_per_seed(), (0.001, 0.011, 0.001))]
    assert not mev.goal_checks(mev.aggregate(noisy), best)[0]["beats"]
    assert "ratio of means" in mev.beats_line(g) and " NO" in mev.beats_line(g)


def test_results_table_shows_spread_for_the_networks_only():
    rows = {r["method"]: r for r in mev.table_rows_spread(mev.aggregate(_per_seed()))}
    assert rows["full"]["seeds"] == 3 and rows["full"]["l1_mm"] == "0.0110 ± 0.0010"
    assert rows["zero"]["seeds"] == "same each seed" and rows["zero"]["l1_mm"] == "0.0130"
    assert list(rows) == [m for m in mev.METHODS if m in rows]


def test_seeds_zero_is_a_one_line_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["meso", "evaluate", "--fast", "--seeds", "0", "-q"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--seeds" in err, err


@pytest.mark.slow
def test_two_seeds_on_a_tiny_dataset(tmp_path, monkeypatch):
    from test_meso_pipeline import TINY

    from vhr.meso.dataset import Dataset

    monkeypatch.setenv("VHR_RESULTS_MD", str(tmp_path / "results.md"))
    data = tmp_path / "data"
    assert main(["meso", "dataset", "--identities", "3", "--expressions", "2", "--res", "128", "--width", "64",
                 "--spp", "2", "--cameras", "1,2,3,4,8,9", "--out", str(data), "-q"]) == 0
    ds = Dataset.open(data)
    res = mev.evaluate(ds, tmp_path / "ev", TINY, show_progress=False, seeds=(0, 1))
    for s in (0, 1):
        assert (tmp_path / "ev" / f"seed{s}" / "model.pt").is_file()
        assert (tmp_path / "ev" / f"seed{s}" / "model_single.pt").is_file()
    p0, p1 = res["per_seed"][0], res["per_seed"][1]
    assert p0["full"]["l1_mm"] != p1["full"]["l1_mm"]                  # the seed changes the networks
    for m in ("zero", "train_mean", "dark_is_deep", "dark_is_deep_rms"):
        assert p0[m] == p1[m] and res["spread"]["std"][m]["l1_mm"] == 0.0  # ... not the baselines
    assert res["summary"]["full"]["l1_mm"] == pytest.approx((p0["full"]["l1_mm"] + p1["full"]["l1_mm"]) / 2)
    rec = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert rec["key_line"] == mev.final_line(res["summary"], res["best"])
    assert rec["info"]["training_seeds"] == [0, 1] and set(rec["per_seed"]) == {"0", "1"}
    assert "±" in (tmp_path / "ev" / "report.html").read_text()
    assert "same each seed" in (tmp_path / "results.md").read_text()
    # a rerun resumes from the per-seed checkpoints (complete: no epoch is trained again) and gives the same scores
    again = mev.evaluate(ds, tmp_path / "ev", TINY, show_progress=False, seeds=(0, 1))
    assert again["summary"]["full"]["l1_mm"] == pytest.approx(res["summary"]["full"]["l1_mm"])
    assert again["per_seed"][1]["full"] == pytest.approx(p1["full"])
    assert "the networks of 2 seeds reused from an earlier run, their training time as their bundles record it" \
        in mev.cost_text(again["info"]["timing_s"])
    # the seeds trained side by side in worker processes: the same networks, the same scores
    par = mev.evaluate(ds, tmp_path / "par", TINY, show_progress=False, seeds=(0, 1), workers=2)
    assert par["info"]["timing_s"]["train_workers"] == 2
    for s in (0, 1):
        assert par["per_seed"][s]["full"] == pytest.approx(res["per_seed"][s]["full"])
    assert "2 seeds at a time" in mev.cost_text(par["info"]["timing_s"])


def _split(n=2, side=64, seed=0):
    """A synthetic training split (the keys :func:`vhr.meso.train.train_model` reads)."""
    from vhr.meso.resample import area_down

    rng = np.random.default_rng(seed)
    total = rng.normal(0, 0.05, (n, side, side)).astype(np.float32)
    tex = np.clip(0.5 - 2 * total[..., None] * np.array([1.0, 0.8, 0.7]), 0, 1).astype(np.float32)
    return {"tex_in": np.stack([area_down(t, 2) for t in tex]), "total": total, "window": [0, 0, side],
            "atlas_res": side, "mm_per_texel": 0.1}


def test_seeds_trained_in_worker_processes_match_one_process(tmp_path, monkeypatch):
    """train_seeds(workers=2): each seed in a spawned process gives the same bundles as the
    one-process loop; a rerun reuses them (and says so)."""
    torch = pytest.importorskip("torch")
    from test_meso_pipeline import TINY

    from vhr.meso import seeds as msd
    from vhr.meso.model import load_model

    monkeypatch.setenv("VHR_NO_PROGRESS", "1")
    torch.set_num_threads(1)
    data = _split()
    one = msd.train_seeds(data, tmp_path / "one", TINY, (0, 1), workers=1, show_progress=False)
    two = msd.train_seeds(data, tmp_path / "two", TINY, (0, 1), workers=2, show_progress=False)
    assert (one.workers, two.workers) == (1, 2) and not any(v["reused"] for v in two.per_seed.values())
    x = data["tex_in"][0]
    for s in (0, 1):
        for b in msd.BUNDLES:
            a, c = load_model(msd.seed_dir(tmp_path / "one", s) / b), load_model(msd.seed_dir(tmp_path / "two", s) / b)
            np.testing.assert_array_equal(a.predict(x), c.predict(x))
    assert not np.array_equal(load_model(tmp_path / "two" / "seed0" / "model.pt").predict(x),
                              load_model(tmp_path / "two" / "seed1" / "model.pt").predict(x))
    recorded = {s: load_model(msd.seed_dir(tmp_path / "two", s) / "model.pt").meta["train_s"] for s in (0, 1)}
    again = msd.train_seeds(data, tmp_path / "two", TINY, (0, 1), workers=2, show_progress=False)
    assert all(v["reused"] for v in again.per_seed.values()) and again.workers == 1
    # a reused bundle reports (and keeps) the training time it recorded when it was trained
    for s in (0, 1):
        was = recorded[s]
        assert 0 < was <= again.per_seed[s]["train_full_s"] < was + 30
        assert load_model(msd.seed_dir(tmp_path / "two", s) / "model.pt").meta["train_s"] >= was
    assert not msd.is_reused(tmp_path / "two", replace(TINY, t2d_epochs=3))
    with pytest.raises(InputError, match="'workers' must be >= 1"):
        msd.train_seeds(data, tmp_path / "x", TINY, (0,), workers=0)
