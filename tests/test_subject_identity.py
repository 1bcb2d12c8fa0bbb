"""Identity (MakeHuman macro and face targets) and expressions (ARKit, MakeHuman units)."""

import numpy as np
import pytest

import vhr.subject as vs
from vhr.errors import InputError
from vhr.subject.expression import ARKIT, MH_UNITS, PRESETS, resolve
from vhr.subject.identity import Identity, random_identity


def test_seeded_identities_differ_and_repeat():
    a, b = vs.make(1, texture_res=64), vs.make(2, texture_res=64)
    assert np.abs(a.vertices - b.vertices).max() > 0.003
    assert np.array_equal(vs.make(1, texture_res=64).vertices, a.vertices)
    assert random_identity(5) == random_identity(5)
    assert len(ARKIT) == 52 and len(MH_UNITS) == 34


def test_identity_validation():
    with pytest.raises(InputError, match="'ethnicity'"):
        Identity(ethnicity={"martian": 1.0})
    with pytest.raises(InputError, match="'gender'"):
        Identity(gender=1.5)
    with pytest.raises(InputError, match="'age'"):
        Identity(age=0.2)
    with pytest.raises(InputError, match="nose-hump"):
        Identity(face={"nose-hump": 2.0})


def test_gender_changes_shape():
    f = vs.make(0, texture_res=64, identity=Identity(gender=0.0))
    m = vs.make(0, texture_res=64, identity=Identity(gender=1.0))
    assert np.ptp(m.vertices[:, 0]) > np.ptp(f.vertices[:, 0])     # male heads are wider here


def test_expression_validation():
    with pytest.raises(InputError, match="'expression'"):
        vs.make(0, "grin", 64)
    with pytest.raises(InputError, match="jawOpen"):
        vs.make(0, {"jawOpen": 1.5}, 64)
    with pytest.raises(InputError, match="'expression'"):
        resolve({"notAShape": 0.5})
    assert resolve({"jawOpen": 0.0}) == {}
    assert set(PRESETS) >= {"neutral", "smile", "jaw-open", "brow-raise", "squint", "pucker"}


def test_expressions_move_the_right_parts():
    n = vs.make(0, "neutral", 64)
    j = vs.make(0, "jaw-open", 64)
    lo, up = n.part_faces("teeth-lower").ravel(), n.part_faces("teeth-upper").ravel()
    assert (n.vertices[lo, 1] - j.vertices[lo, 1]).mean() > 0.005   # lower teeth drop > 5 mm
    assert np.abs(n.vertices[up] - j.vertices[up]).max() < 1e-9
    s = vs.make(0, "smile", 64)
    corner = n.landmark_ids[[48, 54]]
    assert (s.vertices[corner, 1] - n.vertices[corner, 1]).min() > 0.001  # mouth corners rise
    mh = vs.make(0, {"mh:mouth-open": 0.8}, 64)
    assert np.abs(mh.vertices - n.vertices).max() > 0.003


def test_ground_truth_is_json():
    import json

    s = vs.make(4, "squint", 64, gaze=(5, 3))
    gt = json.loads(json.dumps(s.ground_truth))
    assert gt["units"]["geometry"] == "m" and gt["seed"] == 4 and gt["n_vertices"] == len(s.vertices)
    assert gt["expression"]["eyeSquintLeft"] == 0.9 and len(gt["landmark_ids"]) == 68
    assert np.allclose(gt["eyes"]["pivots"], s.eye_pivots) and gt["eyes"]["gaze_yaw_pitch_deg"][0] == [5, 3]
    assert gt["identity"]["ethnicity"] == pytest.approx(s.identity.ethnicity)
    moved = s.transformed(np.eye(3), [0.1, 0, 0]).ground_truth
    assert moved["pose"]["translation"] == [0.1, 0, 0]
