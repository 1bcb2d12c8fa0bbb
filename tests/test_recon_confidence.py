"""Seed 3.4.2 flow confidences: round trip, epipolar, matching, visibility, (n . d)^2, 20 deg skip."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vhr.errors import InputError
from vhr.recon.confidence import (
    epipolar_confidence,
    epipolar_distance,
    facing_factor,
    matching_confidence,
    ray_distance,
    reference_confidence,
    relative_head_rotation_deg,
    round_trip_confidence,
    round_trip_error,
    should_flow,
    stereo_confidence,
    visibility_from_depth,
)
from vhr.stage.camera import Camera


def const_flow(H, W, du, dv):
    f = np.zeros((H, W, 2), np.float32)
    f[..., 0], f[..., 1] = du, dv
    return f


def test_round_trip_exact_inverse_and_known_error():
    fk = const_flow(32, 40, 2.5, -1.0)
    assert np.abs(round_trip_error(fk, -fk)[4:-4, 4:-4]).max() < 1e-5
    c = round_trip_confidence(fk, -fk + np.float32(0.3))       # back flow off by 0.3 px in x and y
    expected = np.exp(-20.0 * (0.3 ** 2 + 0.3 ** 2))
    assert np.allclose(c[4:-4, 4:-4], expected, rtol=1e-4)
    c2 = round_trip_confidence(fk, -fk + np.float32(0.3), kappa=20.0, unit_px=2.0)
    assert np.allclose(c2[4:-4, 4:-4], np.exp(-20.0 * 0.18 / 4.0), rtol=1e-4)


def test_ray_distance_and_epipolar_confidence():
    o1 = np.array([[0.0, 0, 0]])
    d1 = np.array([[1.0, 0, 0]])
    o2 = np.array([[2.0, 1, 0.003]])
    d2 = np.array([[0.0, -1, 0]])
    assert np.isclose(ray_distance(o1, d1, o2, d2)[0], 0.003)
    # the lines meet at (-1, 0, 0), behind ray 1's origin: the rays are 1 apart, not 0
    assert np.isclose(ray_distance(o1, d1, np.array([[-1.0, 1, 0]]), d2)[0], 1.0)
    # parallel rays
    assert np.isclose(ray_distance(o1, d1, np.array([[0.0, 0.002, 0]]), d1)[0], 0.002)
    # lambda = 500 per cm^2: 1 mm -> exp(-5)
    assert np.isclose(epipolar_confidence(np.array([0.001]))[0], np.exp(-5.0))
    assert np.isclose(epipolar_confidence(np.array([0.001]), unit_m=1.0)[0], np.exp(-500e-6))


def test_epipolar_distance_zero_for_true_match_positive_for_offset():
    ca = Camera.look_at("a", (0.3, 0, 1), (0, 0, 0), width=128, height=128, fov_deg=30)
    cb = Camera.look_at("b", (-0.3, 0.05, 1), (0, 0, 0), width=128, height=128, fov_deg=30)
    X = np.random.default_rng(0).uniform(-0.05, 0.05, (10, 3))
    d0 = epipolar_distance(ca, cb, ca.project(X), cb.project(X))
    assert d0.max() < 1e-9
    off = cb.project(X) + np.array([0.0, 3.0])        # move across the (roughly horizontal) epipolar line
    assert epipolar_distance(ca, cb, ca.project(X), off).min() > 1e-3


def test_matching_confidence_high_for_true_flow_low_for_wrong():
    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 1.2)
    b = np.roll(a, 3, axis=1) * 1.7 + 0.2                    # shifted, different exposure
    good = matching_confidence(a, b, const_flow(64, 64, 3, 0))[8:-8, 8:-8]
    bad = matching_confidence(a, b, const_flow(64, 64, -2, 1))[8:-8, 8:-8]
    assert good.min() > 0.99
    assert bad.mean() < 0.3
    flat = matching_confidence(np.ones((16, 16)), np.ones((16, 16)), const_flow(16, 16, 0, 0))
    assert flat.max() == 0.0


def test_visibility_and_facing_factor():
    cam = Camera.look_at("c", (0, 0, 1), (0, 0, 0), width=64, height=64, fov_deg=40)
    pts = np.array([[0, 0, 0.0], [0, 0, -0.2], [0.01, 0, 0], [5, 0, 0]])
    depth = np.full((64, 64), np.inf)
    depth[28:36, 28:36] = 1.0                                 # a surface at z = 1 (the first point)
    vis = visibility_from_depth(cam, pts, depth)
    assert vis.tolist() == [True, False, True, False]
    n = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0], [0, 0, 1.0]])
    f = facing_factor(cam, pts, n, vis)
    assert np.isclose(f[0], 1.0) and f[1] == 0 and f[2] == 0 and f[3] == 0
    tilted = facing_factor(cam, pts[:1], np.array([[0, np.sin(0.5), np.cos(0.5)]]))
    assert np.isclose(tilted[0], np.cos(0.5) ** 2)
    with pytest.raises(InputError, match="visibility_from_depth\\(\\): 'depth'"):
        visibility_from_depth(cam, pts, np.ones((3, 3)))


def test_skip_pairs_beyond_20_degrees():
    rng = np.random.default_rng(1)
    head = rng.normal(size=(100, 3)) * 0.1
    for deg, expect in ((10.0, True), (19.5, True), (20.5, False), (40.0, False)):
        R = Rotation.from_rotvec(np.radians(deg) * np.array([0, 1.0, 0])).as_matrix()
        other = head @ R.T + np.array([0.1, 0, 0.5])
        assert np.isclose(relative_head_rotation_deg(head, other), deg, atol=1e-6)
        assert should_flow(head, other) is expect


def test_stereo_confidence_combines_factors():
    ca = Camera.look_at("a", (0.2, 0, 1), (0, 0, 0), width=96, height=96, fov_deg=30)
    cb = Camera.look_at("b", (-0.2, 0, 1), (0, 0, 0), width=96, height=96, fov_deg=30)
    X = np.array([[0.0, 0.0, 0.0]])
    pk, pl = ca.project(X), cb.project(X)
    d = (pl - pk)[0]
    f = const_flow(96, 96, d[0], d[1])
    p_l, s = stereo_confidence(ca, cb, pk, f, -f, facing_k=np.array([0.5]))
    assert np.abs(p_l - pl).max() < 1e-3
    assert np.isclose(s[0], 0.5, rtol=1e-3)


def test_reference_confidence_round_trip_and_facing():
    f = const_flow(48, 48, 1.5, 2.0)
    q = np.array([[20.0, 20.0], [10.0, 30.0]])
    p_k, r = reference_confidence(q, f, -f, facing_j=np.array([1.0, 0.25]))
    assert np.abs(p_k - (q + [1.5, 2.0])).max() < 1e-5
    assert np.allclose(r, [1.0, 0.25], atol=1e-5)
    _, r_bad = reference_confidence(q, f, -f + np.float32(0.5))
    assert np.allclose(r_bad, np.exp(-20.0 * 0.5), rtol=1e-4)
