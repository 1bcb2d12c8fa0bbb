"""Seed 3.4.5: eyelid barrier (with finite-difference checks), pivot fit, rigid eyeball, pupil, median."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vhr.errors import InputError
from vhr.recon.eyes import (
    EyeConstraints,
    barrier,
    barrier_residual,
    eye_residuals,
    fit_eye_pivots,
    fit_eyeball,
    median3x3_in_mask,
    point_pupil,
)


def test_barrier_values_and_asymmetry():
    f, _ = barrier(np.array([0.012, 0.0125, 0.011, 0.013]), 0.012)   # b = 1.2 cm
    assert f[0] == 0.0
    assert np.isclose(f[1], 0.05 ** 2 * np.exp(-0.5))               # 0.5 mm outside, in cm
    assert np.isclose(f[2] / f[3], np.exp(2.0))                      # 1 mm inside vs 1 mm outside: e^2
    rho, _ = barrier_residual(np.array([0.0117, 0.013]), 0.012)
    assert np.allclose(rho ** 2, barrier(np.array([0.0117, 0.013]), 0.012)[0])


def test_barrier_gradients_match_finite_differences():
    a = np.linspace(0.008, 0.016, 41)
    b = 0.012
    h = 1e-7
    _, df = barrier(a, b)
    fd = (barrier(a + h, b)[0] - barrier(a - h, b)[0]) / (2 * h) * 0.01   # per cm
    assert np.abs(df - fd).max() < 1e-6 * max(1.0, np.abs(df).max())
    _, dr = barrier_residual(a, b)
    fdr = (barrier_residual(a + h, b)[0] - barrier_residual(a - h, b)[0]) / (2 * h) * 0.01
    assert np.abs(dr - fdr).max() < 1e-6


def make_eye(rng, pivot, n_socket=30, n_lid=40, r=0.0135):
    def on_sphere(n, radius, cap):
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        v[:, 2] = np.abs(v[:, 2]) * cap
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return pivot + radius[:, None] * v

    sock_r = rng.uniform(0.012, 0.014, n_socket)
    socket = on_sphere(n_socket, sock_r, -1.0)        # behind the eye
    lid = on_sphere(n_lid, np.full(n_lid, r), 1.0)
    return EyeConstraints(socket, sock_r, lid, np.full(n_lid, r))


def test_eye_residual_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    eyes = [make_eye(rng, np.array([0.032, 0.0, 0.0])), make_eye(rng, np.array([-0.032, 0.0, 0.0]))]
    p = np.array([[0.0325, 0.0004, -0.0003], [-0.0318, -0.0002, 0.0006]])
    _, J = eye_residuals(p, eyes)
    h = 1e-8
    Jfd = np.zeros_like(J)
    for k in range(6):
        dp = np.zeros(6)
        dp[k] = h
        Jfd[:, k] = (eye_residuals((p.ravel() + dp).reshape(2, 3), eyes)[0]
                     - eye_residuals((p.ravel() - dp).reshape(2, 3), eyes)[0]) / (2 * h)
    assert np.abs(J - Jfd).max() < 1e-5 * np.abs(J).max()


def test_fit_eye_pivots_recovers_pivots():
    rng = np.random.default_rng(1)
    true = np.array([[0.032, 0.001, -0.002], [-0.031, 0.0, -0.001]])
    eyes = [make_eye(rng, true[0]), make_eye(rng, true[1])]
    start = true + rng.uniform(-0.002, 0.002, true.shape)
    fit = fit_eye_pivots(start, eyes)
    assert fit.success
    assert np.abs(fit.pivots - true).max() < 2e-5
    assert np.abs(start - true).max() > 5e-4
    with pytest.raises(InputError, match="fit_eye_pivots\\(\\): 'initial_pivots'"):
        fit_eye_pivots(start[:1], eyes)


def test_rigid_eyeball_and_pupil_direction():
    rng = np.random.default_rng(2)
    eye = rng.normal(size=(50, 3)) * 0.012
    R = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    moved = eye @ R.T + np.array([0.001, 0.002, -0.001]) + rng.normal(scale=1e-5, size=eye.shape)
    T = fit_eyeball(eye, moved)
    assert np.abs(T.R - R).max() < 1e-3
    pivot = np.array([0.03, 0.0, 0.0])
    gaze = np.array([0.0, 0.2, 1.0])
    iris = pivot + 0.012 * gaze / np.linalg.norm(gaze) + rng.normal(scale=1e-3, size=(20, 3)) * np.array([1, 1, 0])
    rot = point_pupil(pivot, np.array([0, 0, 1.0]), iris)
    d = rot.apply(pivot + np.array([0, 0, 0.012])) - pivot
    target = iris.mean(0) - pivot
    assert np.linalg.norm(np.cross(d / np.linalg.norm(d), target / np.linalg.norm(target))) < 1e-9
    assert d @ target > 0
    assert np.allclose(rot.apply(pivot), pivot)


def test_update_eyes_points_the_pupil_at_the_iris_cues():
    """Sclera cues that hold no gaze (left in place) and iris cues of a turned eye: the placed
    eyeball looks where the iris went (seed 3.4.5's last step); without iris pointing
    (min_iris_cues=0) the rigid fit keeps most of the old gaze."""
    from vhr.recon.eyefit import EyeConfig, eye_model, iris_ids, update_eyes
    from vhr.recon.sequence import eye_directions
    from vhr.subject import make
    from vhr.subject.template import load_template

    tpl = load_template()
    human = make(0, "neutral", 64)
    rest = np.asarray(human.vertices, np.float64)
    piv = np.asarray(human.eye_pivots, np.float64)
    model = eye_model(rest, tpl.vertex_part, piv)
    turn = Rotation.from_euler("y", 15, degrees=True).as_matrix()
    targets = np.full_like(rest, np.nan)
    conf = np.zeros(len(rest))
    for e in range(2):
        targets[model.ids[e]] = rest[model.ids[e]]                       # the sclera: no motion
        iris = iris_ids()[e]
        targets[iris] = (rest[iris] - piv[e]) @ turn.T + piv[e]           # the iris: turned 15 degrees
        conf[model.ids[e]] = 1.0
    want = eye_directions(targets[None], piv[None])[0]
    for cfg, tol in ((EyeConfig(), 1.0), (EyeConfig(min_iris_cues=0), None)):
        X, P = update_eyes(model, rest, rest, targets, conf, cfg)
        err = np.degrees(np.arccos(np.clip((eye_directions(X[None], P[None])[0] * want).sum(-1), -1, 1)))
        if tol is None:
            assert err.min() > 5.0
        else:
            assert err.max() < tol
            for e in range(2):       # still rigid about the pivot
                d0 = np.linalg.norm(rest[model.ids[e]] - piv[e], axis=1)
                assert np.allclose(np.linalg.norm(X[model.ids[e]] - P[e], axis=1), d0, atol=1e-9)


def test_median3x3_only_inside_mask():
    img = np.zeros((20, 20), np.float32)
    img[5, 5] = 10.0                              # a specular spike inside the eye mask
    img[15, 15] = 10.0                            # outside: kept
    mask = np.zeros((20, 20), bool)
    mask[2:9, 2:9] = True
    out = median3x3_in_mask(img, mask)
    assert out[5, 5] == 0.0 and out[15, 15] == 10.0
    flow = np.zeros((20, 20, 2), np.float32)
    flow[5, 5] = (3.0, -3.0)
    assert np.abs(median3x3_in_mask(flow, mask)).max() == 0.0
