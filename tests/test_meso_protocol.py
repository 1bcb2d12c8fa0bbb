"""The evaluation protocol of ``vhr meso evaluate`` without rendering (seed 4.7): the
three-way split of identities, the neutral-texture rule of darker-is-deeper, the best
baseline chosen on validation and the key line, the raking-light relief of the report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso import evaluate as mev
from vhr.meso import report as mrep
from vhr.meso.dataset import Dataset, DatasetConfig


def _dataset(**cfg) -> Dataset:
    """A manifest-only Dataset with the split of ``DatasetConfig(**cfg)`` (no samples on disk)."""
    c = DatasetConfig(**cfg)
    test = set(c.test_seeds)
    samples = [{"name": f"id{s:03d}_{e}", "seed": s, "expression": e, "split": "test" if s in test else "train"}
               for s in c.seeds for e in c.expression_names]
    return Dataset(Path("/nonexistent"), {"kind": "vhr.meso.dataset", "samples": samples})


def test_split_of_the_fast_and_default_evaluations():
    from vhr.commands import meso as mcli

    fast = mev.split_identities(_dataset(**mcli.FAST_DATA))
    assert (fast.train_seeds, fast.val_seeds, fast.test_seeds) == ((0, 1, 2, 3), (4,), (5, 6))
    full = mev.split_identities(_dataset(**mcli.FULL_DATA))
    assert full.train_seeds == tuple(range(10)) and full.val_seeds == (10, 11) and full.test_seeds == (12, 13, 14)
    assert full.held_out_validation and fast.held_out_validation
    two = mev.split_identities(_dataset(**mcli.FAST_DATA), validation=2)
    assert (two.train_seeds, two.val_seeds) == ((0, 1, 2), (3, 4))
    with pytest.raises(InputError, match="'validation' must be in \\[1, 4\\]"):
        mev.split_identities(_dataset(**mcli.FAST_DATA), validation=5)
    # one training identity: nothing to spare, the validation set is that identity, and says so
    one = mev.split_identities(_dataset(identities=2))
    assert one.val_seeds == one.train_seeds == (0,) and not one.held_out_validation
    # the view of a subset relabels its samples so that load_split reads them as one split
    view = mev._subset(_dataset(**mcli.FAST_DATA), fast.val_seeds)
    assert view.names("train") == ["id004_neutral", "id004_smile", "id004_brow-raise"] and view.names("test") == []


def test_darker_is_deeper_needs_each_identitys_own_neutral():
    val = {"seed": [4, 4], "expression": ["neutral", "smile"], "tex_in": [0, 1]}
    test = {"seed": [5, 6, 6], "expression": ["smile", "neutral", "smile"], "tex_in": [0, 1, 2]}
    assert mev.missing_neutrals(val, test) == [5]
    assert mev.missing_neutrals(val) == []


def test_best_baseline_is_chosen_on_validation_and_reported_on_test():
    def row(l1, pig):
        return {"l1_mm": l1, "l1_pigment_mm": pig}

    val = {"full": row(0.001, 0.001), "train_mean": row(0.010, 0.009), "zero": row(0.012, 0.007),
           "dark_is_deep": row(0.011, 0.008), "dark_is_deep_rms": row(0.02, 0.02)}
    best = mev.choose_best_baselines(val)
    assert best == {"l1": "train_mean", "l1_pigment": "zero", "l1_named": "train_mean"}        # full never counts as a baseline
    # on test zero would win overall: the key line still reports the baseline chosen on validation
    test = {"full": row(0.005, 0.004), "train_mean": row(0.0121, 0.0091), "zero": row(0.0120, 0.0070),
            "dark_is_deep": row(0.013, 0.009), "dark_is_deep_rms": row(0.02, 0.015)}
    assert mev.final_line(test, best) == ("l1_mm=0.0050 l1_best_baseline_mm=0.0121 l1_pigment_mm=0.0040 "
                                          "l1_pigment_darkdeep_rms_mm=0.0150 l1_pigment_best_baseline_mm=0.0070")
    assert list(mev.key_summary(test, best)) == list(mev.KEYS)
    # the median map, when it is the best, is the best baseline; the goal of issue 18's three stays reported
    med = mev.choose_best_baselines({**val, "train_median": row(0.009, 0.0085)})
    assert med == {"l1": "train_median", "l1_pigment": "zero", "l1_named": "train_mean"}
    with pytest.raises(InputError, match="val_summary"):
        mev.choose_best_baselines({"full": row(0.001, 0.001)})


def test_raking_light_shows_slopes():
    """Flat skin is mid grey; a slope facing the light (upper left) is brighter, one facing
    away darker; a slope of 0.05 (light 45 degrees off the slope's azimuth) shifts it by about 0.1."""
    flat = mrep.raking(np.zeros((16, 16)), 1.0)
    np.testing.assert_allclose(flat, 0.5, atol=1e-6)
    x = np.arange(32, dtype=np.float64)
    ramp = np.tile(0.05 * x, (32, 1))                     # rises towards +u: faces -u, the light's side
    r = mrep.raking(ramp, 1.0)
    assert r[16, 16] > 0.58 and mrep.raking(-ramp, 1.0)[16, 16] < 0.42


def test_pigment_bias_is_the_signed_error_on_pigment():
    gt = np.zeros((1, 4, 4), np.float32)
    pig = np.zeros((1, 4, 4), bool)
    pig[0, :2] = True
    pred = np.zeros((4, 4), np.float32)
    pred[:2] = -0.02                                       # pigment made 0.02 mm deep
    pred[2:] = 0.5                                         # off pigment: does not count
    b = mrep.pigment_bias({"m": [pred]}, {"total": gt, "pigment": pig})
    assert b["m"]["bias_mm"] == pytest.approx(-0.02) and b["m"]["l1_mm"] == pytest.approx(0.02)


def test_report_figures_show_every_expression():
    # three identities x three expressions (neutral, smile, brow-raise), in load_split's order
    seeds = [12, 12, 12, 13, 13, 13, 14, 14, 14]
    assert mrep.shown_samples(seeds, 3) == [0, 4, 8]            # id 12 neutral, 13 smile, 14 brow-raise
    assert sorted(mrep.shown_samples(seeds, 9)) == list(range(9))
    assert mrep.shown_samples([5, 5, 6], 3) == [0, 2, 1] and mrep.shown_samples([], 3) == []
