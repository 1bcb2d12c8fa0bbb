"""Host side of the dome protocol: :class:`DomeController` (seed 3.6, 5.2.1).

Every call is one or more request/acknowledgement exchanges: the controller sends a
report with a fresh 8-bit sequence counter and waits up to ``timeout_s`` for the reply
with that counter; a lost or corrupted report or reply is retransmitted unchanged (same
counter, so the device answers a duplicate from its reply cache instead of executing it
twice), at most ``retries`` times, then :class:`Timeout`. A reply with an error code
raises :class:`DeviceError` at once.

Pattern uploads are the bulk of the traffic (108 reports per slot of 931 LEDs), so after
chunk 0 they keep ``window`` chunks in flight (go-back-N over the device's cumulative
chunk count), which halves the upload time over a 1 ms HID interval
(``benchmarks/hid_upload.py``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Iterable, Protocol

import numpy as np

from vhr.errors import check
from vhr.hardware import protocol as P
from vhr.hardware.errors import DeviceError, Disconnected, ProtocolError, Timeout
from vhr.stage.patterns import Pattern

log = logging.getLogger("vhr.hardware")
DEFAULT_WINDOW = 4  # pattern chunks in flight: saturates a 1 ms link, few resends under 5 % loss


class Transport(Protocol):
    """What a controller needs: whole 64-byte reports in and out."""

    def write(self, report: bytes) -> None: ...
    def read(self, timeout_s: float) -> bytes | None: ...
    def close(self) -> None: ...


@dataclass
class TransferStats:
    """Counters of a :class:`DomeController` (mutable; ``reset()`` zeroes them)."""

    commands: int = 0        # exchanges completed
    reports_sent: int = 0    # reports written, retransmissions included
    replies: int = 0         # valid replies received (stale ones included)
    retries: int = 0         # retransmissions
    timeouts: int = 0        # waits that ended without the expected reply
    corrupt_replies: int = 0
    stale_replies: int = 0   # valid replies to an earlier counter (late duplicates), ignored
    max_retries_one_report: int = 0

    def reset(self) -> None:
        for k in self.__dataclass_fields__:
            setattr(self, k, 0)


def levels_for(pattern: Pattern, n_leds: int, channels: int) -> np.ndarray:
    """(n_leds * channels,) uint16 levels of ``pattern`` as the device stores them:
    RGB for 3 channels, the brightest channel for 1 (monochrome LEDs), RGB + W = 0 for 4."""
    check(isinstance(pattern, Pattern), "upload_pattern()", "pattern", "a vhr.stage.patterns.Pattern", type(pattern).__name__)
    check(pattern.n_leds == n_leds, "upload_pattern()", "pattern", f"a pattern over the device's {n_leds} LEDs",
          f"{pattern.n_leds} LEDs ({pattern.name})")
    q = pattern.quantize(16)
    if channels == 1:
        q = q.max(axis=1, keepdims=True)
    elif channels == 4:
        q = np.concatenate([q, np.zeros((n_leds, 1), q.dtype)], axis=1)
    elif channels != 3:
        raise ProtocolError(f"upload_pattern(): device reports {channels} channels per LED; vhr drives 1, 3 or 4")
    return q.reshape(-1)


class DomeController:
    """Drives a dome controller over ``transport`` (:class:`~vhr.hardware.transport.HidapiTransport`
    or :class:`~vhr.hardware.fake.FakeDomeDevice`).

    timeout_s: wait for each acknowledgement; retries: retransmissions per report;
    window: pattern chunks in flight at once (1 = stop-and-wait for every report).
    """

    def __init__(self, transport: Transport, timeout_s: float = 0.05, retries: int = 8, window: int = DEFAULT_WINDOW) -> None:
        check(timeout_s > 0, "DomeController()", "timeout_s", "> 0 seconds", timeout_s)
        check(int(retries) >= 0, "DomeController()", "retries", ">= 0", retries)
        check(1 <= int(window) <= 64, "DomeController()", "window", "in [1, 64]", window)
        self.transport = transport
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.window = int(window)
        self.stats = TransferStats()
        self._seq = 0
        self._info: P.Info | None = None

    # -- one exchange -------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def exchange(self, msg: P.Message, expect: type[P.Message] = P.Ack) -> P.Message:
        """Send ``msg`` with a new counter and return the matching reply (retrying as above)."""
        msg = replace(msg, seq=self._next_seq())
        raw = P.encode_report(msg)
        name = type(msg).__name__
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
                self.stats.max_retries_one_report = max(self.stats.max_retries_one_report, attempt)
                log.debug("retry %d of %s (seq %d)", attempt, name, msg.seq)
            self._write(raw, name)
            reply = self._await(msg, expect)
            if reply is not None:
                self.stats.commands += 1
                return reply
        raise Timeout(f"dome did not acknowledge {name} (seq {msg.seq}) within {self.timeout_s * 1000:g} ms "
                      f"after {self.retries + 1} attempts")

    def _write(self, raw: bytes, name: str) -> None:
        try:
            self.transport.write(raw)
        except Disconnected as exc:
            raise Disconnected(f"dome disconnected during {name}: {exc}; reconnect and call "
                               "status() to see where the sequence stopped") from exc
        self.stats.reports_sent += 1

    def _read(self, name: str) -> P.Message | None | bool:
        """The next valid reply; None on a timeout, False for a malformed one."""
        try:
            data = self.transport.read(self.timeout_s)
        except Disconnected as exc:
            raise Disconnected(f"dome disconnected during {name}: {exc}; reconnect and "
                               "call status() to see where the sequence stopped") from exc
        if data is None:
            self.stats.timeouts += 1
            return None
        try:
            reply = P.decode_report(data)
        except ProtocolError as exc:
            self.stats.corrupt_replies += 1
            log.debug("discarding a malformed reply: %s", exc)
            return False
        self.stats.replies += 1
        return reply

    def _await(self, msg: P.Message, expect: type[P.Message]) -> P.Message | None:
        for _ in range(16):  # bounded: stale replies cannot keep us here forever
            reply = self._read(type(msg).__name__)
            if not reply:
                return None  # timeout or malformed: retransmit; a duplicate is answered from the cache
            if reply.seq != msg.seq:
                self.stats.stale_replies += 1
                continue
            if isinstance(reply, P.Ack) and reply.code:
                raise DeviceError(reply.code, type(msg).__name__, reply.detail)
            if not isinstance(reply, expect):
                raise ProtocolError(f"{type(msg).__name__}: expected {expect.__name__}, got {type(reply).__name__}")
            if isinstance(reply, P.Ack) and reply.acked_id != msg.REPORT_ID:
                raise ProtocolError(f"{type(msg).__name__}: acknowledgement names report 0x{reply.acked_id:02x}")
            return reply
        self.stats.timeouts += 1
        return None

    def _send_window(self, chunks: list[P.SetPattern], window: int) -> None:
        """Go-back-N for chunks 1.. of one slot (chunk 0, which opens the upload, went stop-and-wait).

        Up to ``window`` chunks are in flight; each Ack's detail is the device's count of
        chunks held (cumulative), so a lost Ack costs nothing; a gap (``OUT_OF_ORDER``) or a
        timeout resends from the first chunk the device lacks, at most ``retries`` times
        for any one chunk.
        """
        n, base, nxt, high, epoch, tries, idle = len(chunks), 1, 1, 1, 0, 0, 0
        sent: dict[int, int] = {}  # seq -> epoch it was sent in
        while base < n:
            while nxt < n and nxt - base < window:
                seq = self._next_seq()
                sent[seq] = epoch
                self._write(P.encode_report(replace(chunks[nxt], seq=seq)), "SetPattern")
                if nxt < high:
                    self.stats.retries += 1
                high = max(high, nxt + 1)
                nxt += 1
            reply = self._read("SetPattern")
            idle += 1
            if idle > 2 * window + 16:  # replies but no progress (garbage, stale): treat as a timeout
                reply = None
            elif reply is False:
                continue  # a later cumulative Ack, or the timeout, covers it
            elif reply is not None and (reply.seq not in sent or not isinstance(reply, P.Ack)
                                        or reply.acked_id != P.SetPattern.REPORT_ID):
                self.stats.stale_replies += 1
                continue
            gap = reply is not None and reply.code == P.ErrorCode.OUT_OF_ORDER
            if reply is not None and reply.code and not gap:
                raise DeviceError(reply.code, "SetPattern", reply.detail)
            if reply is not None:
                held = min(int(reply.detail), n)
                if held > base:
                    base, tries, idle = held, 0, 0
                if not gap or sent[reply.seq] != epoch:
                    continue  # progress, or a gap report from before the last go-back
            tries, idle = tries + 1, 0
            self.stats.max_retries_one_report = max(self.stats.max_retries_one_report, tries)
            if tries > self.retries:
                raise Timeout(f"dome did not take SetPattern chunk {base} of slot {chunks[0].slot} after "
                              f"{self.retries + 1} attempts")
            epoch, nxt = epoch + 1, base
            log.debug("go back to chunk %d of slot %d (%s)", base, chunks[0].slot, "gap" if gap else "timeout")
        self.stats.commands += n - 1

    # -- the API ---------------------------------------------------------------------------------
    def info(self) -> P.Info:
        """Firmware version, LED count, channels per LED, pattern slots, max sequence steps."""
        self._info = self.exchange(P.GetInfo(), P.Info)
        return self._info

    def _device(self) -> P.Info:
        return self._info or self.info()

    def upload_pattern(self, slot: int, pattern: Pattern) -> int:
        """Store ``pattern`` (quantized to 16 bits) in ``slot``; returns the chunks (reports, retries excluded).

        Chunk 0 goes stop-and-wait (it opens the upload), the rest ``window`` at a time."""
        info = self._device()
        check(isinstance(slot, (int, np.integer)) and 0 <= int(slot) < info.slots, "upload_pattern()", "slot",
              f"in [0, {info.slots - 1}]", slot)
        chunks = P.pattern_chunks(int(slot), levels_for(pattern, info.n_leds, info.channels))
        held = self.exchange(chunks[0]).detail  # opens the upload; acknowledged before the rest go out
        if held != 1:
            raise ProtocolError(f"upload_pattern(): the device holds {held} chunks after chunk 0, expected 1")
        if self.window > 1 and len(chunks) > 1:
            self._send_window(chunks, self.window)
        else:
            for c in chunks[1:]:
                held = self.exchange(c).detail
                if held != c.chunk_index + 1:
                    raise ProtocolError(f"upload_pattern(): the device holds {held} chunks after chunk "
                                        f"{c.chunk_index}, expected {c.chunk_index + 1}")
        return len(chunks)

    def upload_patterns(self, patterns: Iterable[Pattern], first_slot: int = 0) -> list[int]:
        """Upload patterns to consecutive slots; returns the slot ids."""
        slots = []
        for i, p in enumerate(patterns):
            self.upload_pattern(first_slot + i, p)
            slots.append(first_slot + i)
        return slots

    def upload_sequence(self, steps: Iterable[P.Step], repeats: int = 1) -> int:
        """Store the ordered steps, played ``repeats`` times (0: until stop()); returns the reports."""
        steps = tuple(steps)
        info = self._device()
        check(1 <= len(steps) <= info.max_steps, "upload_sequence()", "steps", f"1..{info.max_steps} steps", len(steps))
        check(0 <= int(repeats) <= 0xFFFF, "upload_sequence()", "repeats", "in [0, 65535] (0 = until stop)", repeats)
        for i, s in enumerate(steps):
            check(isinstance(s, P.Step) and 0 <= s.slot < info.slots, "upload_sequence()", f"steps[{i}]",
                  f"a Step with slot in [0, {info.slots - 1}]", s)
        chunks = P.sequence_chunks(steps, int(repeats))
        for c in chunks:
            self.exchange(c)
        return len(chunks)

    def configure_sync(self, hz: float = 72.0, exposure_ms: float = 2.0, delay_ms: float = 0.0,
                       pulse_ms: float = 0.1, active_low: bool = False) -> P.CameraSync:
        """Camera trigger: ``hz`` frames per second, ``exposure_ms`` shutter, pulse ``delay_ms``
        after each frame start (seed 3.6: 72 Hz, 2 ms)."""
        check(0 < hz <= 4_000_000, "configure_sync()", "hz", "in (0, 4e6]", hz)
        period_ms = 1000.0 / hz
        check(0 < exposure_ms and exposure_ms + max(delay_ms, 0) <= period_ms, "configure_sync()", "exposure_ms",
              f"in (0, {period_ms - max(delay_ms, 0):.4g}] (delay + exposure within the {period_ms:.4g} ms frame)", exposure_ms)
        check(delay_ms >= 0, "configure_sync()", "delay_ms", ">= 0", delay_ms)
        check(0 < pulse_ms <= period_ms, "configure_sync()", "pulse_ms", f"in (0, {period_ms:.4g}]", pulse_ms)
        msg = P.CameraSync(int(round(hz * 1000)), int(round(exposure_ms * 1000)), int(round(delay_ms * 1000)),
                           int(round(pulse_ms * 1000)), 1 | (2 if active_low else 0))
        self.exchange(msg)
        return msg

    def arm(self) -> None:
        self.exchange(P.Arm())

    def trigger(self) -> None:
        self.exchange(P.Trigger())

    def stop(self) -> None:
        self.exchange(P.Stop())

    def status(self) -> P.Status:
        """State, current step and frame, repeat, error flags, temperature."""
        return self.exchange(P.GetStatus(), P.Status)

    def wait(self, clock, poll_s: float = 0.05, timeout_s: float = 60.0) -> P.Status:
        """Poll status() every ``poll_s`` until the run is no longer ARMED/RUNNING."""
        t_end = clock.now_ns() + int(timeout_s * 1e9)
        while True:
            st = self.status()
            if st.state not in (P.State.RUNNING, P.State.ARMED):
                return st
            if clock.now_ns() >= t_end:
                raise Timeout(f"wait(): sequence still {st.state_name} after {timeout_s:g} s (step {st.step})")
            clock.sleep(poll_s)

    def reconnect(self) -> None:
        """Reopen the transport after a replug (same device, found again by serial)."""
        reopen = getattr(self.transport, "reopen", None)
        if reopen is not None:
            reopen()

    def close(self) -> None:
        self.transport.close()
