"""Dome -> simulator bridge: frames of a fake-device run rendered in one call."""

from __future__ import annotations

import time

import numpy as np
import pytest

from vhr.hardware import DomeController, FakeDomeDevice
from vhr.hardware import bridge as B
from vhr.hardware import sequencer as S
from vhr.render.frames import render_frames
from vhr.stage import patterns as pat
from vhr.stage.dome import Dome


@pytest.fixture(scope="module")
def dome():
    return Dome.make("bridge-40", 40, 2.0, 4)


def _run(dome, plan):
    dev = FakeDomeDevice(n_leds=dome.n_leds)
    ctl = DomeController(dev)
    S.load_plan(ctl, plan)
    ctl.trigger()
    ctl.wait(dev.clock)
    return dev


def test_frames_map_to_patterns_and_render_once_deduplicated(dome, monkeypatch):
    import vhr.render.frames

    plan = S.olat_plan(dome, None, frames_per_condition=2)  # 8 frames, 4 distinct patterns
    dev = _run(dome, plan)
    frames = B.frame_lights(dev.timeline())
    pats = B.frame_patterns(dev, frames)
    assert [f.slot for f in frames] == [0, 0, 1, 1, 2, 2, 3, 3]
    calls = []

    def fake_render(parts, d, camera, patterns, spp=16, seed=0):
        calls.append((len(patterns), spp, seed))
        # image value = index of the lit condition, so the mapping can be checked
        return np.stack([np.full((3, 5, 3), float(np.argmax(p.condition_weights(d)[:, 0])), np.float32)
                         for p in patterns])

    monkeypatch.setattr(vhr.render.frames, "render_patterns", fake_render)

    class Cam:
        width, height = 5, 3

    imgs = render_frames([], dome, Cam(), pats + [None], spp=4, seed=9)
    assert calls == [(4, 4, 9)]
    assert imgs.shape == (9, 3, 5, 3) and imgs.dtype == np.float32
    assert imgs[:, 0, 0, 0].tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 0]


def test_unique_patterns_by_levels(dome):
    a, b = pat.olat(dome, 1), pat.olat(dome, 1)
    uniq, idx = B.unique_patterns([a, None, b, pat.flat(dome)])
    assert len(uniq) == 2 and idx.tolist() == [0, -1, 0, 1]


def test_render_frames_with_the_simulator():
    import trimesh

    from vhr.mesh import Material, RenderPart
    from vhr.stage.camera import Camera

    small = Dome.make("bridge-60", 60, 2.0, 3)
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.12)
    part = RenderPart("sphere", s.vertices, s.faces, material=Material("diffuse", (0.8, 0.8, 0.8)))
    cam = Camera.look_at("cam", (0, 0, 1.0), (0, 0, 0), width=16, height=16, fov_deg=30)
    plan = S.olat_plan(small, None)
    plan = S.SequencePlan("olat+repeat", plan.patterns, plan.steps + (plan.steps[0],), plan.sync)
    dev = _run(small, plan)
    frames = B.frame_lights(dev.timeline())
    assert [f.slot for f in frames] == [0, 1, 2, 0]
    t = time.perf_counter()
    imgs = render_frames([part], small, cam, B.frame_patterns(dev, frames), spp=4, seed=0)
    assert time.perf_counter() - t < 20
    assert imgs.shape == (4, 16, 16, 3) and np.isfinite(imgs).all()
    np.testing.assert_array_equal(imgs[0], imgs[3])  # the same pattern, rendered once
    # each OLAT condition lights the sphere; the sum of the three is brighter than any one
    means = imgs[:3].mean(axis=(1, 2, 3))
    assert (means > 0).sum() >= 2
    assert imgs[:3].sum(0).mean() > means.max()
