"""DomeController against FakeDomeDevice on a virtual clock: uploads, faults, sequences."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.hardware import DomeController, FakeDomeDevice, FaultPlan
from vhr.hardware import bridge as B
from vhr.hardware import protocol as P
from vhr.hardware import sequencer as S
from vhr.hardware.errors import DeviceError, Disconnected, Timeout
from vhr.hardware.fake import Exposure, LightInterval, Timeline
from vhr.stage import patterns as pat
from vhr.stage.dome import Dome


@pytest.fixture(scope="module")
def small_dome():
    return Dome.make("test-60", 60, 2.0, 6)


@pytest.fixture(scope="module")
def ndt931():
    from vhr.commands.dome import load_dome

    return load_dome("ndt-931")


@pytest.fixture
def np_rng():
    return np.random.default_rng(1234)


def _pair(n_leds, **kw):
    dev = FakeDomeDevice(n_leds=n_leds, **{k: v for k, v in kw.items() if k != "retries"})
    return DomeController(dev, timeout_s=0.05, retries=kw.get("retries", 8)), dev


def test_info_reports_the_device(small_dome):
    ctl, dev = _pair(60, slots=16, max_steps=32, firmware=(2, 3, 4))
    i = ctl.info()
    assert (i.n_leds, i.channels, i.slots, i.max_steps, i.firmware) == (60, 3, 16, 32, "2.3.4")
    assert ctl.stats.retries == 0 and ctl.stats.commands == 1


def test_upload_stores_exact_16_bit_levels(small_dome, np_rng):
    ctl, dev = _pair(60)
    p = pat.from_weights(small_dome, np_rng.random((60, 3)))
    n = ctl.upload_pattern(5, p)
    assert n == -(-180 // 26) == 7
    assert np.array_equal(dev.slot_levels(5), p.quantize(16))
    assert dev.slot_levels(4) is None


def test_upload_rejects_wrong_pattern_and_slot(small_dome):
    from vhr.errors import InputError

    ctl, _ = _pair(61, slots=8)
    with pytest.raises(InputError, match="'pattern'"):
        ctl.upload_pattern(0, pat.flat(small_dome))
    with pytest.raises(InputError, match="'slot'"):
        ctl.upload_pattern(8, pat.flat(Dome.make("t", 61, 2.0, 3)))


def _run_olat_with_faults(dome, drop, corrupt, seed, window=4):
    plan = S.olat_plan(dome, 41)
    dev = FakeDomeDevice(n_leds=dome.n_leds, faults=FaultPlan(drop=drop, corrupt=corrupt, seed=seed))
    ctl = DomeController(dev, timeout_s=0.05, retries=8, window=window)
    S.load_plan(ctl, plan)
    return plan, ctl, dev


def _faults(dev):
    f = dev.stats
    return f.dropped_out + f.dropped_in + f.corrupted_out + f.corrupted_in


def test_stop_and_wait_retries_once_per_fault(ndt931):
    plan, ctl, dev = _run_olat_with_faults(ndt931, 0.025, 0.025, seed=7, window=1)
    for i, p in enumerate(plan.patterns):
        assert np.array_equal(dev.slot_levels(i), p.quantize(16)), i
    assert dev.sequence == plan.steps
    # every fault costs exactly one retransmission (none was fatal), and there were many
    assert ctl.stats.retries == _faults(dev)
    assert 300 < ctl.stats.retries < 700, ctl.stats
    f = dev.stats
    assert f.duplicates == f.dropped_in + f.corrupted_in  # lost replies were answered from the cache
    print(f"\nstop-and-wait, 5% faults: {ctl.stats.reports_sent} reports, {ctl.stats.retries} retries "
          f"({_faults(dev)} faults), max {ctl.stats.max_retries_one_report} for one report, "
          f"{dev.clock.now_ns() / 1e9:.2f} s simulated")


@pytest.mark.parametrize("drop, corrupt", [(0.05, 0.0), (0.0, 0.05), (0.025, 0.025)])
def test_uploads_complete_through_retries_with_5_percent_faults(ndt931, drop, corrupt):
    plan, ctl, dev = _run_olat_with_faults(ndt931, drop, corrupt, seed=7)
    for i, p in enumerate(plan.patterns):
        assert np.array_equal(dev.slot_levels(i), p.quantize(16)), i
    assert dev.sequence == plan.steps
    faults = _faults(dev)
    assert 0.04 < faults / (ctl.stats.reports_sent + dev.stats.received) < 0.06  # ~5 % of the reports each way
    # go-back-N: a fault costs at most a window of retransmissions, lost acks often none
    assert 0 < ctl.stats.retries <= ctl.window * faults
    assert ctl.stats.max_retries_one_report <= 4
    assert dev.clock.now_ns() < 10e9  # vs 4.5 s without faults
    print(f"\nwindow {ctl.window}, 5% faults (drop {drop}, corrupt {corrupt} each way): {ctl.stats.reports_sent} "
          f"reports, {ctl.stats.retries} retries ({faults} faults), {ctl.stats.timeouts} timeouts, max "
          f"{ctl.stats.max_retries_one_report} for one chunk, {dev.clock.now_ns() / 1e9:.2f} s simulated")


def test_windowed_and_stop_and_wait_uploads_agree(small_dome, np_rng):
    pats = [pat.from_weights(small_dome, np_rng.random((60, 3))) for _ in range(3)]
    for window in (1, 2, 4, 8):
        dev = FakeDomeDevice(n_leds=60, faults=FaultPlan(drop=0.1, corrupt=0.1, seed=window))
        ctl = DomeController(dev, window=window)
        for i, p in enumerate(pats):
            ctl.upload_pattern(i, p)
        ctl.upload_pattern(1, pats[0])  # overwrite a slot
        assert np.array_equal(dev.slot_levels(0), pats[0].quantize()), window
        assert np.array_equal(dev.slot_levels(1), pats[0].quantize()), window
        assert np.array_equal(dev.slot_levels(2), pats[2].quantize()), window


def test_a_gap_is_refused_by_the_device(small_dome):
    ctl, dev = _pair(60)
    with pytest.raises(DeviceError) as e:  # chunk 3 of a slot that never saw chunk 0
        ctl.exchange(P.SetPattern(0, 3, 7, (0,) * 26))
    assert (e.value.code, e.value.detail) == (P.ErrorCode.OUT_OF_ORDER, 0)


def test_retries_are_bounded_then_timeout(small_dome):
    ctl, dev = _pair(60, faults=FaultPlan(drop=1.0), retries=3)
    t0 = dev.clock.now_ns()
    with pytest.raises(Timeout, match="GetInfo.*4 attempts"):
        ctl.info()
    assert ctl.stats.reports_sent == 4
    assert dev.clock.now_ns() - t0 < 0.5e9  # bounded in (virtual) time too


def test_a_short_stall_is_ridden_out_a_long_one_times_out(small_dome):
    ctl, dev = _pair(60, retries=4)
    ctl.info()
    dev.stall(0.12)  # < 5 x 50 ms of timeouts
    assert ctl.status().state == P.State.IDLE
    assert ctl.stats.retries >= 2
    dev.stall(1.0)
    with pytest.raises(Timeout):
        ctl.status()


def test_device_errors_carry_codes(small_dome):
    ctl, dev = _pair(60, slots=4)
    with pytest.raises(DeviceError) as e:
        ctl.arm()
    assert e.value.code == P.ErrorCode.NO_SYNC and "Arm" in str(e.value)
    ctl.configure_sync()
    with pytest.raises(DeviceError) as e:
        ctl.arm()
    assert e.value.code == P.ErrorCode.NO_SEQUENCE
    ctl.upload_sequence([P.Step(2)])
    with pytest.raises(DeviceError) as e:
        ctl.arm()
    assert (e.value.code, e.value.detail) == (P.ErrorCode.EMPTY_SLOT, 2)
    with pytest.raises(DeviceError) as e:
        ctl.trigger()
    assert e.value.code == P.ErrorCode.BAD_STATE
    with pytest.raises(DeviceError) as e:  # raw exchange with a slot the device lacks
        ctl.exchange(P.SetPattern(9, 0, 7, (0,) * 26))
    assert e.value.code == P.ErrorCode.BAD_SLOT
    assert ctl.stats.retries == 0  # device errors are not retried


def test_olat_41_at_72hz_schedule_is_exact(ndt931):
    plan = S.olat_plan(ndt931, 41, S.SyncSettings(hz=72, exposure_ms=2.0))
    ctl, dev = _pair(931)
    S.load_plan(ctl, plan)
    ctl.trigger()
    dev.clock.advance(0.2)
    mid = ctl.status()
    assert mid.state == P.State.RUNNING and mid.step == int(0.2 * 72) - 0  # ~14 frames in (+2 ms of reports)
    st = ctl.wait(dev.clock, poll_s=0.05, timeout_s=5)
    assert (st.state, st.step, st.frame) == (P.State.DONE, 41, 41)
    frames = B.frame_lights(dev.timeline())
    chk = B.check_schedule(frames, plan.expected_slots())
    assert chk == B.ScheduleCheck(frames=41, exact=41, straddling=0, partial=0, mismatched=0, missing=0)
    assert [f.slot for f in frames] == list(range(41))
    assert all(f.coverage == (1.0,) for f in frames)
    tl = dev.timeline()
    # pattern changes fall on frame boundaries, at least 0.25 ms away from every exposure
    for li, e in zip(tl.lights, tl.exposures):
        assert li.t_on <= e.t_open - 250_000 and e.t_close + 250_000 <= li.t_off
    # no drift over the 41 frames: the last frame starts at 40/72 s to the nanosecond
    assert tl.exposures[-1].t_open - 500_000 == (40 * 10**12) // 72000
    print(f"\n{chk.line()}")
    # the patterns the frames saw are the OLAT patterns, read back from the device
    seen = B.frame_patterns(dev, frames)
    assert all(np.array_equal(a.quantize(), b.quantize()) for a, b in zip(seen, plan.patterns))


def test_continuous_light_at_72hz_is_exact_too(small_dome):
    plan = S.olat_plan(small_dome, None, pulsed=False, frames_per_condition=3)
    ctl, dev = _pair(60)
    S.load_plan(ctl, plan)
    ctl.trigger()
    ctl.wait(dev.clock)
    chk = B.check_schedule(B.frame_lights(dev.timeline()), plan.expected_slots())
    assert chk.ok and chk.frames == 18


def test_schedule_check_catches_straddles_and_gaps():
    ms = 1_000_000
    lights = (LightInterval(0, 0, 0, 0, 10 * ms), LightInterval(1, 1, 1, 10 * ms, 20 * ms),
              LightInterval(2, 2, 2, 21 * ms, 30 * ms))
    exps = (Exposure(0, 2 * ms, 4 * ms), Exposure(1, 9 * ms, 11 * ms), Exposure(2, 20 * ms, 22 * ms),
            Exposure(3, 35 * ms, 37 * ms))
    fl = B.frame_lights(Timeline(lights, exps, 10e6, None))
    assert fl[0].slot == 0 and fl[0].exact
    assert fl[1].slot is None and fl[1].slots == (0, 1) and fl[1].coverage == (0.5, 0.5)
    assert fl[2].slots == (2,) and fl[2].coverage == (0.5,) and not fl[2].exact  # half dark
    assert fl[3].slots == () and not fl[3].exact
    chk = B.check_schedule(fl, [0, 1, 2, 3, 4])
    assert (chk.exact, chk.straddling, chk.partial, chk.missing, chk.ok) == (1, 1, 2, 1, False)
    assert B.check_schedule(fl[:1], [5]).mismatched == 1
    # two overlapping pulses of one slot covering only the first half: not exact
    half = B.frame_lights(Timeline((LightInterval(0, 0, 0, 0, 5), LightInterval(0, 0, 0, 0, 5)),
                                   (Exposure(0, 0, 10),), 10.0, None))
    assert half[0].coverage == (0.5,) and not half[0].exact


def test_light_window_that_misses_the_exposure_is_detected(small_dome):
    """A plan whose LED pulse opens after the shutter: the check must fail (it can)."""
    plan = S.olat_plan(small_dome, None)
    late = tuple(P.Step(s.slot, 1, 1500, 2500) for s in plan.steps)  # shutter opens at 0.5 ms
    ctl, dev = _pair(60)
    S.load_plan(ctl, S.SequencePlan("late", plan.patterns, late, plan.sync), arm=True)
    ctl.trigger()
    ctl.wait(dev.clock)
    chk = B.check_schedule(B.frame_lights(dev.timeline()), plan.expected_slots())
    assert chk.partial == 6 and not chk.ok


def test_disconnect_mid_sequence_then_status_says_where_it_stopped(ndt931):
    plan = S.olat_plan(ndt931, 41)
    ctl, dev = _pair(931)
    S.load_plan(ctl, plan)
    ctl.trigger()
    dev.clock.advance(0.30)  # frame 21 of 41 at 72 Hz
    dev.disconnect()
    with pytest.raises(Disconnected, match="disconnected during GetStatus.*status\\(\\)"):
        ctl.status()
    dev.clock.advance(2.0)
    dev.reconnect()
    ctl.reconnect()
    st = ctl.status()
    assert st.state == P.State.FAULT and "HOST_LOST" in st.flag_names
    assert st.step == st.frame == 21 and st.n_steps == 41
    tl = dev.timeline()
    assert tl.stopped_ns is not None and len(tl.exposures) == 22
    frames = B.frame_lights(tl)
    assert [f.slot for f in frames[:21]] == list(range(21))
    # slots survive the replug: re-arm and run again
    ctl.arm()
    ctl.trigger()
    assert ctl.wait(dev.clock).state == P.State.DONE


def test_disconnect_during_upload_is_a_clear_error(small_dome):
    ctl, dev = _pair(60, faults=FaultPlan(disconnect_after=4))
    with pytest.raises(Disconnected, match="during SetPattern"):
        ctl.upload_pattern(0, pat.flat(small_dome))


def test_stop_keeps_position_and_flat_blue_repeats(small_dome):
    plan = S.flat_plan(small_dome, "blue", frames=0)  # until stopped
    assert plan.patterns[0].weights[:, 2].min() == 1.0 and plan.patterns[0].weights[:, :2].max() == 0.0
    ctl, dev = _pair(60)
    S.load_plan(ctl, plan)
    ctl.trigger()
    dev.clock.advance(1.0)
    ctl.stop()
    st = ctl.status()
    assert st.state == P.State.STOPPED and 72 <= st.frame <= 73 and st.repeat == st.frame
    chk = B.check_schedule(B.frame_lights(dev.timeline()), [0] * st.frame)
    assert chk.exact >= 72 and chk.straddling == 0


def test_upload_while_running_is_refused(small_dome):
    plan = S.flat_plan(small_dome, "white", frames=0)
    ctl, dev = _pair(60)
    S.load_plan(ctl, plan)
    ctl.trigger()
    with pytest.raises(DeviceError) as e:
        ctl.upload_pattern(0, plan.patterns[0])
    assert e.value.code == P.ErrorCode.BAD_STATE


def test_over_temperature_aborts(small_dome):
    plan = S.flat_plan(small_dome, "white", frames=0)
    ctl, dev = _pair(60)
    S.load_plan(ctl, plan)
    ctl.trigger()
    dev.clock.advance(0.1)
    dev.set_temperature(75.0)
    st = ctl.status()
    assert st.state == P.State.FAULT and "OVER_TEMP" in st.flag_names and st.temperature_c == 75.0


def test_sync_settings_and_sequence_input_errors(small_dome):
    from vhr.errors import InputError

    with pytest.raises(InputError, match="'exposure_ms'"):
        S.SyncSettings(hz=400, exposure_ms=2.0)
    with pytest.raises(InputError, match="'conditions'"):
        S.olat_plan(small_dome, 7)
    ctl, dev = _pair(60)
    with pytest.raises(InputError, match="'exposure_ms'"):
        ctl.configure_sync(hz=72, exposure_ms=14.0)
    assert S.olat_plan(small_dome, 4).patterns[0].n_leds == 60  # an even subset


def test_fake_on_a_real_clock_runs_in_real_time(small_dome):
    import time

    from vhr.hardware.fake import RealClock

    clock = RealClock()
    dev = FakeDomeDevice(n_leds=60, clock=clock, hid_interval_s=0.0)
    ctl = DomeController(dev)
    plan = S.flat_plan(small_dome, "blue", frames=7, sync=S.SyncSettings(hz=72))
    S.load_plan(ctl, plan)
    t = time.monotonic()
    ctl.trigger()
    st = ctl.wait(clock, poll_s=0.01, timeout_s=5)
    dt = time.monotonic() - t
    assert st.state == P.State.DONE and st.frame == 7
    assert 7 / 72 - 0.01 < dt < 7 / 72 + 0.5


def test_virtual_clock_is_deterministic(ndt931):
    a = _run_olat_with_faults(ndt931, 0.025, 0.025, seed=3)[1].stats
    b = _run_olat_with_faults(ndt931, 0.025, 0.025, seed=3)[1].stats
    assert a.retries > 0
    assert a == b


def _brute_force(lights, exposures):
    out = []
    for e in exposures:
        covered = {}  # slot -> set of lit nanoseconds (the timelines here are short)
        for li in lights:
            covered.setdefault(li.slot, set()).update(range(max(li.t_on, e.t_open), min(li.t_off, e.t_close)))
        out.append({s: len(t) for s, t in covered.items() if t})
    return out


def test_frame_lights_matches_brute_force_on_random_timelines():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    light = st.tuples(st.integers(0, 3), st.integers(0, 1000), st.integers(1, 300))
    exposure = st.tuples(st.integers(0, 1200), st.integers(1, 100))

    @settings(max_examples=200, deadline=None)
    @given(st.lists(light, max_size=12), st.lists(exposure, max_size=8))
    def check(ls, es):
        lights = tuple(LightInterval(s, 0, 0, a, a + d) for s, a, d in ls)
        exps = tuple(Exposure(i, a, a + d) for i, (a, d) in enumerate(es))
        got = B.frame_lights(Timeline(lights, exps, 1.0, None))
        want = _brute_force(lights, exps)
        for f, w, e in zip(got, want, exps):
            dur = e.t_close - e.t_open
            assert f.slots == tuple(sorted(w))
            assert f.coverage == tuple(w[s] / dur for s in f.slots)
            assert f.exact == (len(w) == 1 and next(iter(w.values())) == dur)

    check()


@pytest.mark.parametrize("window", [1, 4])
def test_stall_mid_upload_short_recovers_long_times_out(small_dome, np_rng, window):
    p = pat.from_weights(small_dome, np_rng.random((60, 3)))
    dev = FakeDomeDevice(n_leds=60, faults=FaultPlan(stall_after=4, stall_s=0.2))
    ctl = DomeController(dev, timeout_s=0.05, retries=8, window=window)
    ctl.upload_pattern(0, p)
    assert np.array_equal(dev.slot_levels(0), p.quantize()) and dev.stats.lost_in_stall >= 1
    assert ctl.status().error_flags & P.ErrorFlag.STALLED
    dev = FakeDomeDevice(n_leds=60, faults=FaultPlan(stall_after=4, stall_s=5.0))
    ctl = DomeController(dev, timeout_s=0.05, retries=8, window=window)
    with pytest.raises(Timeout, match="SetPattern.*9 attempts"):
        ctl.upload_pattern(0, p)
    assert dev.clock.now_ns() < 2e9  # gave up after the bounded retries, not at the stall's end
