"""Capture sequences built from ``vhr.stage.patterns`` (seed 3.6, 5.2.1).

A :class:`SequencePlan` is the patterns (slot ``i`` holds ``patterns[i]``), the ordered
steps and the camera sync. The dome advances on its own frame clock, so a pattern change
always falls on a frame boundary; with ``pulsed`` light the LEDs are on only around each
exposure (``guard_ms`` either side), as the seed pulses its flat blue light (3.6).

- :func:`olat_plan`: one frame per OLAT condition (41 at 72 Hz, 2 ms, seed 5.2.1),
  optionally followed by the interview lighting.
- :func:`flat_plan`: one flat colour (the seed's blue) for ``frames`` frames.
- :func:`load_plan`: upload a plan to a :class:`DomeController` and arm it.
"""

from __future__ import annotations

from dataclasses import dataclass

from vhr.errors import check
from vhr.hardware.protocol import Step
from vhr.stage import patterns as pat
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


@dataclass(frozen=True)
class SyncSettings:
    """Camera sync and LED pulse timing.

    hz: frame rate (seed 3.6: 72); exposure_ms: shutter (2); delay_ms: trigger pulse
    after the frame start; pulse_ms: trigger pulse width; guard_ms: LEDs on this long
    before and after the exposure when pulsed.
    """

    hz: float = 72.0
    exposure_ms: float = 2.0
    delay_ms: float = 0.5
    pulse_ms: float = 0.1
    guard_ms: float = 0.25

    def __post_init__(self) -> None:
        w = "SyncSettings()"
        check(0 < self.hz <= 10_000, w, "hz", "in (0, 10000]", self.hz)
        check(self.exposure_ms > 0, w, "exposure_ms", "> 0", self.exposure_ms)
        check(self.delay_ms >= 0, w, "delay_ms", ">= 0", self.delay_ms)
        check(self.guard_ms >= 0 and self.guard_ms <= self.delay_ms, w, "guard_ms", f"in [0, delay_ms={self.delay_ms}]", self.guard_ms)
        check(0 < self.pulse_ms <= self.period_ms, w, "pulse_ms", f"in (0, {self.period_ms:.4g}]", self.pulse_ms)
        check(self.delay_ms + self.exposure_ms + self.guard_ms <= self.period_ms, w, "exposure_ms",
              f"<= {self.period_ms - self.delay_ms - self.guard_ms:.4g} ms (delay + exposure + guard within the "
              f"{self.period_ms:.4g} ms frame at {self.hz:g} Hz)", self.exposure_ms)

    @property
    def period_ms(self) -> float:
        return 1000.0 / self.hz

    def light_window_us(self, pulsed: bool) -> tuple[int, int]:
        """(offset, length) of the LED on-time within a frame, microseconds; (0, 0) = whole frame."""
        if not pulsed:
            return 0, 0
        off = int(round((self.delay_ms - self.guard_ms) * 1000))
        return off, int(round((self.exposure_ms + 2 * self.guard_ms) * 1000))


@dataclass(frozen=True)
class SequencePlan:
    """Everything the dome needs for one capture.

    patterns: P patterns, slot i = patterns[i]; steps: S steps over those slots;
    repeats: plays (0 = until stop); sync: the camera sync; name: for logs.
    """

    name: str
    patterns: tuple[Pattern, ...]
    steps: tuple[Step, ...]
    sync: SyncSettings
    repeats: int = 1

    @property
    def n_frames(self) -> int:
        """Frames of one play (all repeats for repeats >= 1)."""
        return sum(s.frames for s in self.steps) * max(self.repeats, 1)

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.sync.hz

    def expected_slots(self) -> list[int]:
        """(n_frames,) the slot each camera frame should see."""
        one = [s.slot for s in self.steps for _ in range(s.frames)]
        return one * max(self.repeats, 1)


def select_conditions(dome: Dome, conditions: int | None) -> Dome:
    """The dome itself, or its ``conditions`` most evenly spread conditions (seed 5.3.4: 41 of 146)."""
    if conditions is None or conditions == dome.n_conditions:
        return dome
    check(1 <= int(conditions) <= dome.n_conditions, "olat_plan()", "conditions",
          f"in [1, {dome.n_conditions}] (dome {dome.name!r})", conditions)
    return dome.even_subset(int(conditions))


def olat_plan(dome: Dome, conditions: int | None = 41, sync: SyncSettings | None = None,
              frames_per_condition: int = 1, interview: bool = False, pulsed: bool = True,
              color="white") -> SequencePlan:
    """One step per OLAT condition (seed 5.2.1), then the interview lighting if asked."""
    sync = sync or SyncSettings()
    check(1 <= int(frames_per_condition) <= 0xFFFF, "olat_plan()", "frames_per_condition", "in [1, 65535]", frames_per_condition)
    d = select_conditions(dome, conditions)
    ps = pat.olat_sequence(d, color)
    if interview:
        ps.append(pat.interview(d))
    off, length = sync.light_window_us(pulsed)
    steps = tuple(Step(i, int(frames_per_condition), off, length) for i in range(len(ps)))
    return SequencePlan(f"olat-{d.n_conditions}", tuple(ps), steps, sync, 1)


def flat_plan(dome: Dome, color="blue", frames: int = 72, sync: SyncSettings | None = None,
              pulsed: bool = True, level: float = 1.0) -> SequencePlan:
    """Flat light (seed 3.6: blue, pulsed with the cameras) for ``frames`` frames (0: until stop)."""
    sync = sync or SyncSettings()
    check(0 <= int(frames) <= 0xFFFF, "flat_plan()", "frames", "in [0, 65535] (0 = until stop)", frames)
    p = pat.flat(dome, color, level)
    off, length = sync.light_window_us(pulsed)
    return SequencePlan(p.name, (p,), (Step(0, 1, off, length),), sync, int(frames))


def load_plan(controller, plan: SequencePlan, arm: bool = True) -> int:
    """Upload the plan's patterns (slots 0..P-1), steps and sync, then arm; returns reports sent
    (retransmissions excluded)."""
    n = 0
    for i, p in enumerate(plan.patterns):
        n += controller.upload_pattern(i, p)
    n += controller.upload_sequence(plan.steps, plan.repeats)
    s = plan.sync
    controller.configure_sync(s.hz, s.exposure_ms, s.delay_ms, s.pulse_ms)
    n += 1
    if arm:
        controller.arm()
        n += 1
    return n
