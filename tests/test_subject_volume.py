"""Tetrahedra of the head interior sharing the skin vertices (seed 3.2, 3.4.4)."""

import numpy as np

import vhr.subject as vs
from vhr.subject.volume import inside


def test_tetrahedra_share_surface_vertices():
    s = vs.make(2, "neutral", 64)
    vol = s.tetrahedra
    assert np.array_equal(vol.vertices[: vol.n_surface], s.vertices[vol.surface_ids])
    assert np.isin(np.arange(vol.n_surface), vol.tets).mean() > 0.99
    v = vol.volumes()
    assert (v > 0).all()
    assert 2.5e-3 < v.sum() < 6e-3                                   # 2.5 to 6 litres
    L = vol.laplacian()
    assert np.allclose(np.asarray(L.sum(1)).ravel(), 0)


def test_inside_on_a_cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    import scipy.spatial as ss

    f = ss.ConvexHull(v).simplices
    p = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.2, 0.7, 0.9], [0.5, 0.5, -0.2]])
    assert inside(p, v, f).tolist() == [True, False, True, False]
