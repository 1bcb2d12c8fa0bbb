"""Template topology (seed 3.2): fixed vertex order, UVs, units, symmetrization."""

import numpy as np
import pytest

import vhr.subject as vs
from vhr.errors import InputError
from vhr.subject.template import PARTS, check_topology, load_template, symmetrized


def test_same_topology_across_seeds_and_expressions():
    ref = vs.make(0, "neutral", 64)
    seen = set()
    for seed in range(10):
        for ex in ("neutral", "smile", "jaw-open", "brow-raise", "pucker"):
            s = vs.make(seed, ex, 64)
            assert s.vertices.shape == ref.vertices.shape == (load_template().n_vertices, 3)
            assert np.array_equal(s.faces, ref.faces)
            assert np.array_equal(s.uvs, ref.uvs) and np.array_equal(s.face_uvs, ref.face_uvs)
            assert np.array_equal(s.face_part, ref.face_part)
            seen.add(s.vertices.tobytes())
    assert len(seen) == 50  # every (seed, expression) has its own shape


def test_units_metres_and_frame():
    t = load_template()
    s = vs.make(3, "neutral", 64)
    assert np.allclose(s.eye_pivots.mean(0), 0, atol=1e-12)        # eye midpoint at the origin
    assert s.eye_pivots[0, 0] > 0 > s.eye_pivots[1, 0]             # left eye on +X
    ext = np.ptp(s.vertices, axis=0)
    assert 0.15 < ext[0] < 0.3 and 0.2 < ext[1] < 0.4             # a head and neck in metres
    nose = s.vertices[t.skin_vertices][np.argmax(s.vertices[t.skin_vertices][:, 2])]
    assert abs(nose[0]) < 0.005 and nose[2] > 0.02                 # the nose tip points +Z
    assert set(np.unique(t.face_part)) == set(range(len(PARTS)))
    uv = t.uvs[t.face_uvs[t.face_part <= 1]]
    assert uv.min() >= 0 and uv.max() <= 1


def test_faces_outward():
    s = vs.make(0, "neutral", 64)
    for name in ("eye-l", "eye-r"):
        f = s.part_faces(name)
        v = s.vertices
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        c = s.eye_pivots[0 if name == "eye-l" else 1]
        assert (np.einsum("ij,ij->i", n, v[f].mean(1) - c) > 0).all()


def test_symmetrized_is_symmetric():
    t = load_template()
    s = symmetrized()
    assert np.allclose(s[t.mirror] * [-1, 1, 1], s, atol=1e-12)
    assert np.array_equal(t.mirror[t.mirror], np.arange(t.n_vertices))
    assert 0 < np.abs(s - t.vertices).max() < 0.01                 # the template is nearly symmetric


def test_topology_check_names_parameter():
    with pytest.raises(InputError, match="'vertices'"):
        check_topology(np.zeros((100, 3)))
    s = vs.make(0, "neutral", 64)
    with pytest.raises(InputError, match="'vertices'"):
        s.with_vertices(s.vertices[:-1])
    with pytest.raises(InputError, match="'vertices'"):
        symmetrized(np.zeros((10, 3)))
