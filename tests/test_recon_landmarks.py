"""Seed 3.3.1: similarity registration, Laplacian fit of the template to 3D landmarks, denoising."""

import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from vhr.recon.landmarks import (
    denoise_landmarks,
    detect_landmarks,
    fit_template_to_landmarks,
    similarity_register,
    smooth_trajectories,
)


@pytest.fixture(scope="module")
def template():
    m = trimesh.creation.icosphere(2, radius=0.1)
    ids = np.random.default_rng(0).choice(len(m.vertices), 30, replace=False)
    return m.vertices, m.faces, ids


SIM_R = Rotation.from_rotvec([0.1, 0.4, -0.2]).as_matrix()


def test_similarity_fit_is_exact_for_a_similar_subject(template):
    V, F, ids = template
    target = 1.1 * V[ids] @ SIM_R.T + np.array([0.0, 1.6, 0.1])
    fit = fit_template_to_landmarks(V, F, ids, target)
    assert np.isclose(fit.transform.s, 1.1) and np.abs(fit.transform.R - SIM_R).max() < 1e-10
    assert np.abs(fit.vertices - (1.1 * V @ SIM_R.T + np.array([0.0, 1.6, 0.1]))).max() < 1e-9


def test_laplacian_fit_reaches_deformed_landmarks_smoothly(template):
    V, F, ids = template
    bump = 0.01 * np.exp(-((V - V[ids[0]]) ** 2).sum(1) / 0.002)[:, None] * (V / 0.1)   # a 1 cm bulge
    subject = 1.1 * (V + bump) @ SIM_R.T + np.array([0.0, 1.6, 0.1])
    target = subject[ids].copy()
    target[3] = np.nan                                     # rejected by the triangulation
    fit = fit_template_to_landmarks(V, F, ids, target)
    ok = np.isfinite(target).all(1)
    before = np.linalg.norm(fit.registered[ids] - subject[ids], axis=1)
    assert before.max() > 5e-3
    assert fit.residual[ok].max() < 0.2 * before.max()
    err = np.linalg.norm(fit.vertices - subject, axis=1)
    assert np.median(err) < 0.2 * np.median(np.linalg.norm(fit.registered - subject, axis=1)) + 1e-4
    assert not np.isfinite(fit.residual[3]) or fit.residual[3] >= 0


def test_similarity_register_ignores_nan_rows():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(10, 3))
    Y = 0.5 * X @ SIM_R.T + 1.0
    Y[2] = np.nan
    T = similarity_register(X, Y)
    assert np.isclose(T.s, 0.5) and np.abs(T.R - SIM_R).max() < 1e-10


def test_denoise_and_smooth_trajectories(template):
    V, _, ids = template
    rng = np.random.default_rng(3)
    L0 = V[ids]
    T = 120
    w = np.sin(np.linspace(0, 3, T))
    clean = np.stack([(L0 + wt * 0.03 * np.eye(3)[1] * (L0[:, :1] > 0)) @ Rotation.from_rotvec([0, 0.1 * wt, 0]).as_matrix().T
                      for wt in w])
    noisy = clean + rng.normal(scale=3e-4, size=clean.shape)   # a 3 cm mouth motion, 0.3 mm noise
    den = denoise_landmarks(noisy, L0, variance=0.95)
    rms = lambda a: np.sqrt(((a - clean) ** 2).mean())  # noqa: E731
    assert rms(den) < 0.7 * rms(noisy)
    sm = smooth_trajectories(noisy, sigma_frames=2.0)
    assert rms(sm) < 0.6 * rms(noisy)
    assert np.array_equal(smooth_trajectories(noisy, 0.0), noisy)


def test_detect_landmarks_names_the_extra_when_dlib_is_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "dlib", None)
    with pytest.raises(ModuleNotFoundError, match=r"vhr\[landmarks\]"):
        detect_landmarks(np.zeros((32, 32), np.uint8), predictor_path="unused.dat")


def test_detect_landmarks_names_the_model_package_when_missing(monkeypatch):
    pytest.importorskip("dlib")
    monkeypatch.setitem(sys.modules, "face_recognition_models", None)
    with pytest.raises(ModuleNotFoundError, match="face-recognition-models"):
        detect_landmarks(np.zeros((32, 32), np.uint8))
