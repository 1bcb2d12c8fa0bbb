"""Stage and rig presets (seed 3.6, 5.2.1, 5.3.4)."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.stage.presets import list_rigs, list_stages, load_rig, load_stage, rig_info, stage_info

STAGES = ["capture-sphere", "ls-156", "ndt-146", "ndt-146-41", "ndt-931"]


def test_lists():
    assert list_stages() == STAGES
    assert list_rigs() == ["mvs-12", "ndt-50"]


def test_ndt_931():
    d = load_stage("ndt-931")
    assert d.n_leds == 931 and d.n_conditions == 41 and d.diameter == 8.0
    assert set(d.bank_sizes.tolist()) == {22, 23} and d.bank_sizes.sum() == 931
    assert np.bincount(d.bank_sizes)[22:].tolist() == [12, 29]
    np.testing.assert_allclose(np.linalg.norm(d.led_positions, axis=1), 4.0, atol=1e-12)
    # every LED in exactly one bank
    assert np.array_equal(np.sort(np.concatenate(d.banks)), np.arange(931))
    assert d.led_radius == 0.05


@pytest.mark.parametrize("name", STAGES)
def test_solid_angles_sum_to_4pi(name):
    d = load_stage(name)
    assert d.condition_solid_angles.sum() == pytest.approx(4 * np.pi, rel=1e-9)
    assert np.all(d.condition_solid_angles > 0)
    # LEDs are small sources: no two LED disks touch
    p = d.led_positions[d.active_leds]
    g = p @ p.T
    sq = np.sum(p * p, 1)
    d2 = sq[:, None] + sq[None, :] - 2 * g
    np.fill_diagonal(d2, np.inf)
    assert np.sqrt(d2.min()) > 4 * d.led_radius


def test_ndt_146_and_subset():
    d931, d146, d41 = load_stage("ndt-931"), load_stage("ndt-146"), load_stage("ndt-146-41")
    assert d146.n_conditions == 146 and d146.n_leds == 931
    np.testing.assert_array_equal(d146.led_positions, d931.led_positions)  # the same LEDs
    assert set(d146.bank_sizes.tolist()) == {6, 7}
    assert d41.n_conditions == 41 and d41.name == "ndt-146-41" and d41.n_leds == 931
    banks146 = {tuple(b.tolist()) for b in d146.banks}
    assert all(tuple(b.tolist()) in banks146 for b in d41.banks)
    # "evenly distributed": the 41 directions are spread over the whole sphere
    cos = d41.condition_directions @ d41.condition_directions.T
    np.fill_diagonal(cos, -1)
    nearest = np.degrees(np.arccos(cos.max(1)))
    assert nearest.min() > 15.0
    assert d41.condition_directions[:, 1].max() > 0.95  # one from straight above


def test_small_spheres():
    ls, cs = load_stage("ls-156"), load_stage("capture-sphere")
    assert (ls.n_leds, ls.n_conditions, ls.diameter, ls.led_radius) == (156, 156, 2.0, 0.02)
    assert (cs.n_leds, cs.n_conditions, cs.diameter) == (346, 346, 2.5)
    assert all(len(b) == 1 for b in cs.banks)
    info = stage_info("capture-sphere")
    assert info["default_pattern"] == "flat" and info["color"] == [0.0, 0.0, 1.0]


def test_unknown_names():
    with pytest.raises(InputError, match=r"load_stage\(\): 'name' must be one of .*ndt-931.*got 'ndt-999'"):
        load_stage("ndt-999")
    with pytest.raises(InputError, match=r"load_rig\(\): 'name' must be one of .*mvs-12.*ndt-50"):
        load_rig("mvs-13")
    with pytest.raises(InputError, match="'name'"):
        load_stage(["ndt-931"])
    with pytest.raises(InputError, match="'width'"):
        load_rig("ndt-50", width=0)
    with pytest.raises(InputError, match="'name'"):
        rig_info("nope")


def test_mvs_12():
    cams = load_rig("mvs-12")
    assert len(cams) == 12 and len({c.name for c in cams}) == 12
    for c in cams:
        assert (c.width, c.height, c.fps, c.exposure_ms, c.mono) == (2048, 2048, 72.0, 2.0, True)
        assert np.linalg.norm(c.center) == pytest.approx(1.2)
        assert c.center[2] > 0  # front hemisphere
    heights = np.round([c.center[1] for c in cams], 6)
    assert len(set(heights)) == 2
    az = np.degrees(np.arctan2([c.center[0] for c in cams], [c.center[2] for c in cams]))
    assert az.min() < -45 and az.max() > 45


def test_ndt_50():
    cams = load_rig("ndt-50")
    assert len(cams) == 50
    for c in cams:
        assert (c.width, c.height, c.fps, c.mono) == (1080, 1920, 60.0, False)  # portrait
        assert np.linalg.norm(c.center) == pytest.approx(4.0, abs=1e-12)
    centers = np.array([c.center for c in cams])
    az = np.degrees(np.arctan2(centers[:, 0], centers[:, 2]))
    assert az.min() == pytest.approx(-90.0) and az.max() == pytest.approx(90.0)
    assert np.all(np.diff(np.sort(az)) > 3.0)  # spread, not stacked
    # upper body framed: head (origin) and waist (0.6 m below) both in view, feet not
    for c in cams:
        uv = c.project(np.array([[0.0, 0.0, 0.0], [0.0, -0.6, 0.0], [0.0, -1.5, 0.0]]))
        assert np.all((uv[:2] >= -0.5) & (uv[:2] <= [c.width - 0.5, c.height - 0.5]))
        assert uv[2, 1] > c.height


@pytest.mark.parametrize("name", ["mvs-12", "ndt-50"])
@pytest.mark.parametrize("width", [None, 256])
def test_every_camera_sees_origin(name, width):
    for c in load_rig(name, width=width):
        assert c.depth(np.zeros((1, 3)))[0] > 0
        u, v = c.project(np.zeros((1, 3)))[0]
        assert -0.5 <= u <= c.width - 0.5 and -0.5 <= v <= c.height - 0.5, (c.name, u, v)
        if name == "mvs-12":  # a head (10 cm radius) fills much of the frame but fits
            box = c.project(np.array([[0.1, 0, 0], [-0.1, 0, 0], [0, 0.1, 0], [0, -0.1, 0]]))
            assert np.all((box >= 0) & (box <= [c.width, c.height]))
            assert np.ptp(box[:, 1]) > 0.4 * c.height


def test_width_rescale():
    cams = load_rig("ndt-50", width=270)
    assert all((c.width, c.height) == (270, 480) for c in cams)
    full = load_rig("ndt-50")
    X = np.array([[0.1, -0.2, 0.05]])
    np.testing.assert_allclose(cams[7].project(X), (full[7].project(X) + 0.5) * 0.25 - 0.5, atol=1e-9)
    assert rig_info("ndt-50")["seed_section"] == "5.2.1"
