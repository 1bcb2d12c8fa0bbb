"""The soft threshold of the networks' residual, fitted on validation (vhr.meso.shrink)."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso import shrink


def test_soft_threshold():
    r = np.array([-0.03, -0.004, 0.0, 0.002, 0.01], np.float32)
    np.testing.assert_allclose(shrink.soft_threshold(r, 0.005), [-0.025, 0, 0, 0, 0.005], atol=1e-7)
    np.testing.assert_array_equal(shrink.soft_threshold(r, 0.0), r)


def _split(rng, n=3, side=32):
    prior = rng.normal(0, 0.02, (side, side)).astype(np.float32)
    total, ev = [], []
    for _ in range(n):
        r = np.zeros((side, side), np.float32)
        r[rng.random((side, side)) < 0.1] = -0.3                 # sparse deep folds on plain skin
        total.append(prior + r)
        ev.append(rng.random((side, side)) < 0.8)
    return prior, {"total": np.stack(total), "eval": np.stack(ev)}


def test_fit_shrink_removes_a_faint_residual_and_keeps_an_exact_one():
    rng = np.random.default_rng(0)
    prior, d = _split(rng)
    noisy = [t + rng.normal(0, 0.004, t.shape).astype(np.float32) for t in d["total"]]
    fit = shrink.fit_shrink(noisy, prior, d)
    assert fit.tau_mm > 0 and fit.l1_mm < 0.8 * fit.l1_raw_mm
    assert fit.l1_mm == min(fit.l1_grid_mm) and fit.l1_raw_mm == fit.l1_grid_mm[0]
    # the chosen L1 is the evaluation's: the mean over the eval texels of the shrunk predictions
    shr = shrink.shrink_predictions(noisy, prior, fit.tau_mm)
    err = np.concatenate([np.abs(p - t)[m] for p, t, m in zip(shr, d["total"], d["eval"])])
    assert err.mean() == pytest.approx(fit.l1_mm, rel=1e-5)
    exact = shrink.fit_shrink(list(d["total"]), prior, d)
    assert exact.tau_mm == 0.0 and exact.l1_mm == 0.0
    with pytest.raises(InputError, match="'preds' must be one prediction per sample"):
        shrink.fit_shrink(noisy[:2], prior, d)
    with pytest.raises(InputError, match="'grid' must be"):
        shrink.fit_shrink(noisy, prior, d, grid=(0.001, 0.002))


def test_model_applies_and_keeps_its_threshold(tmp_path):
    torch = pytest.importorskip("torch")
    from test_meso_pipeline import TINY
    from test_meso_seeds import _split as split

    from vhr.meso import train
    from vhr.meso.model import load_model

    torch.set_num_threads(1)
    data = split()
    path = tmp_path / "m.pt"
    train.train_model(data, path, TINY)
    m = load_model(path)
    assert m.shrink_mm == 0.0
    x = data["tex_in"][0]
    raw = m.predict(x)
    shrink.write_shrink(path, 0.01)
    m2 = load_model(path)
    assert m2.shrink_mm == 0.01
    np.testing.assert_allclose(m2.predict(x), m.prior + shrink.soft_threshold(raw - m.prior, 0.01), atol=1e-6)
    np.testing.assert_allclose(m2.with_shrink(0.0).predict(x), raw, atol=1e-6)
    with pytest.raises(InputError, match="'tau' must be >= 0"):
        shrink.write_shrink(path, -1.0)
