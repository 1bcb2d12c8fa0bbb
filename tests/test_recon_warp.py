"""Seed 3.4.1: hole filling, smooth warp fields, cv2.remap warps, flow and its concatenation."""

import cv2
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.recon.flow_pairs import textured_pair, varying_pair
from vhr.recon.warp import (
    compute_flow,
    concatenate,
    fill_holes,
    identity_field,
    smooth_warp_field,
    warp_image,
)


def affine_field(H, W, A):
    """(H, W, 2): pixel p -> A[:, :2] p + A[:, 2]."""
    f = identity_field(H, W).astype(np.float64)
    return (f @ A[:, :2].T + A[:, 2]).astype(np.float32)


def texture(size, rng, sigma=1.5):
    return cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), sigma)


A_TRUE = np.array([[0.97, 0.05, 4.0], [-0.04, 1.02, -3.0]])


def test_fill_holes_laplace_exact_on_affine_pushpull_close():
    rng = np.random.default_rng(0)
    f = affine_field(80, 90, A_TRUE)
    valid = rng.random((80, 90)) > 0.5
    valid[20:50, 30:70] = False
    valid[0] = valid[-1] = valid[:, 0] = valid[:, -1] = True
    lap = fill_holes(f, valid, "laplace")
    assert np.abs(lap - f).max() < 1e-3
    assert np.array_equal(lap[valid], f[valid])
    pp = fill_holes(f, valid, "push-pull")
    assert np.array_equal(pp[valid], f[valid])
    assert np.abs(pp - f)[~valid].mean() < 1.0 and np.isfinite(pp).all()
    with pytest.raises(InputError, match="fill_holes\\(\\): 'method'"):
        fill_holes(f, valid, "nearest")
    with pytest.raises(InputError, match="'valid'"):
        fill_holes(f, np.zeros((80, 90), bool))


def test_warp_image_matches_affine_warp():
    rng = np.random.default_rng(1)
    src = texture(96, rng)
    field = affine_field(96, 96, A_TRUE)
    out = warp_image(src, field)
    ref = cv2.warpAffine(src, A_TRUE.astype(np.float32), (96, 96), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    assert np.abs(out - ref)[4:-4, 4:-4].max() < 2e-3


def test_smooth_warp_field_recovers_affine_through_holes():
    f = affine_field(64, 64, A_TRUE)
    valid = np.zeros((64, 64), bool)
    valid[10:54, 12:50] = True                         # the "face"; background and a hole missing
    valid[25:35, 25:35] = False
    coords = np.where(valid[..., None], f, np.float32(-1e6))  # garbage where invalid
    sm = smooth_warp_field(coords, valid, blur_sigma_px=1.5)
    assert np.abs(sm - f)[valid].max() < 0.05
    assert np.isfinite(sm).all()


def test_dis_recovers_shift_within_0p2_px():
    cv2.setNumThreads(1)
    rng = np.random.default_rng(3)
    shift = (2.6, -1.3)
    i0, i1 = textured_pair(128, shift, rng)
    for method in ("dis", "deepflow"):
        f = compute_flow(i0, i1, method)[12:-12, 12:-12]
        err = np.hypot(f[..., 0] - shift[0], f[..., 1] - shift[1])
        assert err.mean() < 0.2, method
        assert np.percentile(err, 95) < 0.4, method


def test_dis_full_resolution_follows_fine_flow():
    """A flow varying over 32 px (1.5 px amplitude): DIS solved at full resolution (vhr's
    default ``finest_scale=0``) follows it, the MEDIUM preset's half resolution does not."""
    cv2.setNumThreads(1)
    tex, moved, u = varying_pair(192, 32.0, np.random.default_rng(0))   # moved(p + u) ~ tex(p)
    err = {}
    for fs in (0, None):
        f = compute_flow(tex, moved, "dis", finest_scale=fs)[16:-16, 16:-16]
        err[fs] = float(np.hypot(f[..., 0] - u[16:-16, 16:-16], f[..., 1]).mean())
    assert err[0] < 0.2 and err[0] < 0.5 * err[None], err
    with pytest.raises(InputError, match="finest_scale"):
        compute_flow(tex, moved, "dis", finest_scale=-1)


def test_concatenated_field_recovers_true_correspondence():
    """Mesh-based warp slightly wrong (1.5 px off, 1 % scale); flow fixes the rest."""
    cv2.setNumThreads(1)
    rng = np.random.default_rng(4)
    H = W = 128
    big = texture(200, rng)
    true_map = affine_field(H, W, A_TRUE) + 30.0            # view k pixel -> view l pixel
    img_k = warp_image(big, true_map)
    A_est = A_TRUE @ np.array([[1.01, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]) + np.array([[0, 0, 1.5], [0, 0, -0.8]])
    field = affine_field(H, W, A_est) + 30.0
    warped = warp_image(big, field)                         # view l made to look like view k
    before = np.hypot(*(field - true_map)[16:-16, 16:-16].transpose(2, 0, 1))
    flow = compute_flow(img_k, warped, "dis")
    full = concatenate(field, flow)
    err = np.hypot(*(full - true_map)[16:-16, 16:-16].transpose(2, 0, 1))
    assert before.mean() > 1.5
    assert err.mean() < 0.2


def test_biharmonic_fill_reproduces_affine_up_to_the_border():
    rng = np.random.default_rng(5)
    f = affine_field(60, 70, A_TRUE)
    valid = np.zeros((60, 70), bool)
    valid[15:45, 20:50] = rng.random((30, 30)) > 0.3
    full = fill_holes(f, valid, "biharmonic")
    assert np.abs(full - f).max() < 0.02
    banded = fill_holes(f, valid, "biharmonic", band_px=5)
    near = cv2.distanceTransform((~valid).astype(np.uint8), cv2.DIST_L2, 3) <= 5
    assert np.abs(banded - f)[near].max() < 0.02
    assert np.isfinite(banded).all()


def test_spd_solve_banded_and_sparse_lu_agree():
    """The fill's SPD solve: the banded Cholesky (reverse Cuthill-McKee order) and SuperLU
    (taken when the band would cost more than ``max_band_work``) give the same solution of a
    thin-plate system on a ring of unknowns, as the warp fields' border bands are."""
    import scipy.sparse as sp

    from vhr.recon.warp import _spd_solve

    rng = np.random.default_rng(3)
    H = W = 40
    yy, xx = np.mgrid[0:H, 0:W]
    r = np.hypot(yy - 20, xx - 20)
    ring = np.flatnonzero(((r > 10) & (r < 14)).ravel())
    n = len(ring)
    idx = -np.ones(H * W, int)
    idx[ring] = np.arange(n)
    rows = []
    for d in (1, W):        # second differences along x and y, wherever all three pixels are unknown
        a, b, c = ring - d, ring, ring + d
        ok = (a >= 0) & (c < H * W) & (idx[np.clip(a, 0, H * W - 1)] >= 0) & (idx[np.clip(c, 0, H * W - 1)] >= 0)
        for p, q, s in zip(a[ok], b[ok], c[ok]):
            rows.append([idx[p], idx[q], idx[s]])
    A = sp.lil_matrix((len(rows), n))
    for i, (p, q, s) in enumerate(rows):
        A[i, p], A[i, q], A[i, s] = 1.0, -2.0, 1.0
    A = A.tocsr()
    M = (A.T @ A + 1e-3 * sp.identity(n)).tocsr()
    rhs = rng.normal(size=(n, 2))
    banded = _spd_solve(M, rhs)
    lu = _spd_solve(M, rhs, max_band_work=0)
    assert np.allclose(M @ banded, rhs, atol=1e-9) and np.allclose(M @ lu, rhs, atol=1e-9)
    assert np.allclose(banded, lu, rtol=1e-9, atol=1e-9)
