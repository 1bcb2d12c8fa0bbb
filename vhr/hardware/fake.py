"""A faithful dome controller in Python: :class:`FakeDomeDevice`, with a clock you drive.

It speaks the protocol of :mod:`vhr.hardware.protocol` byte for byte and is its own
transport (``write`` / ``read`` / ``close``, like :class:`~vhr.hardware.transport.HidapiTransport`),
so a :class:`~vhr.hardware.controller.DomeController` drives it unchanged. It keeps
pattern slots, plays sequences frame-locked to its camera-sync clock (seed 3.6: 72 Hz,
2 ms exposure), reports status, and injects faults: dropped and corrupted reports in
either direction, a stall, a disconnect.

Timing: every report takes one HID interval (default 1 ms, full-speed interrupt
endpoints) to reach the device and its reply one more to come back. With a
:class:`VirtualClock` (the default) waiting advances virtual time, so tests and
benchmarks are deterministic and instant; with :class:`RealClock` it sleeps (CLI demo).
Times are integer nanoseconds; frame ``j`` starts at ``t0 + j * 10**12 // freq_mhz``, so
frame timing never drifts.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from vhr.hardware import protocol as P
from vhr.hardware.errors import DeviceNotFound, Disconnected, ProtocolError

NS = 1_000_000_000


class VirtualClock:
    """A clock that only moves when told: ``sleep`` advances it instantly."""

    def __init__(self, start_ns: int = 0) -> None:
        self._t = int(start_ns)

    def now_ns(self) -> int:
        return self._t

    def sleep(self, seconds: float) -> None:
        self._t += max(0, int(round(seconds * NS)))

    def sleep_until(self, t_ns: int) -> None:
        self._t = max(self._t, int(t_ns))

    advance = sleep


class RealClock:
    """Wall-clock time (``time.monotonic_ns``); ``sleep`` really sleeps."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def sleep_until(self, t_ns: int) -> None:
        self.sleep((t_ns - self.now_ns()) / NS)

    advance = sleep


@dataclass(frozen=True)
class FaultPlan:
    """Faults a :class:`FakeDomeDevice` injects (seeded, reproducible).

    drop: probability that a report (either direction) is lost.
    corrupt: probability that a report (either direction) gets one bit flipped (bad CRC).
    seed: RNG seed of those draws.
    stall_after: after this many received reports the firmware stalls for ``stall_s``
        (reports arriving meanwhile are lost); None: never.
    disconnect_after: after this many received reports the device disconnects; None: never.
    """

    drop: float = 0.0
    corrupt: float = 0.0
    seed: int = 0
    stall_after: int | None = None
    stall_s: float = 0.0
    disconnect_after: int | None = None


@dataclass
class FakeStats:
    """Counters of a :class:`FakeDomeDevice` (mutable, for tests and benchmarks)."""

    received: int = 0          # host reports that reached the device intact
    replies: int = 0           # replies that reached the host intact (as sent)
    dropped_out: int = 0       # host -> device reports lost
    dropped_in: int = 0        # device -> host replies lost
    corrupted_out: int = 0
    corrupted_in: int = 0
    crc_rejects: int = 0       # reports the device discarded (bad CRC / malformed)
    duplicates: int = 0        # retransmissions answered from the reply cache
    lost_in_stall: int = 0


@dataclass(frozen=True)
class LightInterval:
    """LEDs showing ``slot`` (sequence step ``step``, frame ``frame``) during [t_on, t_off) ns."""

    slot: int
    step: int
    frame: int
    t_on: int
    t_off: int


@dataclass(frozen=True)
class Exposure:
    """Camera frame ``frame`` exposing during [t_open, t_close) ns (from the sync pulse)."""

    frame: int
    t_open: int
    t_close: int


@dataclass(frozen=True)
class Timeline:
    """What the last run did: light intervals and camera exposures, times in ns since trigger."""

    lights: tuple[LightInterval, ...]
    exposures: tuple[Exposure, ...]
    frame_period_ns: float
    stopped_ns: int | None  # time since trigger at which the run ended early (stop/fault), else None


@dataclass
class _Run:
    t0: int
    steps: tuple[P.Step, ...]
    repeats: int
    sync: P.CameraSync
    t_end: int | None = None  # absolute ns at which it ended (done, stopped, fault)


class FakeDomeDevice:
    """A simulated dome controller with ``n_leds`` LEDs of ``channels`` channels.

    Use it as the transport of a :class:`~vhr.hardware.controller.DomeController`.
    ``clock``: a :class:`VirtualClock` (default) or :class:`RealClock`; ``hid_interval_s``:
    the time one report takes each way; ``faults``: a :class:`FaultPlan`.
    """

    def __init__(self, n_leds: int = 931, channels: int = 3, slots: int = 256, max_steps: int = 1024,
                 clock=None, hid_interval_s: float = 0.001, faults: FaultPlan | None = None,
                 firmware: tuple[int, int, int] = (1, 0, 0), temperature_c: float = 31.5,
                 serial: str = "FAKE0001") -> None:
        self.n_leds, self.channels, self.n_slots, self.max_steps = int(n_leds), int(channels), int(slots), int(max_steps)
        self.clock = clock if clock is not None else VirtualClock()
        self.interval_ns = int(round(hid_interval_s * NS))
        self.faults = faults or FaultPlan()
        self.firmware = firmware
        self.temperature_c = float(temperature_c)
        self.serial = serial
        self.path = f"fake:{serial}".encode()
        self.stats = FakeStats()
        self._rng = np.random.default_rng(self.faults.seed)
        self._values = self.n_leds * self.channels
        self._chunks = -(-self._values // P.VALUES_PER_CHUNK)
        self._slot_data: dict[int, np.ndarray] = {}
        self._slot_next: dict[int, int] = {}  # chunks received in order in the slot's current upload
        self._seq_stage: list[P.Step | None] = []
        self._seq_meta: tuple[int, int] | None = None  # (n_steps, repeats) of the staged sequence
        self._sequence: tuple[tuple[P.Step, ...], int] | None = None
        self._sync: P.CameraSync | None = None
        self._state = P.State.IDLE
        self._flags = P.ErrorFlag.NONE
        self._last_error = 0
        self._run: _Run | None = None
        self._last_run: _Run | None = None
        self._outbox: deque[tuple[int, bytes]] = deque()  # (ready time ns, report)
        self._last_raw: bytes | None = None
        self._last_reply: P.Message | None = None
        self._connected = True
        self._stall_until = -1
        self._open = True

    # -- transport side ---------------------------------------------------------------------
    def write(self, report: bytes) -> None:
        """Send one 64-byte report (takes one HID interval); raises :class:`Disconnected`."""
        self._tick()
        if not self._connected:
            raise Disconnected("dome disconnected: write() returned -1 (fake device unplugged)")
        self.clock.sleep(self.interval_ns / NS)
        data = bytearray(report)
        if self._wire(data, "out") is not None:
            self._receive(bytes(data))

    def read(self, timeout_s: float) -> bytes | None:
        """The next reply, waiting up to ``timeout_s``; None on timeout; raises :class:`Disconnected`."""
        self._tick()
        if not self._connected:
            raise Disconnected("dome disconnected: read() failed (fake device unplugged)")
        deadline = self.clock.now_ns() + int(round(timeout_s * NS))
        if self._outbox and self._outbox[0][0] <= deadline:
            ready, data = self._outbox.popleft()
            self.clock.sleep_until(ready)
            return data
        self.clock.sleep_until(deadline)
        self._tick()
        if not self._connected:
            raise Disconnected("dome disconnected: read() failed (fake device unplugged)")
        return None

    def close(self) -> None:
        self._open = False

    def reopen(self) -> None:
        """Open again after :meth:`reconnect` (what a host does after a replug)."""
        if not self._connected:
            raise DeviceNotFound(f"dome {self.serial} not found (still unplugged)")
        self._open = True
        self._outbox.clear()

    # -- fault controls -----------------------------------------------------------------------
    def disconnect(self) -> None:
        """Unplug: a running sequence aborts where it is (LEDs off, state FAULT, HOST_LOST)."""
        self._update()
        if self._state in (P.State.RUNNING, P.State.ARMED):
            self._end_run(P.State.FAULT)
            self._flags |= P.ErrorFlag.HOST_LOST
        self._connected = False
        self._outbox.clear()

    def reconnect(self) -> None:
        """Plug back in; slots, sequence and the status of the aborted run are kept."""
        self._connected = True

    def stall(self, seconds: float) -> None:
        """The firmware stops answering for ``seconds`` (reports meanwhile are lost)."""
        self._stall_until = self.clock.now_ns() + int(round(seconds * NS))
        self._flags |= P.ErrorFlag.STALLED

    def set_temperature(self, celsius: float) -> None:
        """Above 70 degC the driver protects itself: LEDs off, run aborted, OVER_TEMP."""
        self.temperature_c = float(celsius)
        self._update()

    @property
    def connected(self) -> bool:
        return self._connected

    # -- inspection -----------------------------------------------------------------------------
    def slot_levels(self, slot: int) -> np.ndarray | None:
        """(n_leds, channels) uint16 levels of a completely uploaded slot, else None."""
        if slot in self._slot_data and self._slot_next.get(slot, 0) == self._chunks:
            return self._slot_data[slot].reshape(self.n_leds, self.channels).copy()
        return None

    @property
    def sequence(self) -> tuple[P.Step, ...] | None:
        return None if self._sequence is None else self._sequence[0]

    @property
    def sync(self) -> P.CameraSync | None:
        return self._sync

    def timeline(self) -> Timeline:
        """Light intervals and exposures of the last triggered run (up to now if still running)."""
        self._update()
        run = self._run or self._last_run
        if run is None:
            return Timeline((), (), 0.0, None)
        steps, sync = run.steps, run.sync
        per_rep = sum(s.frames for s in steps)
        total = per_rep * run.repeats if run.repeats else None
        end = run.t_end if run.t_end is not None else self.clock.now_ns()
        span = end - run.t0
        fstart = lambda j: (j * 10**12) // sync.freq_mhz  # noqa: E731 - exact, no drift
        step_of = np.repeat(np.arange(len(steps)), [s.frames for s in steps])
        lights, exposures = [], []
        j = 0
        while (total is None or j < total) and fstart(j) < span:
            st = steps[int(step_of[j % per_rep])]
            a, b = fstart(j), fstart(j + 1)
            on, off = (a, b) if st.light_us == 0 else (a + st.light_offset_us * 1000, a + (st.light_offset_us + st.light_us) * 1000)
            off = min(off, span)
            if on < off:
                lights.append(LightInterval(st.slot, int(step_of[j % per_rep]), j, on, off))
            t_open = a + sync.delay_us * 1000
            if t_open < span:
                exposures.append(Exposure(j, t_open, t_open + sync.exposure_us * 1000))
            j += 1
        early = run.t_end is not None and self._ended_early(run)
        return Timeline(tuple(lights), tuple(exposures), 10**12 / sync.freq_mhz, span if early else None)

    # -- firmware model ---------------------------------------------------------------------------
    def _draw(self, p: float) -> bool:
        return p > 0 and bool(self._rng.random() < p)

    def _flip(self, data: bytearray) -> None:
        i = int(self._rng.integers(len(data))) if data else 0
        if data:
            data[i] ^= 1 << int(self._rng.integers(8))

    def _tick(self) -> None:
        self._update()

    def _receive(self, raw: bytes) -> None:
        now = self.clock.now_ns()
        if now < self._stall_until:
            self.stats.lost_in_stall += 1
            return
        try:
            msg = P.decode_report(raw)
        except ProtocolError:
            self.stats.crc_rejects += 1
            self._flags |= P.ErrorFlag.CRC_ERRORS
            return
        self.stats.received += 1
        if raw == self._last_raw and self._last_reply is not None:
            self.stats.duplicates += 1
            reply = self._last_reply
        else:
            reply = self._handle(msg)
            self._last_raw, self._last_reply = raw, reply
        self._send(reply)
        f = self.faults
        if f.stall_after is not None and self.stats.received == f.stall_after:
            self.stall(f.stall_s)
        if f.disconnect_after is not None and self.stats.received == f.disconnect_after:
            self.disconnect()

    def _send(self, reply: P.Message) -> None:
        data = bytearray(P.encode_report(reply))
        corrupted = self._wire(data, "in")
        if corrupted is None:
            return
        if not corrupted:
            self.stats.replies += 1
        self._outbox.append((self.clock.now_ns() + self.interval_ns, bytes(data)))

    def _wire(self, data: bytearray, direction: str) -> bool | None:
        """The faulty link for one report going ``direction`` ("out": host -> device, "in"):
        None when it is dropped, else whether it was corrupted (``data`` flipped in place)."""
        if self._draw(self.faults.drop):
            setattr(self.stats, f"dropped_{direction}", getattr(self.stats, f"dropped_{direction}") + 1)
            return None
        if self._draw(self.faults.corrupt):
            setattr(self.stats, f"corrupted_{direction}", getattr(self.stats, f"corrupted_{direction}") + 1)
            self._flip(data)
            return True
        return False

    def _ack(self, msg: P.Message, code: int = 0, detail: int = 0) -> P.Ack:
        if code and code != P.ErrorCode.OUT_OF_ORDER:
            self._last_error = int(code)
        return P.Ack(msg.REPORT_ID, int(code), int(detail) & 0xFFFF, seq=msg.seq)

    def _period_ns(self) -> int:
        return 10**12 // self._sync.freq_mhz if self._sync else 0

    def _handle(self, msg: P.Message) -> P.Message:
        E = P.ErrorCode
        self._update()
        busy = self._state in (P.State.RUNNING, P.State.ARMED)
        if isinstance(msg, P.GetInfo):
            return P.Info(P.PROTOCOL_VERSION, *self.firmware, self.n_leds, self.channels, self.n_slots,
                          self.max_steps, seq=msg.seq)
        if isinstance(msg, P.GetStatus):
            return self._status(msg.seq)
        if isinstance(msg, P.SetPattern):
            if busy:
                return self._ack(msg, E.BAD_STATE)
            if msg.slot >= self.n_slots:
                return self._ack(msg, E.BAD_SLOT, msg.slot)
            want = min(P.VALUES_PER_CHUNK, self._values - msg.chunk_index * P.VALUES_PER_CHUNK)
            if msg.chunk_count != self._chunks or len(msg.values) != want:
                return self._ack(msg, E.BAD_CHUNK, msg.chunk_index)
            i, nxt = msg.chunk_index, self._slot_next.get(msg.slot, 0)
            if i == 0:  # a new upload of this slot
                self._slot_data[msg.slot] = np.zeros(self._values, np.uint16)
                nxt = 0
            elif i > nxt:  # a gap: an earlier chunk was lost; the host goes back to `nxt`
                return self._ack(msg, E.OUT_OF_ORDER, nxt)
            if i == nxt:
                s = i * P.VALUES_PER_CHUNK
                self._slot_data[msg.slot][s:s + len(msg.values)] = msg.values
                nxt += 1
                self._slot_next[msg.slot] = nxt
            return self._ack(msg, 0, nxt)  # i < nxt: a duplicate, acknowledged again
        if isinstance(msg, P.SetSequence):
            if busy:
                return self._ack(msg, E.BAD_STATE)
            n = msg.n_steps
            count = -(-n // P.STEPS_PER_CHUNK)
            want = min(P.STEPS_PER_CHUNK, n - msg.chunk_index * P.STEPS_PER_CHUNK)
            if n > self.max_steps or msg.chunk_count != count or len(msg.steps) != want:
                return self._ack(msg, E.BAD_SEQUENCE, msg.chunk_index)
            bad = [s.slot for s in msg.steps if s.slot >= self.n_slots]
            if bad:
                return self._ack(msg, E.BAD_SLOT, bad[0])
            if msg.chunk_index == 0 or self._seq_meta != (n, msg.repeats):
                self._seq_stage, self._seq_meta = [None] * n, (n, msg.repeats)
            s = msg.chunk_index * P.STEPS_PER_CHUNK
            self._seq_stage[s:s + len(msg.steps)] = msg.steps
            if all(x is not None for x in self._seq_stage):
                self._sequence = (tuple(self._seq_stage), msg.repeats)
            return self._ack(msg, 0, msg.chunk_index)
        if isinstance(msg, P.CameraSync):
            if busy:
                return self._ack(msg, E.BAD_STATE)
            period = 10**12 // msg.freq_mhz
            if (msg.delay_us + msg.exposure_us) * 1000 > period or msg.pulse_us * 1000 > period or msg.exposure_us == 0:
                return self._ack(msg, E.BAD_SYNC)
            self._sync = msg
            return self._ack(msg)
        if isinstance(msg, P.Arm):
            if self._state == P.State.RUNNING:
                return self._ack(msg, E.BAD_STATE)
            if self.temperature_c > 70.0:
                return self._ack(msg, E.OVER_TEMP)
            if self._sync is None:
                return self._ack(msg, E.NO_SYNC)
            if self._sequence is None:
                return self._ack(msg, E.NO_SEQUENCE)
            steps, _ = self._sequence
            for i, st in enumerate(steps):
                if self.slot_levels(st.slot) is None:
                    return self._ack(msg, E.EMPTY_SLOT, st.slot)
                if (st.light_offset_us + st.light_us) * 1000 > self._period_ns():
                    return self._ack(msg, E.BAD_SEQUENCE, i)
            self._state, self._flags, self._run = P.State.ARMED, P.ErrorFlag.NONE, None
            return self._ack(msg)
        if isinstance(msg, P.Trigger):
            if self._state != P.State.ARMED:
                return self._ack(msg, E.BAD_STATE, int(self._state))
            steps, repeats = self._sequence
            self._run = _Run(self.clock.now_ns(), steps, repeats, self._sync)
            self._state = P.State.RUNNING
            return self._ack(msg)
        if isinstance(msg, P.Stop):
            if self._state == P.State.RUNNING:
                self._end_run(P.State.STOPPED)
            elif self._state == P.State.ARMED:
                self._state = P.State.IDLE
            return self._ack(msg)
        return self._ack(msg, E.UNKNOWN_REPORT)  # a device-to-host report sent to the device

    def _position(self, run: _Run, t: int) -> tuple[int, int, int, bool]:
        """(frame, step, repeat, finished) at absolute time t."""
        frames = [s.frames for s in run.steps]
        per_rep = sum(frames)
        j = ((t - run.t0) * run.sync.freq_mhz) // 10**12
        if run.repeats and j >= per_rep * run.repeats:
            return per_rep * run.repeats, len(frames), run.repeats - 1, True
        rep, k = divmod(int(j), per_rep)
        step = int(np.searchsorted(np.cumsum(frames), k, side="right"))
        return int(j), step, rep, False

    def _ended_early(self, run: _Run) -> bool:
        return not self._position(run, run.t_end)[3]

    def _end_run(self, state: P.State, t: int | None = None) -> None:
        if self._run is not None:
            self._run.t_end = self.clock.now_ns() if t is None else t
            self._last_run = self._run
        self._state = state

    def _update(self) -> None:
        """Advance the firmware's view of the running sequence to the clock's now."""
        now = self.clock.now_ns()
        if self._state == P.State.RUNNING and self._run is not None:
            if self.temperature_c > 70.0:
                self._flags |= P.ErrorFlag.OVER_TEMP
                self._end_run(P.State.FAULT)
            elif now < self._stall_until:
                pass  # the sequencer runs from a hardware timer; only the USB side stalls
            else:
                per_rep = sum(s.frames for s in self._run.steps)
                if self._run.repeats and self._position(self._run, now)[3]:
                    t_done = self._run.t0 + -(-(per_rep * self._run.repeats * 10**12) // self._run.sync.freq_mhz)
                    self._end_run(P.State.DONE, t_done)

    def _status(self, seq: int) -> P.Status:
        run = self._run or self._last_run
        frame = step = rep = 0
        n_steps = len(self._sequence[0]) if self._sequence else 0
        if run is not None and self._state in (P.State.RUNNING, P.State.STOPPED, P.State.DONE, P.State.FAULT):
            t = run.t_end if run.t_end is not None else self.clock.now_ns()
            frame, step, rep, _ = self._position(run, t)
        return P.Status(int(self._state), step, frame & 0xFFFFFFFF, rep & 0xFFFF, int(self._flags),
                        int(round(self.temperature_c * 100)), self._last_error, n_steps, seq=seq)
