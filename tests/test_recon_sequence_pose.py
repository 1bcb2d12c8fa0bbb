"""Seed 3.3.3, 3.3.5 and 3.5: phases 3 and 5 over synthetic sequences with known poses."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vhr.errors import InputError
from vhr.recon.eyefit import eye_model
from vhr.recon.sequence_metrics import jitter_mm, pose_errors
from vhr.recon.sequence_pose import (
    Poses,
    edges_from_faces,
    eye_translation_alignment,
    phase3,
    phase5,
    procrustes_baseline,
    smooth_gaze,
)
from vhr.subject.template import PARTS, load_template


@pytest.fixture(scope="module")
def head():
    T = load_template()
    skin = (T.vertex_part == PARTS.index("skin")).astype(float)
    sockets = eye_model(T.vertices, T.vertex_part, T.eye_pivots).socket
    return T, skin, sockets


def smooth(rng, n, scale):
    """(n,) a smooth random curve in about [-scale, scale]."""
    t = np.arange(n) / n
    out = sum(rng.uniform(0.3, 1) * np.sin(2 * np.pi * (t * rng.uniform(0.3, 1.2) + rng.uniform())) for _ in range(3))
    return scale * out / 2.0


def performance(T, rng, n, jaw_deg=15.0, noise=3e-4, rot_deg=20.0):
    """A synthetic performance on the template: jaw opening about a hinge (up to jaw_deg),
    two smooth brow / cheek offsets, per-frame noise (sizzling), smooth head motion and gaze.
    Returns world meshes, true poses, true head-frame shapes, true world pivots, gaze."""
    V = T.vertices
    hinge = np.array([0.0, -0.03, -0.02])
    jaw = np.clip((hinge[1] - V[:, 1]) / 0.02, 0, 1) * (V[:, 2] > -0.03) * (T.vertex_part <= PARTS.index("mouth"))
    open_ = np.clip(smooth(rng, n, 1.0) + 0.5, 0, 1) * np.radians(jaw_deg)
    brow = np.exp(-((V - [0, 0.05, 0.08]) ** 2).sum(1) / (2 * 0.025 ** 2))[:, None] * [0, 0.003, 0]
    cheek = np.exp(-((np.abs(V[:, :1]) - 0.04) ** 2 + (V[:, 1:2] + 0.02) ** 2) / (2 * 0.02 ** 2)) * [0, 0, 0.002]
    shapes = []
    for t in range(n):
        R = Rotation.from_rotvec([open_[t], 0, 0]).as_matrix()
        S = V + jaw[:, None] * ((V - hinge) @ R.T + hinge - V)
        S = S + smooth(rng, 1, 1)[0] * brow + smooth(rng, 1, 1)[0] * cheek
        shapes.append(S)
    shapes = np.stack(shapes)
    ang = np.stack([smooth(rng, n, rot_deg) for _ in range(3)], 1)
    Rt = Rotation.from_euler("yxz", ang, degrees=True).as_matrix()
    Tt = np.stack([smooth(rng, n, 0.03) for _ in range(3)], 1)
    world = np.einsum("nij,nvj->nvi", Rt, shapes) + Tt[:, None]
    noisy = world + rng.normal(scale=noise, size=world.shape)
    pivots = np.einsum("nij,kj->nki", Rt, T.eye_pivots) + Tt[:, None]
    t = np.arange(n)[:, None]
    gaze = (np.array([15.0, 8.0]) * np.sin(2 * np.pi * t / 72 + rng.uniform(0, 6, 2)))[:, None].repeat(2, 1)
    return noisy, world, Poses(Rt, Tt), pivots, gaze


def test_edges_from_faces():
    e = edges_from_faces([[0, 1, 2], [2, 1, 3]])
    assert e.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]


def test_eye_translation_alignment_recovers_translations_and_pivot(head):
    T, skin, sockets = head
    rng = np.random.default_rng(5)
    M, Y = 8, T.vertices
    tau = rng.normal(scale=0.01, size=(M, 3))
    A = Y + tau[:, None] + rng.normal(scale=2e-4, size=(M, len(Y), 3))
    mouth = (Y[:, 1] < -0.05) & (Y[:, 2] > 0)
    A[::2][:, mouth] += [0, -0.03, 0]                                   # a wide-open mouth every other frame
    true = T.eye_pivots + [0.0, 0.001, -0.0015]                          # the true pivots, off the template's
    # move the socket vertices with the true pivots (their template distances then hold)
    A[:, np.concatenate(sockets)] += (true - T.eye_pivots)[np.repeat([0, 1], [len(s) for s in sockets])]
    r = eye_translation_alignment(A, Y, vertex_weights=skin, eye_sockets=sockets, template_pivots=T.eye_pivots)
    assert r.success
    off = (r.translations - tau).mean(0)                                # the reference's (gauge) offset
    assert np.abs(r.translations - tau - off).max() < 5e-5              # relative translations to 0.05 mm
    assert np.abs(r.pivots + off - true).max() < 2e-4                   # the pivot to 0.2 mm
    assert (r.weights[::2][:, mouth & (skin > 0)] == 0).all()           # the open mouth is past the cut
    # per-frame pivots alone (no sockets) give the same pivot from noisy evidence
    P = true[None] + tau[:, None] + rng.normal(scale=2e-4, size=(M, 2, 3))
    r2 = eye_translation_alignment(A, Y, vertex_weights=skin, eye_pivots=P)
    assert np.abs(r2.pivots + off - true).max() < 4e-4
    with pytest.raises(InputError, match=r"eye_translation_alignment\(\): 'template_pivots'"):
        eye_translation_alignment(A, Y, eye_sockets=sockets)


def test_phase3_beats_procrustes_and_denoises(head):
    T, skin, sockets = head
    rng = np.random.default_rng(6)
    noisy, clean, truth, pivots, _ = performance(T, rng, 16, noise=2e-4)
    P = pivots + rng.normal(scale=5e-4, size=pivots.shape)
    r = phase3(noisy, T.faces, T.vertices, P, skin, eye_sockets=sockets, template_pivots=T.eye_pivots)
    base = procrustes_baseline(noisy, T.vertices, skin)
    e3 = pose_errors(r.rotations, r.translations, truth.rotations, truth.translations)
    eb = pose_errors(base.rotations, base.translations, truth.rotations, truth.translations)
    assert r.rotation.converged
    assert e3.mean_rotation_deg < 0.5 * eb.mean_rotation_deg
    assert e3.mean_translation_mm < eb.mean_translation_mm
    # PCA at 95 %: the kept share and denoising of the skin
    assert r.pca.explained.sum() >= 0.95 and r.pca.explained[:-1].sum() < 0.95
    s = skin > 0
    assert jitter_mm(r.meshes, clean, s) < 0.7 * jitter_mm(noisy, clean, s)
    # re-posed world meshes, world pivots near the truth, template = frame nearest the PCA mean
    assert np.allclose(r.meshes, r.poses.to_world(r.denoised))
    assert np.linalg.norm(r.world_pivots - pivots, axis=2).mean() < 1e-3
    assert r.template_index == int(np.argmin(np.linalg.norm(r.pca.coefficients, axis=1)))
    assert r.personalized_template.shape == T.vertices.shape
    # the vhr option: vertices far from the mean shape (the jaw) stop steering the rotation
    rr = phase3(noisy, T.faces, T.vertices, P, skin, eye_sockets=sockets, template_pivots=T.eye_pivots,
                rigid_cut=0.003)
    er = pose_errors(rr.rotations, rr.translations, truth.rotations, truth.translations)
    assert er.mean_rotation_deg < 0.5 * e3.mean_rotation_deg


def test_phase5_smooths_gaze_and_keeps_99_percent(head):
    T, skin, _ = head
    rng = np.random.default_rng(7)
    noisy, clean, truth, pivots, gaze = performance(T, rng, 12, jaw_deg=8.0)
    g_noisy = gaze + rng.normal(scale=1.0, size=gaze.shape)
    p3 = phase3(noisy, T.faces, T.vertices, weights=skin)
    r = phase5(p3.meshes, T.faces, p3.personalized_template, g_noisy, 2.0, pivots, skin)
    assert r.pca.explained.sum() >= 0.99
    assert r.eye_pivots.shape == (2, 3) and r.world_pivots.shape == (12, 2, 3)

    def dd(g):
        return np.abs(g[2:] - 2 * g[1:-1] + g[:-2]).mean()

    assert dd(r.gaze - gaze) < 0.3 * dd(g_noisy - gaze)
    assert np.abs(r.gaze - gaze).mean() < np.abs(g_noisy - gaze).mean()
    # directions are smoothed and renormalised
    d = np.concatenate([g_noisy[..., :1] * 0.01, g_noisy[..., 1:] * 0.01, np.ones((12, 2, 1))], 2)
    sd = smooth_gaze(d, 2.0)
    assert np.allclose(np.linalg.norm(sd, axis=2), 1)
    assert np.array_equal(smooth_gaze(g_noisy, 0), g_noisy)


def test_procrustes_baseline_is_exact_on_rigid_motion(head):
    T, skin, _ = head
    rng = np.random.default_rng(8)
    R = Rotation.random(4, random_state=1).as_matrix()
    t = rng.normal(scale=0.05, size=(4, 3))
    X = np.einsum("nij,vj->nvi", R, T.vertices) + t[:, None]
    b = procrustes_baseline(X, T.vertices, skin)
    assert np.abs(b.rotations - R).max() < 1e-9 and np.abs(b.translations - t).max() < 1e-9
    assert np.abs(b.to_head(X) - T.vertices).max() < 1e-9


def test_bad_inputs_give_one_line_errors(head):
    T, skin, _ = head
    X = np.repeat(T.vertices[None], 3, axis=0)
    cases = [
        (lambda: phase3(X[:1], T.faces, T.vertices), r"phase3\(\): 'meshes' must be an \(N >= 2 frames"),
        (lambda: phase3(X, T.faces, T.vertices[:-1]), r"phase3\(\): 'template' must be \(5806, 3\)"),
        (lambda: phase3(X, T.faces, T.vertices, np.zeros((2, 2, 3))), r"phase3\(\): 'eye_pivots' must be an \(3, J, 3\)"),
        (lambda: phase3(X, T.faces, T.vertices, weights=skin[:10]), r"phase3\(\): 'weights'"),
        (lambda: phase3(X, T.faces[:, :1], T.vertices), r"phase3\(\): 'edges'"),
        (lambda: phase5(X, T.faces, T.vertices, np.zeros((2, 2, 2))), r"phase5\(\): 'gaze'"),
        (lambda: smooth_gaze(np.zeros((3, 2, 2)), -1), r"smooth_gaze\(\): 'sigma_frames'"),
    ]
    for call, msg in cases:
        with pytest.raises(InputError, match=msg) as e:
            call()
        assert "\n" not in str(e.value)
