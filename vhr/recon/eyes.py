"""Eyeballs and eye sockets (seed 3.4.5; the eye terms of eq 3.5).

- :func:`fit_eyeball`: the eyeball is rigid: the closest rigid transform from its rest
  vertices to their flow-updated positions.
- :func:`median3x3_in_mask`: the 3 x 3 median filter applied inside the (rasterised) eye
  region to suppress specular outliers before flow; it works on images or on per-pixel
  displacement / flow fields alike.
- :func:`barrier`: ``f(a, b) = (a - b)^2 exp(10 (b - a))``, a distance constraint that
  penalises a < b (penetration) more than a > b, with its derivative; as a least-squares
  residual it is ``rho = (a - b) exp(5 (b - a))`` (rho^2 = f), see :func:`barrier_residual`.
- :func:`fit_eye_pivots`: eye pivots from socket distance constraints
  ``(|x_i - e_j| - |y_i - e_j^Y|)^2`` and eyelid barriers ``f(|x_i - e_j|, r)`` by
  ``scipy.optimize.least_squares`` with an analytic Jacobian. vhr holds the surface fixed
  and moves the pivots only (the seed also frees the socket and interior volume vertices
  under eq 3.3); see :func:`eye_residuals` for the residual vector.
- :func:`point_pupil`: the rotation about the pivot that points the pupil at the
  centroid of the flow-updated iris vertices.

Lengths are metres; the barrier's exponent reads them in ``unit_m`` (default cm, see
:data:`vhr.recon.SEED_LENGTH_UNIT_M`): 1 mm of penetration multiplies f by e.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vhr.errors import check
from vhr.recon import SEED_LENGTH_UNIT_M
from vhr.recon.pca import RigidTransform, procrustes

BARRIER_RATE = 10.0  #: the 10 in exp(10 (b - a)) (seed 3.4.5)


def barrier(a: np.ndarray, b: np.ndarray, *, rate: float = BARRIER_RATE,
            unit_m: float = SEED_LENGTH_UNIT_M) -> tuple[np.ndarray, np.ndarray]:
    """(f, df/da) of ``f(a, b) = (a - b)^2 exp(rate (b - a))`` with a, b in metres read in ``unit_m``.

    f is in unit_m^2, df/da in unit_m (derivative with respect to a in unit_m).
    """
    check(unit_m > 0, "barrier()", "unit_m", "> 0 (metres)", unit_m)
    x = (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)) / unit_m
    e = np.exp(-rate * x)
    return x * x * e, (2.0 * x - rate * x * x) * e


def barrier_residual(a: np.ndarray, b: np.ndarray, *, rate: float = BARRIER_RATE,
                     unit_m: float = SEED_LENGTH_UNIT_M) -> tuple[np.ndarray, np.ndarray]:
    """(rho, drho/da): ``rho = (a - b) exp(rate (b - a) / 2)`` in unit_m, so rho^2 = f(a, b)."""
    x = (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)) / unit_m
    e = np.exp(-0.5 * rate * x)
    return x * e, (1.0 - 0.5 * rate * x) * e


@dataclass(frozen=True, eq=False)
class EyeConstraints:
    """Distance constraints of one eye (seed 3.4.5).

    socket: (No, 3) socket-lining vertices x_i; socket_dist: (No,) target distances
    |y_i - e^Y| from the reference mesh (metres); eyelid: (Ne, 3) eyelid vertices;
    eyelid_dist: (Ne,) hard distances r (eyeball radius + minimum lid thickness) or the
    reference distances |y_i - e^Y| of eq 3.5.
    """

    socket: np.ndarray
    socket_dist: np.ndarray
    eyelid: np.ndarray
    eyelid_dist: np.ndarray

    def __post_init__(self) -> None:
        for p, d, name in ((self.socket, self.socket_dist, "socket"), (self.eyelid, self.eyelid_dist, "eyelid")):
            P = np.asarray(p, dtype=np.float64).reshape(-1, 3)
            D = np.broadcast_to(np.asarray(d, dtype=np.float64), (len(P),)).copy()
            check(bool(np.isfinite(P).all() and np.isfinite(D).all()), "EyeConstraints()", name, "finite", "NaN/Inf")
            object.__setattr__(self, name, P)
            object.__setattr__(self, name + "_dist", D)
        check(len(self.socket) + len(self.eyelid) >= 3, "EyeConstraints()", "socket/eyelid",
              ">= 3 constraints in all", len(self.socket) + len(self.eyelid))


def eye_residuals(pivots: np.ndarray, eyes: Sequence[EyeConstraints], *, rate: float = BARRIER_RATE,
                  unit_m: float = SEED_LENGTH_UNIT_M) -> tuple[np.ndarray, np.ndarray]:
    """Residual vector and Jacobian (R, 3J) of the eye terms for pivots (J, 3), in unit_m.

    Socket residual ``(|x_i - e_j| - dist_i) / unit_m``; eyelid residual the barrier's rho.
    """
    E = np.asarray(pivots, dtype=np.float64).reshape(-1, 3)
    check(len(E) == len(eyes), "eye_residuals()", "pivots", f"({len(eyes)}, 3)", E.shape)
    res, rows = [], []
    for j, eye in enumerate(eyes):
        for pts, dist, kind in ((eye.socket, eye.socket_dist, 0), (eye.eyelid, eye.eyelid_dist, 1)):
            if len(pts) == 0:
                continue
            diff = E[j] - pts
            a = np.linalg.norm(diff, axis=1)
            unit_dir = diff / np.maximum(a, 1e-300)[:, None]
            if kind == 0:
                r, dr = (a - dist) / unit_m, np.full(len(a), 1.0)
            else:
                r, dr = barrier_residual(a, dist, rate=rate, unit_m=unit_m)
            J = np.zeros((len(a), 3 * len(E)))
            J[:, 3 * j:3 * j + 3] = (dr / unit_m)[:, None] * unit_dir
            res.append(r)
            rows.append(J)
    return np.concatenate(res), np.concatenate(rows)


@dataclass(frozen=True, eq=False)
class EyePivotFit:
    """Result of :func:`fit_eye_pivots`: pivots (J, 3), cost (half the summed squares, unit_m^2),
    success, nfev (residual evaluations)."""

    pivots: np.ndarray
    cost: float
    success: bool
    nfev: int


def fit_eye_pivots(initial_pivots: np.ndarray, eyes: Sequence[EyeConstraints], *, rate: float = BARRIER_RATE,
                   unit_m: float = SEED_LENGTH_UNIT_M, method: str = "lm") -> EyePivotFit:
    """Eye pivots minimising the 3.4.5 distance constraints with the eyelid barrier.

    initial_pivots: (J, 3) start (the previous pivots); eyes: one :class:`EyeConstraints`
    per eye; method: a ``least_squares`` method ("lm", Levenberg-Marquardt as in the seed's
    Ceres solve, or "trf").
    """
    where = "fit_eye_pivots()"
    E0 = np.asarray(initial_pivots, dtype=np.float64).reshape(-1, 3)
    check(len(E0) == len(eyes) and len(eyes) >= 1, where, "initial_pivots", f"({len(eyes)}, 3), one per eye", E0.shape)
    check(method in ("lm", "trf", "dogbox"), where, "method", "'lm', 'trf' or 'dogbox'", method)

    def fun(p):
        return eye_residuals(p, eyes, rate=rate, unit_m=unit_m)[0]

    def jac(p):
        return eye_residuals(p, eyes, rate=rate, unit_m=unit_m)[1]

    sol = least_squares(fun, E0.ravel(), jac=jac, method=method, x_scale=unit_m, xtol=1e-12, ftol=1e-12)
    return EyePivotFit(sol.x.reshape(-1, 3), float(sol.cost), bool(sol.success), int(sol.nfev))


def fit_eyeball(rest_vertices: np.ndarray, updated_vertices: np.ndarray,
                weights: np.ndarray | None = None) -> RigidTransform:
    """Closest rigid transform placing the rigid eyeball on its flow-updated vertices (3.4.5)."""
    return procrustes(rest_vertices, updated_vertices, weights)


def point_pupil(pivot: np.ndarray, pupil_direction: np.ndarray, iris_vertices: np.ndarray) -> RigidTransform:
    """Rotation about ``pivot`` turning ``pupil_direction`` (3,) towards the iris centroid.

    iris_vertices: (N, 3) flow-updated iris positions. The smallest such rotation
    (``Rotation.align_vectors`` with one vector); returned as ``x' = R (x - pivot) + pivot``.
    """
    p = np.asarray(pivot, dtype=np.float64).reshape(3)
    d0 = np.asarray(pupil_direction, dtype=np.float64).reshape(3)
    target = np.asarray(iris_vertices, dtype=np.float64).reshape(-1, 3).mean(0) - p
    check(np.linalg.norm(d0) > 0, "point_pupil()", "pupil_direction", "a non-zero vector", d0.tolist())
    check(np.linalg.norm(target) > 0, "point_pupil()", "iris_vertices", "a centroid away from the pivot", 0.0)
    R = Rotation.align_vectors(target[None] / np.linalg.norm(target), d0[None] / np.linalg.norm(d0))[0].as_matrix()
    return RigidTransform(R, p - R @ p)


def median3x3_in_mask(array: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """3 x 3 median (``cv2.medianBlur``) of an (H, W[, C]) image or field, applied where ``mask``.

    Pixels outside the mask keep their values (the seed filters the eye region only).
    """
    a = np.asarray(array, dtype=np.float32)
    m = np.asarray(mask, dtype=bool)
    check(m.shape == a.shape[:2], "median3x3_in_mask()", "mask", f"shape {a.shape[:2]}", m.shape)
    chans = a[..., None] if a.ndim == 2 else a
    med = np.stack([cv2.medianBlur(np.ascontiguousarray(chans[..., c]), 3) for c in range(chans.shape[2])], axis=2)
    out = np.where(m[..., None], med, chans)
    return out[..., 0] if a.ndim == 2 else out
