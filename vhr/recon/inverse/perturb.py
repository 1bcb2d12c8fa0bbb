"""Smooth synthetic perturbations of a mesh for refinement experiments: the low-frequency
error a coarse warp leaves (along the normals) and a sliding field (along the surface)."""

from __future__ import annotations

import numpy as np

from vhr.mesh import vertex_normals


def smooth_offsets(vertices: np.ndarray, faces: np.ndarray, amplitude_m: float = 2.5e-3, seed: int = 0,
                   wavelength_m: float = 0.08, tangential: float = 0.0) -> np.ndarray:
    """(V, 3) a smooth low-frequency perturbation for experiments: a sum of random
    sinusoids of about ``wavelength_m`` along the vertex normals, RMS ``amplitude_m``;
    ``tangential`` > 0 adds a tangential (sliding) field of that RMS in metres."""
    v = np.asarray(vertices, dtype=np.float64)
    rng = np.random.default_rng(seed)
    n = vertex_normals(v, np.asarray(faces, np.int64), default=(0.0, 0.0, 0.0))

    def field_(k: int = 6) -> np.ndarray:
        s = np.zeros(len(v))
        for _ in range(k):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            s += np.sin(2 * np.pi * (v @ d) / wavelength_m * rng.uniform(0.7, 1.3) + rng.uniform(0, 2 * np.pi))
        return s / np.sqrt(np.mean(s * s) + 1e-30)

    off = n * (amplitude_m * field_())[:, None]
    if tangential > 0:
        t = np.stack([field_(), field_(), field_()], axis=1)
        t -= n * np.einsum("ij,ij->i", t, n)[:, None]
        t *= tangential / np.sqrt(np.mean(np.sum(t * t, axis=1)) + 1e-30)
        off = off + t
    return off
