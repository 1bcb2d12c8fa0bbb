"""vhr.meso.metrics: the pooled L1 on wrinkle and flat texels, with and without a wrinkle mask."""

import numpy as np
import pytest

from vhr.meso.ceiling import wrinkle_masks
from vhr.meso.metrics import metrics, pool


@pytest.fixture
def np_rng():
    return np.random.default_rng(5)


def _split(np_rng, wrinkle: bool):
    n = 32
    total = np_rng.normal(0, 0.01, (2, n, n)).astype(np.float32)
    ev = np.ones((2, n, n), bool)
    ev[:, :4] = False
    d = {"total": total, "medium": total, "high": np.zeros_like(total), "eval": ev,
         "pigment": np.zeros_like(ev), "window": (0, 0, n)}
    if wrinkle:
        w = np.zeros_like(total)
        w[:, 10:14] = -0.2                       # a groove, deeper than the threshold
        w[:, 20, 5] = 0.005                      # too shallow to count
        d["wrinkle"] = wrinkle_masks(d, list(w))
    return d


def test_wrinkle_and_flat_texels_partition_the_l1(np_rng):
    d = _split(np_rng, True)
    pred = np.zeros((32, 32), np.float32)
    pred[10:14] = 1.0                            # wrong on the groove only
    p = pool([metrics(pred, d, i, 256, 0.5) for i in range(2)])
    assert p["wrinkle_texels"] == 2 * 4 * 32
    err = np.abs(pred - d["total"][0]), np.abs(pred - d["total"][1])
    wr = np.zeros((32, 32), bool)
    wr[10:14] = True
    flat = ~wr
    flat[:4] = False
    assert p["l1_wrinkle_mm"] == pytest.approx(np.mean([e[wr] for e in err]), rel=1e-6)
    assert p["l1_flat_mm"] == pytest.approx(np.mean([e[flat] for e in err]), rel=1e-6)
    assert p["l1_wrinkle_mm"] > 50 * p["l1_flat_mm"]


def test_without_a_wrinkle_mask_both_parts_are_empty(np_rng):
    d = _split(np_rng, False)
    p = pool([metrics(np.zeros((32, 32), np.float32), d, 0, 256, 0.5)])
    assert p["wrinkle_texels"] == 0 and p["l1_wrinkle_mm"] == 0 and p["l1_flat_mm"] == 0
    assert p["l1_mm"] > 0
