"""Bridge from the dome to the simulator: which pattern each camera frame saw, rendered.

:func:`frame_lights` is a pure function of a :class:`~vhr.hardware.fake.Timeline` (light
intervals and exposures, integer ns): for each camera frame the slots lit during its
exposure and how much of the exposure each covered. A schedule is *exact* when every
frame sees exactly one slot over its whole exposure (no exposure straddles a pattern
change, none is partly dark). :func:`frame_patterns` turns that into the patterns the
device really holds (read back from its slots); :func:`vhr.render.frames.render_frames`
renders them.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from vhr.errors import check
from vhr.hardware.fake import Timeline
from vhr.stage.patterns import Pattern


@dataclass(frozen=True)
class FrameLight:
    """What camera frame ``frame`` saw.

    slot: the one slot lit during the whole exposure, else None; slots: every slot lit
    at some point of the exposure; coverage: (len(slots),) fraction of the exposure each
    covered; exact: one slot, coverage 1.
    """

    frame: int
    slot: int | None
    slots: tuple[int, ...]
    coverage: tuple[float, ...]

    @property
    def exact(self) -> bool:
        return self.slot is not None


@dataclass(frozen=True)
class ScheduleCheck:
    """Summary of a frame-to-pattern schedule against the plan.

    frames: camera frames; exact: frames with one slot over the whole exposure;
    straddling: frames with more than one slot; partial: frames with one slot over only
    part of the exposure (or none); mismatched: exact frames whose slot is not the planned one;
    missing: planned frames that were never exposed.
    """

    frames: int
    exact: int
    straddling: int
    partial: int
    mismatched: int
    missing: int

    @property
    def ok(self) -> bool:
        return self.exact == self.frames and self.mismatched == 0 and self.missing == 0

    def line(self) -> str:
        return (f"schedule: {self.exact}/{self.frames} frames exact, {self.straddling} straddling, "
                f"{self.partial} partly lit, {self.mismatched} wrong slot, {self.missing} missing")


def frame_lights(timeline: Timeline) -> tuple[FrameLight, ...]:
    """(F,) what each exposure of ``timeline`` saw (pure; exact integer-ns arithmetic)."""
    lights = sorted(timeline.lights, key=lambda li: li.t_on)
    ons = [li.t_on for li in lights]
    reach = list(np.maximum.accumulate([li.t_off for li in lights])) if lights else []  # max t_off so far
    out = []
    for e in timeline.exposures:
        dur = e.t_close - e.t_open
        parts: dict[int, list[tuple[int, int]]] = {}
        k = bisect.bisect_left(ons, e.t_close) - 1  # the last light that starts before the exposure closes
        while k >= 0 and reach[k] > e.t_open:  # nothing at or before k overlaps once reach <= t_open
            li = lights[k]
            a, b = max(li.t_on, e.t_open), min(li.t_off, e.t_close)
            if b > a:
                parts.setdefault(li.slot, []).append((a, b))
            k -= 1
        lit = {s: _union_length(iv) for s, iv in parts.items()}
        slots = tuple(sorted(lit))
        cover = tuple(lit[s] / dur if dur > 0 else 0.0 for s in slots)
        one = slots[0] if len(slots) == 1 and dur > 0 and lit[slots[0]] >= dur else None
        out.append(FrameLight(e.frame, one, slots, cover))
    return tuple(out)


def _union_length(intervals: list[tuple[int, int]]) -> int:
    """Total length covered by half-open intervals (overlaps counted once)."""
    total, end = 0, None
    for a, b in sorted(intervals):
        if end is None or a >= end:
            total += b - a
            end = b
        elif b > end:
            total += b - end
            end = b
    return total


def check_schedule(frames: Sequence[FrameLight], expected_slots: Sequence[int]) -> ScheduleCheck:
    """Compare observed frames with the planned slot of each frame."""
    exact = sum(f.exact for f in frames)
    strad = sum(len(f.slots) > 1 for f in frames)
    partial = sum(len(f.slots) <= 1 and not f.exact for f in frames)
    mism = sum(f.exact and (f.frame >= len(expected_slots) or expected_slots[f.frame] != f.slot) for f in frames)
    seen = {f.frame for f in frames}
    missing = sum(j not in seen for j in range(len(expected_slots)))
    return ScheduleCheck(len(frames), exact, strad, partial, mism, missing)


def frame_patterns(device, frames: Sequence[FrameLight] | None = None) -> list[Pattern | None]:
    """(F,) the pattern each frame saw, read back from the device's slots (None: not exact).

    ``device`` is a :class:`~vhr.hardware.fake.FakeDomeDevice`; ``frames`` defaults to
    ``frame_lights(device.timeline())``.
    """
    frames = frame_lights(device.timeline()) if frames is None else frames
    cache: dict[int, Pattern] = {}
    out: list[Pattern | None] = []
    for f in frames:
        if f.slot is None:
            out.append(None)
            continue
        if f.slot not in cache:
            lv = device.slot_levels(f.slot)
            check(lv is not None, "frame_patterns()", "device", f"to hold slot {f.slot}", "an empty slot")
            if lv.shape[1] == 1:
                lv = np.repeat(lv, 3, axis=1)
            cache[f.slot] = Pattern.from_levels(lv[:, :3], 16, name=f"slot-{f.slot}")
        out.append(cache[f.slot])
    return out


def unique_patterns(patterns: Sequence[Pattern | None]) -> tuple[list[Pattern], np.ndarray]:
    """Distinct patterns (by their 16-bit levels) and (F,) the index of each frame's, -1 for None."""
    keys: dict[bytes, int] = {}
    uniq: list[Pattern] = []
    index = np.full(len(patterns), -1, dtype=np.int64)
    for i, p in enumerate(patterns):
        if p is None:
            continue
        k = p.quantize(16).tobytes()
        if k not in keys:
            keys[k] = len(uniq)
            uniq.append(p)
        index[i] = keys[k]
    return uniq, index
