"""The 68 dlib landmarks: a symmetric table on the skin, and a real detector check."""

import importlib.util

import numpy as np
import pytest

import vhr.subject as vs
from vhr.render import landmark_ids
from vhr.subject import landmarks as L
from vhr.subject.template import load_template


def test_table_symmetric_on_skin():
    t = load_template()
    ids = L.landmark_ids()
    assert ids.shape == (68,) and len(set(ids[17:].tolist())) >= 48
    assert np.isin(ids, t.skin_vertices).all()
    assert np.array_equal(t.mirror[ids], ids[L.TWIN])
    p = t.vertices[ids]
    assert p[36, 0] < 0 < p[45, 0]                                     # 36-41: subject's right eye (-X)
    assert p[8, 1] < p[57, 1] < p[33, 1] < p[27, 1] < p[19, 1]         # chin < mouth < nose < brows
    assert 0.08 < L.interocular(p) < 0.11


def test_inner_lips_separate_when_the_jaw_opens():
    s = vs.make(0, "jaw-open", 64)
    gap = s.landmarks[62, 1] - s.landmarks[66, 1]
    assert gap > 0.005


@pytest.mark.skipif(importlib.util.find_spec("dlib") is None or importlib.util.find_spec("face_recognition_models") is None,
                    reason="needs dlib-bin and face-recognition-models (vhr[landmarks])")
def test_dlib_finds_the_face():
    r = landmark_ids.evaluate_detector(vs.make(0, "neutral", 256), res=320, spp=8)
    assert r["found"]
    assert r["inner"] < 0.06, r["inner"]


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("dlib") is None or importlib.util.find_spec("face_recognition_models") is None,
                    reason="needs dlib-bin and face-recognition-models (vhr[landmarks])")
def test_dlib_five_identities():
    """The issue's check: 5 identities, face found, 51 inner points within 5 % of the
    interocular distance on average (jaw reported, not asserted tightly)."""
    for seed in range(5):
        r = landmark_ids.evaluate_detector(vs.make(seed, "neutral", 512), res=512, spp=32)
        assert r["found"], seed
        assert r["inner"] < 0.05, (seed, r["inner"])
        assert r["jaw"] < 0.10, (seed, r["jaw"])
