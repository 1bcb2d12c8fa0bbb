"""Landmark-based initialisation (seed 3.3.1).

- :func:`detect_landmarks`: dlib's 68-point detector (HOG face detector + shape predictor,
  the seed's [104, 105]); dlib is imported lazily (``pip install vhr[landmarks]``) and the
  model comes from the ``face-recognition-models`` package unless a path is given. The
  68-point model is trained on iBUG 300-W, whose terms restrict commercial use.
- 3D landmarks: :func:`vhr.recon.triangulation.triangulate_robust` (outlier rejection).
- :func:`denoise_landmarks`: similarity registration of every frame to the template's
  landmarks, PCA in the registered space, back to world space; :func:`smooth_trajectories`
  Gaussian-filters the trajectories in time.
- :func:`fit_template_to_landmarks`: similarity registration of the template's landmark
  vertices onto the 3D landmarks, then Laplacian deformation (eq 3.3 with the landmarks
  as the only constraints) of the registered template onto them.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from vhr.errors import check
from vhr.recon.laplacian import LaplacianDeformer, LaplacianSettings
from vhr.recon.pca import RigidTransform, pca_reduce, procrustes

N_LANDMARKS = 68


def _dlib():
    try:
        return importlib.import_module("dlib")
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ModuleNotFoundError("detect_landmarks() needs dlib: pip install 'vhr[landmarks]' "
                                  "(dlib-bin) and face-recognition-models for the model") from exc


def default_predictor_path() -> str:
    """Path of ``shape_predictor_68_face_landmarks.dat`` from ``face-recognition-models``."""
    try:
        frm = importlib.import_module("face_recognition_models")
    except ImportError as exc:
        raise ModuleNotFoundError("detect_landmarks() needs the 68-point model: pip install "
                                  "face-recognition-models (or pass predictor_path=)") from exc
    return frm.pose_predictor_model_location()


def detect_landmarks(image: np.ndarray, *, predictor_path: str | None = None, upsample: int = 1) -> np.ndarray | None:
    """(68, 2) float64 landmark pixels (OpenCV convention) of the largest face, or None.

    image: (H, W) or (H, W, 3) uint8 (sRGB) or float in [0, 1] (converted to 8 bits).
    """
    where = "detect_landmarks()"
    img = np.asarray(image)
    check(img.ndim in (2, 3), where, "image", "an (H, W) or (H, W, 3) array", img.shape)
    if img.dtype != np.uint8:
        img = np.clip(np.asarray(img, dtype=np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = img[..., :3].mean(2).astype(np.uint8)
    dlib = _dlib()
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(predictor_path or default_predictor_path())
    rects = detector(np.ascontiguousarray(img), int(upsample))
    if len(rects) == 0:
        return None
    r = max(rects, key=lambda r: r.width() * r.height())
    shape = predictor(img, r)
    return np.array([[shape.part(i).x, shape.part(i).y] for i in range(shape.num_parts)], dtype=np.float64)


def similarity_register(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> RigidTransform:
    """Closest similarity transform (scale, rotation, translation) with ``T(source) ~ target``.

    source, target: (L, 3) landmarks (NaN rows in either are ignored); weights: (L,).
    """
    S = np.asarray(source, dtype=np.float64)
    T = np.asarray(target, dtype=np.float64)
    check(S.shape == T.shape and S.ndim == 2 and S.shape[1] == 3, "similarity_register()", "target",
          f"an array of the shape of source {S.shape}", T.shape)
    ok = np.isfinite(S).all(1) & np.isfinite(T).all(1)
    w = np.ones(len(S)) if weights is None else np.asarray(weights, dtype=np.float64)
    check(int(ok.sum()) >= 3, "similarity_register()", "target", ">= 3 finite landmarks", int(ok.sum()))
    return procrustes(S[ok], T[ok], w[ok], scale=True)


def smooth_trajectories(landmarks: np.ndarray, sigma_frames: float = 1.0) -> np.ndarray:
    """Gaussian smoothing in time of (T, L, 3) landmark trajectories (``scipy.ndimage``)."""
    X = np.asarray(landmarks, dtype=np.float64)
    check(X.ndim == 3 and X.shape[2] == 3, "smooth_trajectories()", "landmarks", "a (T, L, 3) array", X.shape)
    check(sigma_frames >= 0, "smooth_trajectories()", "sigma_frames", ">= 0", sigma_frames)
    return X.copy() if sigma_frames == 0 else gaussian_filter1d(X, sigma_frames, axis=0, mode="nearest")


def denoise_landmarks(landmarks: np.ndarray, template_landmarks: np.ndarray, variance: float = 0.95) -> np.ndarray:
    """PCA denoising of (T, L, 3) world-space landmarks in the template-registered space (3.3.1)."""
    X = np.asarray(landmarks, dtype=np.float64)
    check(X.ndim == 3 and X.shape[2] == 3 and X.shape[0] >= 2 and bool(np.isfinite(X).all()),
          "denoise_landmarks()", "landmarks", "a finite (T >= 2, L, 3) array", X.shape)
    Tl = np.asarray(template_landmarks, dtype=np.float64)
    regs = [similarity_register(x, Tl) for x in X]
    reg = np.stack([r.apply(x) for r, x in zip(regs, X)])
    rec = pca_reduce(reg, variance).reconstruction
    return np.stack([r.inverse().apply(x) for r, x in zip(regs, rec)])


@dataclass(frozen=True, eq=False)
class LandmarkFit:
    """Result of :func:`fit_template_to_landmarks`.

    vertices: (N, 3) the deformed template; transform: the similarity applied first;
    registered: (N, 3) the template after the similarity only; residual: (L,) distance
    of each landmark vertex to its 3D landmark after the deformation (metres).
    """

    vertices: np.ndarray
    transform: RigidTransform
    registered: np.ndarray
    residual: np.ndarray


def fit_template_to_landmarks(template: np.ndarray, faces: np.ndarray, landmark_ids: np.ndarray,
                              landmarks: np.ndarray, *, tets: np.ndarray | None = None,
                              settings: LaplacianSettings | None = None) -> LandmarkFit:
    """Deform the template onto 3D landmarks (seed 3.3.1).

    template: (N, 3) vertices (surface first, then interior ones if ``tets`` is given);
    faces: (F, 3); landmark_ids: (L,) template vertex of each landmark; landmarks: (L, 3)
    (NaN rows: landmark rejected by triangulation, unconstrained).
    """
    where = "fit_template_to_landmarks()"
    Y = np.asarray(template, dtype=np.float64)
    ids = np.asarray(landmark_ids, dtype=np.int64).reshape(-1)
    L = np.asarray(landmarks, dtype=np.float64)
    check(L.shape == (len(ids), 3), where, "landmarks", f"({len(ids)}, 3), one per landmark id", L.shape)
    check(len(ids) == 0 or (ids.min() >= 0 and ids.max() < len(Y)), where, "landmark_ids",
          f"indices in [0, {len(Y)})", ids.tolist()[:5])
    T = similarity_register(Y[ids], L)
    Yr = T.apply(Y)
    targets = np.full_like(Yr, np.nan)
    conf = np.zeros(len(Yr))
    ok = np.isfinite(L).all(1)
    targets[ids[ok]] = L[ok]
    conf[ids[ok]] = 1.0
    res = LaplacianDeformer(Yr, faces, tets, settings).solve(targets, conf, initial=None)
    resid = np.linalg.norm(res.vertices[ids] - L, axis=1)
    return LandmarkFit(res.vertices, T, Yr, resid)
