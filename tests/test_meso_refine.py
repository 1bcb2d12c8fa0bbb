"""vhr.meso.refine: the torch normal map, its gradient, and the dr.wrap render refinement."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import vhr.subject as vs  # noqa: E402
from vhr.errors import InputError  # noqa: E402
from vhr.meso import refine as R  # noqa: E402
from vhr.subject.skin import normal_map  # noqa: E402

RES = 64


def test_normal_map_torch_is_the_subjects_normal_map():
    s = vs.make(2, "smile", RES)
    fr = R._AtlasFrame(RES)
    got = R.normal_map_torch(torch.tensor(s.displacement_mm), fr).numpy()
    np.testing.assert_allclose(got, normal_map(s.displacement_mm), atol=2e-6)


def test_normal_map_torch_gradient_matches_finite_differences():
    fr = R._AtlasFrame(RES)
    rng = np.random.default_rng(0)
    base = torch.tensor(rng.normal(0, 0.05, (RES, RES)), dtype=torch.float64)
    w = torch.tensor(rng.normal(size=(RES, RES, 3)), dtype=torch.float64)
    r, c = np.argwhere(fr.mask)[len(np.argwhere(fr.mask)) // 2]

    def f(patch):
        d = base.clone()
        d[r:r + 3, c:c + 3] = d[r:r + 3, c:c + 3] + patch
        return (R.normal_map_torch(d, fr) * w).sum()

    p = torch.zeros((3, 3), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (p,), eps=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def small_case():
    from vhr.stage.presets import load_rig

    s = vs.make(4, "smile", RES)
    cams = [load_rig("mvs-12", width=48)[i] for i in (2, 3)]
    imgs = R.render_targets(s, cams, spp=4)
    return s, cams, imgs


def test_refine_changes_only_the_window_and_sees_the_exact_map(small_case):
    s, cams, imgs = small_case
    gt = s.displacement_mm
    yy = np.mgrid[0:RES, 0:RES][0]
    wrong = (gt + 3.0 * np.sin(yy * 0.3)).astype(np.float32)   # broad false ridges, slopes ~0.2 rad
    win = (10, 12, 20)
    res = R.refine_displacement(s, wrong, cams, imgs, window=win, reference=gt, show_progress=False,
                                config=R.RefineConfig(iterations=2, spp=8, views_per_iter=1, coarse=4))
    d = res.displacement_mm
    assert d.shape == gt.shape and np.isfinite(d).all() and res.losses.shape == (2,)
    inside = np.zeros_like(gt, bool)
    inside[10:30, 12:32] = True
    np.testing.assert_array_equal(d[~inside], wrong[~inside])
    assert np.abs(d[inside] - wrong[inside]).max() > 0       # the dr.wrap gradient reached torch
    assert res.loss_reference < res.loss_start               # the loss prefers the exact map


def test_refine_bad_input(small_case):
    s, cams, imgs = small_case
    with pytest.raises(InputError, match="'disp0_mm'"):
        R.refine_displacement(s, np.zeros((8, 8)), cams, imgs, show_progress=False)
    with pytest.raises(InputError, match="'images'"):
        R.refine_displacement(s, np.zeros((RES, RES)), cams, imgs[:1], show_progress=False)
    with pytest.raises(InputError, match="'coarse'"):
        R.RefineConfig(coarse=0)
