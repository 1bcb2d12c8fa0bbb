"""Image quilting (Efros & Freeman 2001) for the super-resolved patches of seed 4.5."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso import quilting as q


@pytest.fixture
def np_rng():
    return np.random.default_rng(7)


def _zigzag(h, w, np_rng):
    """A random 8-connected top-to-bottom path inside [0, w)."""
    p = [int(w // 2)]
    for _ in range(h - 1):
        p.append(int(np.clip(p[-1] + np_rng.integers(-1, 2), 0, w - 1)))
    return np.array(p)


def test_dp_recovers_the_only_zero_cost_path(np_rng):
    h, w = 40, 9
    path = _zigzag(h, w, np_rng)
    err = np_rng.uniform(0.5, 1.0, (h, w))
    err[np.arange(h), path] = 0.0
    np.testing.assert_array_equal(q.min_vertical_seam(err), path)
    np.testing.assert_array_equal(q.min_horizontal_seam(err.T), path)
    # against brute force on a tiny surface: the DP cost is the minimum over all paths
    e = np_rng.uniform(0, 1, (5, 4))
    best = min(sum(e[i, c] for i, c in enumerate(cs)) for cs in np.ndindex(*(4,) * 5)
               if all(abs(cs[i + 1] - cs[i]) <= 1 for i in range(4)))
    s = q.min_vertical_seam(e)
    assert np.all(np.abs(np.diff(s)) <= 1)
    assert abs(e[np.arange(5), s].sum() - best) < 1e-12


def _two_patches(np_rng, P=16, ov=6):
    """Left patch A and right patch B whose overlap agrees except in one column."""
    img = np_rng.standard_normal((P, 2 * P - ov)).astype(np.float32)
    a = img[:, :P].copy()
    b = img[:, P - ov:].copy()
    return img, a, b


def test_known_seam_avoids_the_differing_column(np_rng):
    P, ov, bad = 16, 6, 2
    img, a, b = _two_patches(np_rng, P, ov)
    b[:, bad] += 5.0     # overlap column 2 disagrees, the others agree exactly
    r = q.quilt(np.stack([a, b])[None], np.array([0]), np.array([0, P - ov]), (P, 2 * P - ov))
    seam = r.seams_v[(0, 1)]
    assert r.error == 0.0                     # the cut runs where the error is zero
    assert not np.any(seam == bad)
    # left of the cut comes from A, from the cut on from B
    for y in range(P):
        xs = P - ov + seam[y]
        np.testing.assert_array_equal(r.image[y, :xs], img[y, :xs])
        np.testing.assert_array_equal(r.image[y, xs:], b[y, seam[y]:])
    # with the zero-error path as the only one, the seam is exactly that path
    img, a, b = _two_patches(np_rng, P, ov)
    path = _zigzag(P, ov, np_rng)
    noise = np_rng.uniform(0.5, 1.0, (P, ov)).astype(np.float32)
    noise[np.arange(P), path] = 0.0
    b[:, :ov] += noise
    r = q.quilt(np.stack([a, b])[None], np.array([0]), np.array([0, P - ov]), (P, 2 * P - ov))
    np.testing.assert_array_equal(r.seams_v[(0, 1)], path)
    assert r.error == 0.0
    # the same seen vertically: a horizontal cut
    rt = q.quilt(np.stack([a.T, b.T])[:, None], np.array([0, P - ov]), np.array([0]), (2 * P - ov, P))
    np.testing.assert_array_equal(rt.seams_h[(1, 0)], path)
    np.testing.assert_array_equal(rt.image, r.image.T)


@pytest.mark.parametrize("shape,P,ov", [((64, 80), 16, 4), ((37, 50), 12, 5), ((96, 96), 32, 20)])
def test_patches_of_one_image_reconstruct_it_exactly(np_rng, shape, P, ov):
    img = np_rng.standard_normal(shape).astype(np.float32)
    patches, ys, xs = q.cut_patches(img, P, ov)
    r = q.quilt(patches, ys, xs, shape)
    np.testing.assert_array_equal(r.image, img)
    assert r.error == 0.0
    assert len(r.seams_v) == len(ys) * (len(xs) - 1) and len(r.seams_h) == (len(ys) - 1) * len(xs)


def _reference_quilt(patches, ys, xs, shape):
    """Plain raster-order Efros-Freeman, one patch at a time."""
    ny, nx, P, _ = patches.shape
    out = np.zeros(shape, np.float32)
    for i in range(ny):
        for j in range(nx):
            y0, x0 = ys[i], xs[j]
            new, old = patches[i, j], out[y0:y0 + P, x0:x0 + P]
            m = np.ones((P, P), bool)
            if j:
                ow = xs[j - 1] + P - x0
                s = q.min_vertical_seam((new[:, :ow].astype(np.float64) - old[:, :ow]) ** 2)
                for y in range(P):
                    m[y, :s[y]] = False
            if i:
                oh = ys[i - 1] + P - y0
                s = q.min_horizontal_seam((new[:oh].astype(np.float64) - old[:oh]) ** 2)
                for x in range(P):
                    m[:s[x], x] = False
            old[m] = new[m]
    return out


def test_batched_waves_equal_raster_order(np_rng):
    img = np_rng.standard_normal((72, 72)).astype(np.float32)
    patches, ys, xs = q.cut_patches(img, 24, 8)
    noisy = patches + 0.3 * np_rng.standard_normal(patches.shape).astype(np.float32)
    r = q.quilt(noisy, ys, xs, img.shape)
    assert r.error > 0
    np.testing.assert_array_equal(r.image, _reference_quilt(noisy, ys, xs, img.shape))
    # every output texel comes from one of the patches covering it (no blending)
    for y in range(0, 72, 5):
        for x in range(0, 72, 5):
            cands = [noisy[i, j, y - ys[i], x - xs[j]] for i in range(len(ys)) for j in range(len(xs))
                     if 0 <= y - ys[i] < 24 and 0 <= x - xs[j] < 24]
            assert r.image[y, x] in cands
    # the vertical cuts alone cost less than straight cuts would on average (the overlap's
    # total error over its 8 columns)
    rr = np.arange(8, 24)  # below the top overlap of the last patch row: the cut texels are the new patch's
    assert sum(float(((noisy[i, j][rr, s[rr]] - r.image[ys[i] + rr, xs[j] + s[rr]]) ** 2).sum())
               for (i, j), s in r.seams_v.items() if i == len(ys) - 1) == 0.0
    cut_v = sum(float(((noisy[i, j][np.arange(24), s] - noisy[i, j - 1][np.arange(24), 16 + s]) ** 2).sum())
                for (i, j), s in r.seams_v.items() if i == 0)
    assert cut_v < sum(((noisy[i, j][:, :8] - noisy[i, j - 1][:, -8:]) ** 2).sum()
                        for i in range(1) for j in range(1, len(xs))) / 8


def test_grid_and_errors():
    np.testing.assert_array_equal(q.grid_origins(1024, 64, 16), np.arange(0, 961, 48))
    np.testing.assert_array_equal(q.grid_origins(100, 64, 16), [0, 36])
    with pytest.raises(InputError, match="'overlap' must be in \\[0, 64\\)"):
        q.grid_origins(100, 64, 64)
    with pytest.raises(InputError, match="'xs' must be increasing origins"):
        q.quilt(np.zeros((1, 2, 8, 8)), [0], [0, 9], (8, 17))
