"""``vhr dome``: list, info, olat, flat, status (seed 3.6, 5.2.1).

``--fake`` or ``VHR_DOME=fake`` uses :class:`~vhr.hardware.fake.FakeDomeDevice` on a
real-time clock (a demo that takes as long as the real dome would);
``VHR_DOME_CLOCK=virtual`` puts the fake on a virtual clock (tests, CI: instant).
Hardware errors print one line and exit 1; bad input exits 2.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

from vhr.commands.common import add_common
from vhr.errors import check
from vhr.hardware.errors import HardwareError


def load_dome(name: str):
    """The stage preset ``name`` as a :class:`~vhr.stage.dome.Dome` (``vhr.stage.presets``)."""
    from vhr.stage.presets import list_stages, load_stage

    check(name in list_stages(), "vhr dome", "--stage", f"one of {list_stages()}", name)
    return load_stage(name)


def use_fake(args) -> bool:
    return bool(getattr(args, "fake", False)) or os.environ.get("VHR_DOME", "").strip().lower() == "fake"


def fake_clock():
    from vhr.hardware.fake import RealClock, VirtualClock

    return VirtualClock() if os.environ.get("VHR_DOME_CLOCK", "").lower() == "virtual" else RealClock()


def open_controller(args, n_leds: int = 931):
    """(controller, fake device or None, clock) for the leaf's flags."""
    from vhr.hardware.controller import DomeController
    from vhr.hardware.fake import FakeDomeDevice, RealClock

    check(args.timeout_ms > 0, "vhr dome", "--timeout-ms", "> 0", args.timeout_ms)
    check(args.retries >= 0, "vhr dome", "--retries", ">= 0", args.retries)
    check(1 <= args.window <= 64, "vhr dome", "--window", "in [1, 64]", args.window)
    if use_fake(args):
        clock = fake_clock()
        dev = FakeDomeDevice(n_leds=n_leds, clock=clock)
        return DomeController(dev, args.timeout_ms / 1000, args.retries, args.window), dev, clock
    from vhr.hardware.transport import HidapiTransport

    t = HidapiTransport.open(serial=args.serial)
    return DomeController(t, args.timeout_ms / 1000, args.retries, args.window), None, RealClock()


def _hardware_errors(fn):
    @functools.wraps(fn)
    def run(args) -> int:
        try:
            return fn(args)
        except HardwareError as exc:
            print(f"vhr dome {args.dome_command}: error: {exc}", file=sys.stderr)
            return 1
    return run


def _print_status(st) -> None:
    flags = ",".join(st.flag_names) or "none"
    print(f"state={st.state_name} step={st.step}/{st.n_steps} frame={st.frame} repeat={st.repeat} "
          f"flags={flags} temperature={st.temperature_c:.2f}C last_error={st.last_error}")


@_hardware_errors
def cmd_list(args) -> int:
    from vhr.hardware.protocol import PRODUCT_ID, USAGE_PAGE, VENDOR_ID

    if use_fake(args):
        print(f"{VENDOR_ID:04x}:{PRODUCT_ID:04x} serial=FAKE0001 usage_page=0x{USAGE_PAGE:04x} "
              "vhr fake dome controller path=fake:FAKE0001")
        return 0
    from vhr.hardware.transport import enumerate_domes, import_hid

    found = enumerate_domes(import_hid(), serial=args.serial)
    for e in found:
        print(e.line())
    if not found:
        print("no dome controller found (see docs/hid_protocol.md, Permissions)", file=sys.stderr)
        return 1
    return 0


@_hardware_errors
def cmd_info(args) -> int:
    ctl, _, _ = open_controller(args)
    try:
        i = ctl.info()
    finally:
        ctl.close()
    print(f"protocol={i.protocol} firmware={i.firmware} leds={i.n_leds} channels={i.channels} "
          f"slots={i.slots} max_steps={i.max_steps}")
    return 0


@_hardware_errors
def cmd_status(args) -> int:
    ctl, _, _ = open_controller(args)
    try:
        _print_status(ctl.status())
    finally:
        ctl.close()
    return 0


@_hardware_errors
def cmd_stop(args) -> int:
    ctl, _, _ = open_controller(args)
    try:
        ctl.stop()
        _print_status(ctl.status())
    finally:
        ctl.close()
    return 0


def _run_plan(args, dome, plan) -> int:
    from vhr.hardware import bridge
    from vhr.hardware.protocol import State
    from vhr.hardware.sequencer import load_plan

    ctl, dev, clock = open_controller(args, dome.n_leds)
    try:
        info = ctl.info()
        check(info.n_leds == dome.n_leds, f"vhr dome {args.dome_command}", "--stage",
              f"a stage with the device's {info.n_leds} LEDs", f"{args.stage} ({dome.n_leds} LEDs)")
        check(len(plan.patterns) <= info.slots, f"vhr dome {args.dome_command}", "--conditions",
              f"<= the device's {info.slots} pattern slots", len(plan.patterns))
        t0 = clock.now_ns()
        n = load_plan(ctl, plan)
        up_s = (clock.now_ns() - t0) / 1e9
        print(f"{plan.name}: uploaded {len(plan.patterns)} slots + {len(plan.steps)} steps in {n} reports, "
              f"{ctl.stats.retries} retries, {up_s:.3f} s")
        if args.no_run:
            print("armed; not triggered (--no-run)")
            return 0
        ctl.trigger()
        limit = plan.duration_s + 10.0 if plan.repeats else 0.0
        if not plan.repeats:
            print("running until 'vhr dome stop' (repeats = 0)")
            return 0
        st = ctl.wait(clock, poll_s=min(0.05, max(plan.duration_s / 4, 0.001)), timeout_s=limit)
        _print_status(st)
        ok = st.state == State.DONE
        if dev is not None:
            frames = bridge.frame_lights(dev.timeline())
            chk = bridge.check_schedule(frames, plan.expected_slots())
            print(chk.line())
            ok = ok and chk.ok
        return 0 if ok else 1
    finally:
        ctl.close()


@_hardware_errors
def cmd_olat(args) -> int:
    from vhr.hardware.sequencer import SyncSettings, olat_plan

    dome = load_dome(args.stage)
    sync = SyncSettings(hz=args.hz, exposure_ms=args.exposure_ms, delay_ms=args.delay_ms, guard_ms=min(0.25, args.delay_ms))
    plan = olat_plan(dome, args.conditions, sync, args.frames_per_condition, args.interview, not args.continuous)
    return _run_plan(args, dome, plan)


@_hardware_errors
def cmd_flat(args) -> int:
    from vhr.hardware.sequencer import SyncSettings, flat_plan

    dome = load_dome(args.stage)
    sync = SyncSettings(hz=args.hz, exposure_ms=args.exposure_ms, delay_ms=args.delay_ms, guard_ms=min(0.25, args.delay_ms))
    plan = flat_plan(dome, args.color, args.frames, sync, not args.continuous, args.level)
    return _run_plan(args, dome, plan)


def _device_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fake", action="store_true", help="use the simulated dome (same as VHR_DOME=fake)")
    p.add_argument("--serial", default=None, help="pick the controller with this USB serial number")
    p.add_argument("--timeout-ms", type=float, default=50.0, help="acknowledgement timeout per report (default 50)")
    p.add_argument("--retries", type=int, default=8, help="retransmissions per report (default 8)")
    p.add_argument("--window", type=int, default=4, help="pattern chunks in flight (default 4; 1 = stop-and-wait)")
    add_common(p)


def _sequence_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stage", default="ndt-931", help="stage preset (default ndt-931)")
    p.add_argument("--hz", type=float, default=72.0, help="camera frame rate (seed 3.6: 72)")
    p.add_argument("--exposure-ms", type=float, default=2.0, help="camera exposure (seed 3.6: 2 ms)")
    p.add_argument("--delay-ms", type=float, default=0.5, help="trigger pulse after each frame start (default 0.5)")
    p.add_argument("--continuous", action="store_true", help="LEDs on for whole frames instead of pulsed")
    p.add_argument("--no-run", action="store_true", help="upload and arm only")


def register(subparsers, groups) -> None:
    """Add the ``dome`` group: list, info, status, stop, olat, flat."""
    p = subparsers.add_parser("dome", help="drive the LED dome over USB HID (or --fake)",
                              description="Drive an LED dome controller over USB HID with vhr's lighting "
                                          "patterns (protocol: docs/hid_protocol.md). --fake or VHR_DOME=fake "
                                          "uses the simulated controller.")
    sub = p.add_subparsers(dest="dome_command", metavar="<dome command>")
    sub.required = True
    groups["dome"] = sub
    for name, help, func in (("list", "list connected dome controllers", cmd_list),
                             ("info", "firmware, LED count, channels, pattern slots", cmd_info),
                             ("status", "state, step, error flags, temperature", cmd_status),
                             ("stop", "LEDs off, sequence stopped where it is", cmd_stop)):
        leaf = sub.add_parser(name, help=help)
        _device_flags(leaf)
        leaf.set_defaults(func=func)
    leaf = sub.add_parser("olat", help="upload and run an OLAT sequence (seed 5.2.1)")
    _device_flags(leaf)
    _sequence_flags(leaf)
    leaf.add_argument("--conditions", type=int, default=41, help="OLAT conditions (default 41; evenly chosen subset)")
    leaf.add_argument("--frames-per-condition", type=int, default=1, help="frames per condition (default 1)")
    leaf.add_argument("--interview", action="store_true", help="append the interview lighting (seed 5.1)")
    leaf.set_defaults(func=cmd_olat)
    leaf = sub.add_parser("flat", help="pulse flat light in sync with the cameras (seed 3.6)")
    _device_flags(leaf)
    _sequence_flags(leaf)
    leaf.add_argument("--color", default="blue", help="white, blue, red, green (default blue)")
    leaf.add_argument("--level", type=float, default=1.0, help="intensity in [0, 1]")
    leaf.add_argument("--frames", type=int, default=72, help="frames to run (default 72 = 1 s; 0 = until stopped)")
    leaf.set_defaults(func=cmd_flat)
