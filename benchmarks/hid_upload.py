"""Upload 41 OLAT slots of 931 LEDs to the fake dome over a simulated 1 ms HID interval.

Each report takes one interval to the device and its acknowledgement one interval back.
Prints, for the controller's default window (go-back-N, 4 chunks in flight) and for
stop-and-wait (window 1, the baseline in the same run): the reports, the simulated upload
time, the host CPU time, and ratios against the 41-frame capture the upload prepares
(41 / 72 Hz, seed 5.2.1) and against the one-way wire minimum (reports x interval). Then
the same with 5 % of the reports dropped or corrupted in each direction.

    PYTHONPATH=. python benchmarks/hid_upload.py [--interval-ms 1] [--stage ndt-931] [--conditions 41]
"""

from __future__ import annotations

import argparse
import time

from vhr.commands.dome import load_dome
from vhr.hardware import DomeController, FakeDomeDevice, FaultPlan
from vhr.hardware.controller import DEFAULT_WINDOW
from vhr.hardware.sequencer import olat_plan


def upload(plan, n_leds, interval_s, faults=None, window=None):
    dev = FakeDomeDevice(n_leds=n_leds, hid_interval_s=interval_s, faults=faults)
    ctl = DomeController(dev, timeout_s=0.05, retries=8)
    ctl.window = ctl.window if window is None else window
    ctl.info()
    ctl.stats.reset()
    t_cpu = time.perf_counter()
    t0 = dev.clock.now_ns()
    for i, p in enumerate(plan.patterns):
        ctl.upload_pattern(i, p)
    sim_s = (dev.clock.now_ns() - t0) / 1e9
    return ctl.stats, sim_s, time.perf_counter() - t_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--interval-ms", type=float, default=1.0)
    ap.add_argument("--stage", default="ndt-931")
    ap.add_argument("--conditions", type=int, default=41)
    ap.add_argument("--hz", type=float, default=72.0)
    a = ap.parse_args()
    dome = load_dome(a.stage)
    plan = olat_plan(dome, a.conditions)
    capture_s = len(plan.patterns) / a.hz
    interval = a.interval_ms / 1000
    print(f"upload {len(plan.patterns)} slots x {dome.n_leds} LEDs x 3 ch x 16 bit over a {a.interval_ms:g} ms HID interval")
    base = None
    for window in (None, 1):
        st, sim_s, cpu_s = upload(plan, dome.n_leds, interval, window=window)
        label = "stop-and-wait (window 1)" if window == 1 else f"go-back-N (window {DEFAULT_WINDOW})"
        base = base or sim_s
        print(f"{label}: reports: {st.reports_sent} to the device ({st.reports_sent // len(plan.patterns)} per slot) "
              f"+ {st.replies} acknowledgements; simulated upload time {sim_s:.3f} s "
              f"({sim_s / len(plan.patterns) * 1000:.1f} ms per slot); host CPU {cpu_s:.3f} s")
        print(f"  ratio: upload / {len(plan.patterns)}-frame capture at {a.hz:g} Hz ({capture_s:.3f} s) = "
              f"{sim_s / capture_s:.2f}x; upload / one-way wire minimum ({st.reports_sent * interval:.3f} s) = "
              f"{sim_s / (st.reports_sent * interval):.2f}x; this / default window = {sim_s / base:.2f}x")
        st5, sim5, _ = upload(plan, dome.n_leds, interval, FaultPlan(drop=0.025, corrupt=0.025, seed=0), window)
        print(f"  with 5% of reports dropped/corrupted each way: {st5.reports_sent} reports, {st5.retries} "
              f"retransmitted, {st5.timeouts} timeouts, {sim5:.3f} s simulated = {sim5 / sim_s:.2f}x the clean upload")

if __name__ == "__main__":
    main()
