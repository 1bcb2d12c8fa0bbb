"""Sequence scores (issue 16's evaluation): pose errors up to the fixed head-frame transform,
eye-pivot drift, added jitter, correspondence drift and the last line."""

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vhr.errors import InputError
from vhr.recon.sequence_metrics import (
    LINE_KEYS,
    SequenceScore,
    consistency_errors_mm,
    correspondence_errors_mm,
    drift_per_100,
    drift_stderr_per_100,
    fixed_transform,
    format_line,
    jitter_mm,
    mesh_rotation_error_deg,
    pivot_drift_mm,
    pivot_errors_mm,
    pose_errors,
    second_difference_mm,
)


@pytest.fixture
def trajectory():
    rng = np.random.default_rng(0)
    n = 30
    R = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.05, size=(n, 3)), 0)).as_matrix()
    T = np.cumsum(rng.normal(scale=0.005, size=(n, 3)), 0)
    return R, T


def test_identical_trajectories_score_zero(trajectory):
    R, T = trajectory
    e = pose_errors(R, T, R, T)
    assert e.rotation_deg.max() < 1e-6 and e.translation_mm.max() < 1e-9
    X = np.random.default_rng(1).normal(scale=0.1, size=(30, 50, 3))
    assert jitter_mm(X, X) == 0 and correspondence_errors_mm(X, X).max() == 0
    P = np.einsum("nij,kj->nki", R, [[0.03, 0.0, 0.0], [-0.03, 0.0, 0.0]]) + T[:, None]
    assert pivot_drift_mm(P, R, T) < 1e-9 and pivot_errors_mm(P, P).max() == 0


def test_fixed_head_frame_transform_is_removed(trajectory):
    R, T = trajectory
    Q = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    q = np.array([0.01, -0.02, 0.05])
    # the estimate's head frame h_est relates to the true one by h_true = Q h_est + q
    Re, Te = R @ Q, T + np.einsum("nij,j->ni", R, q)
    fx = fixed_transform(Re, Te, R, T)
    assert np.abs(fx.R - Q).max() < 1e-9 and np.abs(fx.t - q).max() < 1e-12
    e = pose_errors(Re, Te, R, T)
    assert e.rotation_deg.max() < 1e-6 and e.translation_mm.max() < 1e-6
    # a per-frame perturbation of known size is measured on top of it
    d = np.radians(0.5)
    Rp = Re.copy()
    Rp[::2] = Rp[::2] @ Rotation.from_rotvec([0, 0, d]).as_matrix()
    Rp[1::2] = Rp[1::2] @ Rotation.from_rotvec([0, 0, -d]).as_matrix()
    Tp = Te + np.array([0.002, 0, 0]) * np.where(np.arange(30) % 2, 1, -1)[:, None]
    e = pose_errors(Rp, Tp, R, T)
    assert np.allclose(e.rotation_deg, 0.5, atol=1e-6) and np.allclose(e.translation_mm, 2.0, atol=0.01)
    # a pivot fixed to the skull does not drift; one that follows noise does
    piv = np.einsum("nij,kj->nki", R, [[0.03, 0.01, 0.0], [-0.03, 0.01, 0.0]]) + T[:, None]
    noise = np.random.default_rng(2).normal(scale=0.001, size=piv.shape)
    assert 1.2 < pivot_drift_mm(piv + noise, R, T) < 2.2
    assert abs(pivot_errors_mm(piv + noise, piv).mean() - 1.6) < 0.3


def test_jitter_measures_added_sizzling():
    rng = np.random.default_rng(3)
    t = np.arange(40)[:, None, None]
    gt = rng.normal(scale=0.05, size=(1, 100, 3)) + 0.01 * np.sin(t / 3.0) * rng.normal(size=(1, 100, 3))
    assert jitter_mm(gt + 0.002, gt) < 1e-12                                   # constant error: no jitter
    assert jitter_mm(gt + 0.0001 * t, gt) < 1e-9                               # linear drift: no jitter
    noisy = gt + rng.normal(scale=0.001, size=gt.shape)
    # |dd n| for n ~ N(0, s^2 I3): s sqrt(6) * E|chi_3| = s sqrt(6) * 1.596
    assert abs(jitter_mm(noisy, gt) - 1.0 * np.sqrt(6) * 1.596) < 0.1
    assert second_difference_mm(noisy) > second_difference_mm(gt)
    assert jitter_mm(noisy, gt, ids=np.arange(10)) > 0
    with pytest.raises(InputError, match=r"jitter_mm\(\): 'est' must be the shape of gt"):
        jitter_mm(noisy[:, :5], gt)
    with pytest.raises(InputError, match=r"jitter_mm\(\): 'gt' must be an \(N >= 3"):
        jitter_mm(noisy[:2], gt[:2])


def test_linear_drift_gives_its_slope():
    rng = np.random.default_rng(4)
    n = 120
    gt = rng.normal(scale=0.05, size=(n, 80, 3))
    drift = 0.0005 * np.arange(n)[:, None, None] / 100.0 * np.array([1.0, 0, 0])   # 0.5 mm per 100 frames
    series = correspondence_errors_mm(gt + 0.001 * np.array([0, 1.0, 0]) + drift, gt)
    assert np.allclose(series, np.sqrt(1.0 + (0.5 * np.arange(n) / 100) ** 2), atol=1e-9)
    assert abs(drift_per_100(2.0 + 0.3 * np.arange(n)) - 30.0) < 1e-9
    assert abs(drift_per_100([1.0, 1.5, 2.0], frames=[0, 50, 100]) - 1.0) < 1e-12
    assert abs(drift_per_100(np.full(n, 1.3))) < 1e-12
    with pytest.raises(InputError, match=r"drift_per_100\(\): 'series' must be at least 2 frames, got 1"):
        drift_per_100([1.0])


def test_drift_standard_error_matches_scipy_and_covers_the_true_slope():
    """The slope's standard error is scipy.stats.linregress's (times 100), zero on a line, NaN
    for two frames; over noisy series with a known slope, about 95 % of the 2-sigma intervals
    hold the truth."""
    from scipy import stats

    rng = np.random.default_rng(8)
    x = np.arange(0, 40, 4.0) + 2
    y = 3.0 + 0.01 * x + rng.normal(0, 0.2, len(x))
    assert abs(drift_stderr_per_100(y, frames=x) - 100 * stats.linregress(x, y).stderr) < 1e-10
    assert drift_stderr_per_100(1.0 + 0.2 * x, frames=x) < 1e-9
    assert np.isnan(drift_stderr_per_100([1.0, 2.0]))
    hits = 0
    for _ in range(400):
        y = 3.0 + 0.01 * x + rng.normal(0, 0.2, len(x))
        hits += abs(drift_per_100(y, frames=x) - 1.0) <= 2 * drift_stderr_per_100(y, frames=x)
    assert 0.88 < hits / 400 < 0.99


def test_format_line_is_exact():
    s = SequenceScore(0.0123456, 0.25, 0.5, 0.1, 0.45, 0.9, -0.01, 0.8, 33.3333, pivot_drift_mm=0.2)
    line = format_line(s)
    assert line == ("rot_err_deg=0.01235 rot_err_procrustes_deg=0.25 trans_err_mm=0.5 jitter_mm=0.1 "
                    "jitter_phase2_mm=0.45 corr_err_mm=0.9 drift_mm_per_100=-0.01 drift_tracking_mm_per_100=0.8 "
                    "seconds_per_frame=33.33")
    assert [kv.split("=")[0] for kv in line.split()] == list(LINE_KEYS)
    assert re.fullmatch(r"(\w+=\S+ ){8}\w+=\S+", line) and s.line() == line
    assert s.to_dict()["pivot_drift_mm"] == 0.2
    with pytest.raises(InputError, match=r"format_line\(\): 'score' must be a SequenceScore"):
        format_line({"rot_err_deg": 1})


def test_mesh_rotation_error_recovers_the_rotations_the_meshes_carry(trajectory):
    R, T = trajectory
    rng = np.random.default_rng(1)
    head = rng.normal(scale=0.05, size=(120, 3))
    gt = np.einsum("nij,vj->nvi", R, head) + T[:, None]
    w = np.ones(len(head))
    assert mesh_rotation_error_deg(gt, gt, R, T, w).max() < 1e-9
    # estimates whose head-frame shape is turned by a fixed 2 degrees (removed) and a known
    # per-frame turn (kept), and shifted (a translation does not count)
    fixed = Rotation.from_rotvec([np.radians(2.0), 0.0, 0.0]).as_matrix()
    turn = rng.normal(scale=np.radians(0.4), size=(len(R), 3))
    Q = np.stack([Rotation.from_rotvec(v).as_matrix() @ fixed for v in turn])
    est = np.einsum("nij,njk,vk->nvi", R, Q, head) + T[:, None] + 0.004
    got = mesh_rotation_error_deg(est, gt, R, T, w)
    want = pose_errors(np.einsum("nij,njk->nik", R, Q), T, R, T).rotation_deg
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert 0.1 < got.mean() < 1.0
    # zero-weight vertices do not count: noise there changes nothing
    w[:20] = 0.0
    noisy = est.copy()
    noisy[:, :20] += rng.normal(scale=0.01, size=(len(R), 20, 3))
    np.testing.assert_allclose(mesh_rotation_error_deg(noisy, gt, R, T, w), want, atol=1e-9)
    with pytest.raises(InputError, match=r"mesh_rotation_error_deg\(\): 'weights'"):
        mesh_rotation_error_deg(est, gt, R, T, np.zeros(len(head)))


def test_bad_pose_inputs(trajectory):
    R, T = trajectory
    with pytest.raises(InputError, match=r"fixed_transform\(\): 'rotations' must be 30 rotations"):
        pose_errors(R[:5], T[:5], R, T)
    with pytest.raises(InputError, match=r"fixed_transform\(\): 'true_rotations' must be proper rotation"):
        pose_errors(R, T, R * 2, T)
    with pytest.raises(InputError, match=r"pivot_drift_mm\(\): 'world_pivots' must be 30 frames"):
        pivot_drift_mm(np.zeros((3, 2, 3)), R, T)


def _sheet(n_frames=9, k=21):
    """A planar grid (k x k, in [0, 1]^2) moved by a different affine map each frame: the
    true surface of each frame and the map that puts material coordinates on it."""
    rng = np.random.default_rng(7)
    u, v = np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k), indexing="ij")
    uv = np.stack([u.ravel(), v.ravel()], 1)
    q = np.arange(k * k).reshape(k, k)
    a, b, c, d = q[:-1, :-1].ravel(), q[1:, :-1].ravel(), q[1:, 1:].ravel(), q[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    maps = []
    for _ in range(n_frames):
        R = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
        S = np.diag([0.1, 0.1, 1.0]) @ (np.eye(3) + rng.normal(scale=0.05, size=(3, 3)))
        maps.append((R @ S, rng.normal(scale=0.02, size=3)))

    def place(t, st):                       # material coordinates (n, 2) -> world at frame t
        M, c0 = maps[t]
        return np.c_[st, np.zeros(len(st))] @ M.T + c0

    gt = np.stack([place(t, uv) for t in range(n_frames)])
    inner = np.flatnonzero((uv > 0.2).all(1) & (uv < 0.8).all(1))
    return gt, faces, uv, place, inner


def test_consistency_ignores_a_fixed_slide_and_measures_a_moving_one():
    gt, faces, uv, place, inner = _sheet()
    n = len(gt)
    fixed = gt.copy()
    fixed[:, inner] = np.stack([place(t, uv[inner] + [0.05, 0.0]) for t in range(n)])   # slid, the same every frame
    assert (correspondence_errors_mm(fixed, gt, inner) > 1.0).all()                    # 5 % of a 0.1 m sheet
    assert np.allclose(consistency_errors_mm(fixed, gt, faces, 3, inner), 0.0, atol=1e-9)
    moving = gt.copy()
    moving[:, inner] = np.stack([place(t, uv[inner] + [0.05 + 0.01 * (t - 3), 0.0]) for t in range(n)])
    expect = np.array([np.linalg.norm(place(t, np.array([[0.01 * (t - 3), 0.0]])) - place(t, np.zeros((1, 2))))
                       for t in range(n)]) * 1e3
    assert np.allclose(consistency_errors_mm(moving, gt, faces, 3, inner), expect, atol=1e-9)
    off = fixed.copy()                      # 1 mm off the surface along its normal in every frame
    for t in range(n):
        nrm = np.cross(*(place(t, np.eye(2)) - place(t, np.zeros((1, 2))))[:2])
        off[t, inner] += 0.001 * nrm / np.linalg.norm(nrm)
    assert np.allclose(consistency_errors_mm(off, gt, faces, 0, inner), 1.0, atol=1e-9)
    with pytest.raises(InputError, match="'ref' must be a frame index"):
        consistency_errors_mm(fixed, gt, faces, n, inner)
    with pytest.raises(InputError, match="'faces'"):
        consistency_errors_mm(fixed, gt, faces[:, :2], 0, inner)
