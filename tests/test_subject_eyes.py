"""Eyes: rigid eyeballs, gaze, no eyelid/eyeball and no teeth/lip intersections."""

import numpy as np
import pytest

import vhr.subject as vs
from vhr.errors import InputError
from vhr.subject.checks import eyelid_gaps_mm, mesh_intersections, teeth_lip_intersections
from vhr.subject.eyes import gaze_direction, point_triangle_distance


def test_gaze_rotates_rigid_eyeballs():
    a = vs.make(0, "neutral", 64)
    b = vs.make(0, "neutral", 64, gaze=(20.0, -10.0))
    ids = np.flatnonzero(a.vertex_part == vs.PARTS.index("eye-l"))
    da = np.linalg.norm(a.vertices[ids] - a.eye_pivots[0], axis=1)
    db = np.linalg.norm(b.vertices[ids] - b.eye_pivots[0], axis=1)
    assert np.allclose(da, a.eye_radii[0]) and np.allclose(db, da)
    d = b.eye_directions[0]
    assert d[0] > 0.3 and d[1] < -0.1 and np.allclose(d, gaze_direction(20, -10))
    front = a.vertices[ids][np.argmax(a.vertices[ids][:, 2])]
    assert front[2] == pytest.approx(a.eye_pivots[0, 2] + a.eye_radii[0])
    with pytest.raises(InputError, match="'gaze'"):
        vs.make(0, "neutral", 64, gaze=(90, 0))


@pytest.mark.parametrize("seed", [0, 3, 5, 8])
def test_no_eyelid_or_lip_intersections(seed):
    for ex in ("neutral", "blink", "squint", "smile", "jaw-open"):
        s = vs.make(seed, ex, 64)
        assert eyelid_gaps_mm(s).min() > 0.0, (seed, ex)
        if ex == "neutral":
            assert teeth_lip_intersections(s) == {"teeth-upper": 0, "teeth-lower": 0}


def test_intersection_test_detects_crossing():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -0.5], [0.3, 0.2, 0.5], [0.2, 0.4, 0.5]])
    f1, f2 = np.array([[0, 1, 2]]), np.array([[3, 4, 5]])
    assert mesh_intersections(v, f1, v, f2) > 0
    v2 = v.copy()
    v2[3:, 2] += 1.0
    assert mesh_intersections(v2, f1, v2, f2) == 0


def test_point_triangle_distance_brute_force():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(50, 3, 3))
    p = rng.normal(size=3)
    d = point_triangle_distance(p, tri)
    w = rng.dirichlet([1, 1, 1], size=4000)
    for k in range(50):
        samples = w @ tri[k]
        assert d[k] <= np.linalg.norm(samples - p, axis=1).min() + 1e-12
        assert d[k] >= np.linalg.norm(samples - p, axis=1).min() - 0.1


def test_hausdorff_and_spec():
    from vhr.subject.checks import hausdorff_mm

    n, j = vs.make(0, "neutral", 64), vs.make(0, "jaw-open", 64)
    h = hausdorff_mm(n.vertices, n.skin_faces, j.vertices, j.skin_faces)
    assert 5.0 < h["max"] < 60.0 and h["mean"] < h["max"]
    assert hausdorff_mm(n.vertices, n.skin_faces, n.vertices, n.skin_faces)["max"] < 1e-6
    assert np.array_equal(vs.from_spec("seed:0:jaw-open", 64).vertices, j.vertices)
    with pytest.raises(InputError, match="'spec'"):
        vs.from_spec("person:7", 64)
