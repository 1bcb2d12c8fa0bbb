"""Seed 3.4.2 eq 3.1/3.2 and 3.3.1: closed-form ray intersection, cue triangulation, robust DLT."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from vhr.errors import InputError
from vhr.recon.triangulation import (
    CuePair,
    gamma_schedule,
    intersect_rays,
    triangulate_cues,
    triangulate_dlt,
    triangulate_robust,
)
from vhr.stage.camera import Camera


def rig(n=8, radius=1.0, size=256):
    cams = []
    for i, a in enumerate(np.linspace(-70, 70, n)):
        t = np.radians(a)
        eye = radius * np.array([np.sin(t), 0.1 * np.cos(3 * t), np.cos(t)])
        cams.append(Camera.look_at(f"cam{i:02d}", eye, (0, 0, 0), width=size, height=size, fov_deg=30))
    return cams


def test_intersect_rays_matches_least_squares():
    rng = np.random.default_rng(1)
    N, R = 20, 5
    org = rng.normal(size=(N, R, 3))
    D = rng.normal(size=(N, R, 3))
    W = rng.uniform(0.1, 2.0, size=(N, R))
    res = intersect_rays(org, D, W)
    assert res.valid.all()
    d = D / np.linalg.norm(D, axis=2, keepdims=True)
    for n in range(N):
        def resid(x, n=n):
            v = x - org[n]
            perp = v - (v * d[n]).sum(1, keepdims=True) * d[n]
            return (np.sqrt(W[n])[:, None] * perp).ravel()
        ref = least_squares(resid, np.zeros(3), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15).x
        assert np.abs(res.points[n] - ref).max() < 1e-7
        # the stacked linear system sqrt(w) D_r x = sqrt(w) D_r c_r, solved by lstsq
        P = np.eye(3) - d[n][:, :, None] * d[n][:, None, :]
        A = (np.sqrt(W[n])[:, None, None] * P).reshape(-1, 3)
        b = (np.sqrt(W[n])[:, None] * np.einsum("rij,rj->ri", P, org[n])).ravel()
        assert np.abs(res.points[n] - np.linalg.lstsq(A, b, rcond=None)[0]).max() < 1e-10


def test_intersect_rays_degenerate_and_errors():
    org = np.zeros((2, 2, 3))
    D = np.array([[[0, 0, 1.0], [0, 0, 2.0]], [[1, 0, 0], [0, 1, 0]]])
    res = intersect_rays(org, D, np.array([[1.0, 1.0], [0.0, 0.0]]))
    assert not res.valid.any() and np.isnan(res.points).all()
    with pytest.raises(InputError, match="intersect_rays\\(\\): 'weights'"):
        intersect_rays(org, D, -np.ones((2, 2)))


def test_cue_triangulation_recovers_points_and_balances_gamma():
    rng = np.random.default_rng(2)
    cams = rig(4)
    X = rng.uniform(-0.1, 0.1, size=(50, 3))
    Y = X + np.array([0.01, 0.0, 0.0])       # a second, wrong answer from the reference cues
    stereo = [CuePair(0, 1, cams[0].project(X), cams[1].project(X), np.ones(50)),
              CuePair(2, 3, cams[2].project(X), cams[3].project(X), np.full(50, 0.5))]
    ref = [CuePair(1, 2, cams[1].project(Y), cams[2].project(Y), np.ones(50))]
    out = triangulate_cues(cams, stereo, ref, gamma=1.0)
    assert np.abs(out.points - X).max() < 1e-9
    assert np.allclose(out.weight, 1.0 + 0.25)
    out0 = triangulate_cues(cams, stereo, ref, gamma=0.0)
    assert np.abs(out0.points - Y).max() < 1e-9
    mid = triangulate_cues(cams, stereo, ref, gamma=0.5).points
    assert 0.001 < np.abs(mid - X).max() < 0.009
    # a NaN pixel (flow left the image) drops that cue only
    bad = CuePair(0, 1, np.full((50, 2), np.nan), cams[1].project(X), np.ones(50))
    out2 = triangulate_cues(cams, [bad] + stereo[1:], [], gamma=1.0)
    assert np.abs(out2.points - X).max() < 1e-9


def test_robust_triangulation_rejects_outliers():
    rng = np.random.default_rng(3)
    cams = rig(8)
    X = rng.uniform(-0.08, 0.08, size=(68, 3))
    px = np.stack([c.project(X) for c in cams]) + rng.normal(scale=0.5, size=(8, 68, 2))
    out_mask = rng.random((8, 68)) < 0.2
    px[out_mask] += rng.uniform(15, 40, size=(int(out_mask.sum()), 2)) * rng.choice([-1, 1], size=(int(out_mask.sum()), 2))
    px[0, :5] = np.nan                                   # missed detections
    naive = triangulate_dlt(cams, px)
    robust = triangulate_robust(cams, px, threshold_px=3.0)
    err_naive = np.linalg.norm(naive - X, axis=1)
    err_robust = np.linalg.norm(robust.points - X, axis=1)
    assert np.median(err_naive) > 3e-3
    # 1 px is 2.1 mm at 1 m here; 0.5 px detection noise
    assert err_robust.max() < 3e-3 and np.median(err_robust) < 1e-3
    assert np.median(err_robust) < 0.25 * np.median(err_naive)
    truly_in = ~out_mask & np.isfinite(px).all(2)
    assert (robust.inliers <= truly_in).mean() > 0.98      # outliers are flagged
    assert robust.inliers[truly_in].mean() > 0.95


def test_gamma_schedule():
    assert np.allclose(gamma_schedule(5), [0, 0.25, 0.5, 0.75, 1.0])
    with pytest.raises(InputError, match="gamma_schedule\\(\\): 'iterations'"):
        gamma_schedule(0)
