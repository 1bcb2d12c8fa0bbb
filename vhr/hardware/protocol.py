"""vhr's USB HID protocol for an LED dome controller: report types, codec and CRC-16.

No public protocol exists for such a dome (seed 3.6: flat blue light pulsed with 12
cameras at 72 Hz, 2 ms exposure; seed 5.2.1: 41 OLAT conditions), so vhr defines its own;
``docs/hid_protocol.md`` has the table. Every report is 64 bytes::

    byte 0       report id
    byte 1       sequence counter (the host's; a reply carries the counter it answers)
    byte 2       payload length L, 0..59
    bytes 3..61  payload (L bytes, then zeros)
    bytes 62..63 CRC-16/CCITT-FALSE of bytes 0..61 (poly 0x1021, init 0xFFFF), little-endian

Multi-byte fields are little-endian. :func:`decode_report` is strict: it accepts exactly
the byte strings :func:`encode_report` produces and raises :class:`ProtocolError` on
anything else (so ``encode_report(decode_report(b)) == b`` whenever decoding succeeds).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from typing import ClassVar

from vhr.hardware.errors import ProtocolError

REPORT_SIZE = 64
HEADER_SIZE = 3
MAX_PAYLOAD = REPORT_SIZE - HEADER_SIZE - 2  # 59
PROTOCOL_VERSION = 1

# USB identity: pid.codes' open-source VID with a test PID (replace with an allocated PID
# before shipping hardware), a vendor-defined usage page.
VENDOR_ID = 0x1209
PRODUCT_ID = 0x0001
USAGE_PAGE = 0xFF56
USAGE = 0x01

VALUES_PER_CHUNK = 26  # 16-bit levels per SetPattern report: (59 - 6) // 2
STEPS_PER_CHUNK = 4    # steps per SetSequence report: (59 - 8) // 12
MAX_LEDS = 0xFFFF // 4  # the chunk index is 16-bit: 16383 LEDs of 4 channels (>= 1,024 required)


def crc16(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection); ``crc16(b"123456789") == 0x29B1``."""
    return binascii.crc_hqx(bytes(data), init)


class State(IntEnum):
    """Device state in :class:`Status`."""

    IDLE = 0      # nothing armed
    ARMED = 1     # sequence checked, waiting for trigger
    RUNNING = 2   # sequence playing, camera sync running
    STOPPED = 3   # stopped by the host (Stop)
    DONE = 4      # all steps and repeats played
    FAULT = 5     # aborted by the device: see the error flags


class ErrorFlag(IntFlag):
    """Sticky error flags in :class:`Status` (cleared by the next Arm)."""

    NONE = 0
    HOST_LOST = 0x0001     # USB disconnect / suspend while running: LEDs off, sequence aborted
    OVER_TEMP = 0x0002     # LED driver too hot: LEDs off
    STALLED = 0x0004       # firmware watchdog fired (a stall)
    CRC_ERRORS = 0x0008    # at least one report with a bad CRC was discarded
    SYNC_OVERRUN = 0x0010  # a camera pulse came while the previous exposure was open


class ErrorCode(IntEnum):
    """Codes in :class:`Ack` (0 = success); :class:`DeviceError` carries them."""

    OK = 0
    BAD_LENGTH = 1        # payload length wrong for the report type
    UNKNOWN_REPORT = 2
    BAD_SLOT = 3          # slot id >= pattern slots
    BAD_CHUNK = 4         # chunk index/count inconsistent with the LED count or an earlier chunk
    BAD_SEQUENCE = 5      # too many steps, zero frames, inconsistent chunk
    EMPTY_SLOT = 6        # the sequence uses a slot that is not completely uploaded
    BAD_SYNC = 7          # exposure + delay longer than the frame period, frequency 0
    BAD_STATE = 8         # e.g. Trigger while not armed, upload while running
    OVER_TEMP = 9
    NO_SYNC = 10          # Arm before the camera sync was configured
    NO_SEQUENCE = 11      # Arm before a complete sequence was uploaded
    OUT_OF_ORDER = 12     # SetPattern chunk after a gap; detail = the next chunk the device needs


def error_name(code: int) -> str:
    try:
        return ErrorCode(code).name
    except ValueError:
        return "UNKNOWN"


def _u(name: str, value: int, bits: int, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < (1 << bits):
        raise ProtocolError(f"{where}: '{name}' must be an integer in [0, {(1 << bits) - 1}], got {value!r}")
    return value


@dataclass(frozen=True)
class Message:
    """Base of every report type; ``seq`` is the sequence counter in byte 1."""

    REPORT_ID: ClassVar[int] = 0
    FIXED: ClassVar[str] = ""  # struct format of the fixed payload fields (little-endian)
    CHECKED: ClassVar[bool] = False  # decode_report() runs validate() on what it decodes

    def _fixed(self) -> tuple[int, ...]:
        return tuple(getattr(self, f.name) for f in fields(self) if f.name not in ("seq", "values", "steps"))

    def payload(self) -> bytes:
        return struct.pack("<" + self.FIXED, *self._fixed()) if self.FIXED else b""

    @classmethod
    def from_payload(cls, seq: int, payload: bytes) -> "Message":
        size = struct.calcsize("<" + cls.FIXED)
        if len(payload) != size:
            raise ProtocolError(f"decode_report(): {cls.__name__} payload must be {size} bytes, got {len(payload)}")
        msg = cls(*struct.unpack("<" + cls.FIXED, payload), seq=seq) if cls.FIXED else cls(seq=seq)
        if cls.CHECKED:
            msg.validate()
        return msg

    def validate(self) -> None:
        """Raise :class:`ProtocolError` unless every field fits its wire width and rules."""
        fmt = {"B": 8, "H": 16, "I": 32, "h": 16}
        names = [f.name for f in fields(self) if f.name not in ("seq", "values", "steps")]
        _u("seq", self.seq, 8, type(self).__name__)
        for name, code in zip(names, self.FIXED):
            v = getattr(self, name)
            if code == "h":
                if not isinstance(v, int) or not -32768 <= v <= 32767:
                    raise ProtocolError(f"{type(self).__name__}: '{name}' must be an int16, got {v!r}")
            else:
                _u(name, v, fmt[code], type(self).__name__)


# -- host -> device -----------------------------------------------------------------------
@dataclass(frozen=True)
class GetInfo(Message):
    """Ask for :class:`Info`."""

    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x01


@dataclass(frozen=True)
class SetPattern(Message):
    """One chunk of a pattern slot: ``values`` are 16-bit levels, LED-major then channel
    (LED 0 R, G, B, LED 1 R, ...); chunk ``i`` holds levels ``[26 i, 26 i + len(values))``.

    Chunk 0 starts a new upload of the slot; the device takes the others only in order and
    acknowledges each with ``detail`` = the chunks it holds of this upload (a cumulative
    count), or ``OUT_OF_ORDER`` with ``detail`` = the chunk it needs after a gap."""

    slot: int = 0
    chunk_index: int = 0
    chunk_count: int = 1
    values: tuple[int, ...] = (0,)
    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x02
    FIXED: ClassVar[str] = "HHH"

    def payload(self) -> bytes:
        return super().payload() + struct.pack(f"<{len(self.values)}H", *self.values)

    @classmethod
    def from_payload(cls, seq: int, payload: bytes) -> "SetPattern":
        n = len(payload) - 6
        if n < 2 or n % 2 or n // 2 > VALUES_PER_CHUNK:
            raise ProtocolError(f"decode_report(): SetPattern payload must be 6 + 2k bytes, k in [1, {VALUES_PER_CHUNK}], got {len(payload)}")
        slot, idx, count = struct.unpack_from("<HHH", payload)
        msg = cls(slot, idx, count, struct.unpack_from(f"<{n // 2}H", payload, 6), seq=seq)
        msg.validate()
        return msg

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.values, tuple) or not 1 <= len(self.values) <= VALUES_PER_CHUNK:
            raise ProtocolError(f"SetPattern: 'values' must be a tuple of 1..{VALUES_PER_CHUNK} levels, got {len(self.values)}")
        for v in self.values:
            _u("values", v, 16, "SetPattern")
        if not (1 <= self.chunk_count and self.chunk_index < self.chunk_count):
            raise ProtocolError(f"SetPattern: 'chunk_index' must be < chunk_count >= 1, got {self.chunk_index}/{self.chunk_count}")


@dataclass(frozen=True)
class Step:
    """One sequence step: show ``slot`` for ``frames`` camera frames; within each frame the
    LEDs are on from ``light_offset_us`` for ``light_us`` after the frame start
    (``light_us == 0``: on for the whole frame)."""

    slot: int
    frames: int = 1
    light_offset_us: int = 0
    light_us: int = 0

    def validate(self) -> None:
        _u("slot", self.slot, 16, "Step")
        _u("frames", self.frames, 16, "Step")
        _u("light_offset_us", self.light_offset_us, 32, "Step")
        _u("light_us", self.light_us, 32, "Step")
        if self.frames < 1:
            raise ProtocolError(f"Step: 'frames' must be >= 1, got {self.frames}")


@dataclass(frozen=True)
class SetSequence(Message):
    """One chunk of the sequence: ``n_steps`` steps in all, played ``repeats`` times (0 = until Stop)."""

    chunk_index: int = 0
    chunk_count: int = 1
    n_steps: int = 1
    repeats: int = 1
    steps: tuple[Step, ...] = (Step(0),)
    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x03
    FIXED: ClassVar[str] = "HHHH"

    def payload(self) -> bytes:
        return super().payload() + b"".join(
            struct.pack("<HHII", s.slot, s.frames, s.light_offset_us, s.light_us) for s in self.steps)

    @classmethod
    def from_payload(cls, seq: int, payload: bytes) -> "SetSequence":
        n = len(payload) - 8
        if n < 12 or n % 12 or n // 12 > STEPS_PER_CHUNK:
            raise ProtocolError(f"decode_report(): SetSequence payload must be 8 + 12k bytes, k in [1, {STEPS_PER_CHUNK}], got {len(payload)}")
        head = struct.unpack_from("<HHHH", payload)
        steps = tuple(Step(*struct.unpack_from("<HHII", payload, 8 + 12 * i)) for i in range(n // 12))
        msg = cls(*head, steps=steps, seq=seq)
        msg.validate()
        return msg

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.steps, tuple) or not 1 <= len(self.steps) <= STEPS_PER_CHUNK:
            raise ProtocolError(f"SetSequence: 'steps' must be a tuple of 1..{STEPS_PER_CHUNK} steps, got {len(self.steps)}")
        for s in self.steps:
            if not isinstance(s, Step):
                raise ProtocolError(f"SetSequence: 'steps' must hold Step objects, got {type(s).__name__}")
            s.validate()
        if not (1 <= self.chunk_count and self.chunk_index < self.chunk_count and self.n_steps >= 1):
            raise ProtocolError(f"SetSequence: 'chunk_index' must be < chunk_count >= 1 and n_steps >= 1, "
                                f"got {self.chunk_index}/{self.chunk_count}, {self.n_steps}")


@dataclass(frozen=True)
class CameraSync(Message):
    """Camera trigger output: frequency in mHz (72 Hz = 72000), exposure, delay of the
    pulse after the frame start and pulse width in microseconds; flags bit 0 = output
    enabled, bit 1 = active low."""

    freq_mhz: int = 72000
    exposure_us: int = 2000
    delay_us: int = 0
    pulse_us: int = 100
    flags: int = 1
    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x04
    FIXED: ClassVar[str] = "IIIIB"
    CHECKED: ClassVar[bool] = True  # validated when decoded

    def validate(self) -> None:
        super().validate()
        if self.freq_mhz < 1 or self.flags & ~0x03:
            raise ProtocolError(f"CameraSync: 'freq_mhz' must be >= 1 and 'flags' use bits 0-1, got {self.freq_mhz}, {self.flags:#x}")


@dataclass(frozen=True)
class Arm(Message):
    """Check the sequence, slots and sync; go to ARMED."""

    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x05  # -> ARMED


@dataclass(frozen=True)
class Trigger(Message):
    """Start the armed sequence now (frame 0 starts when the device receives it)."""

    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x06  # -> RUNNING


@dataclass(frozen=True)
class Stop(Message):
    """LEDs off, sequence stopped where it is (state STOPPED)."""

    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x07  # -> STOPPED


@dataclass(frozen=True)
class GetStatus(Message):
    """Ask for :class:`Status`."""

    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x08  # answered by Status


# -- device -> host -----------------------------------------------------------------------
@dataclass(frozen=True)
class Ack(Message):
    """Acknowledgement of report ``acked_id`` with counter ``seq``; ``code`` 0 = OK."""

    acked_id: int = 0
    code: int = 0
    detail: int = 0
    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x80
    FIXED: ClassVar[str] = "BBH"


@dataclass(frozen=True)
class Info(Message):
    """Device info: protocol and firmware version, LED count, channels per LED, pattern slots, sequence steps."""

    protocol: int = PROTOCOL_VERSION
    fw_major: int = 0
    fw_minor: int = 0
    fw_patch: int = 0
    n_leds: int = 1
    channels: int = 3
    slots: int = 1
    max_steps: int = 1
    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x81
    FIXED: ClassVar[str] = "BBBBHBHH"
    CHECKED: ClassVar[bool] = True  # validated when decoded

    def validate(self) -> None:
        super().validate()
        if not (1 <= self.n_leds <= MAX_LEDS and 1 <= self.channels <= 4):
            raise ProtocolError(f"Info: 'n_leds' must be in [1, {MAX_LEDS}] and 'channels' in [1, 4], got {self.n_leds}, {self.channels}")

    @property
    def firmware(self) -> str:
        return f"{self.fw_major}.{self.fw_minor}.{self.fw_patch}"


@dataclass(frozen=True)
class Status(Message):
    """Device status: state, current step and frame (since Trigger), repeat, error flags,
    temperature in 0.01 degC, the last error code, the sequence length."""

    state: int = 0
    step: int = 0
    frame: int = 0
    repeat: int = 0
    error_flags: int = 0
    temperature_cdeg: int = 2500
    last_error: int = 0
    n_steps: int = 0
    seq: int = 0
    REPORT_ID: ClassVar[int] = 0x82
    FIXED: ClassVar[str] = "BHIHHhBH"
    CHECKED: ClassVar[bool] = True  # validated when decoded

    def validate(self) -> None:
        super().validate()
        if self.state not in set(State):
            raise ProtocolError(f"Status: 'state' must be one of {[int(s) for s in State]}, got {self.state}")

    @property
    def state_name(self) -> str:
        return State(self.state).name

    @property
    def flag_names(self) -> list[str]:
        return [f.name for f in ErrorFlag if f and self.error_flags & f]

    @property
    def temperature_c(self) -> float:
        return self.temperature_cdeg / 100.0


MESSAGES: dict[int, type[Message]] = {c.REPORT_ID: c for c in (
    GetInfo, SetPattern, SetSequence, CameraSync, Arm, Trigger, Stop, GetStatus, Ack, Info, Status)}
HOST_MESSAGES = (GetInfo, SetPattern, SetSequence, CameraSync, Arm, Trigger, Stop, GetStatus)
DEVICE_MESSAGES = (Ack, Info, Status)


def encode_report(msg: Message) -> bytes:
    """The 64-byte report for ``msg`` (its ``seq`` in byte 1); :class:`ProtocolError` if a field does not fit."""
    if type(msg) not in MESSAGES.values():
        raise ProtocolError(f"encode_report(): 'msg' must be a protocol message, got {type(msg).__name__}")
    msg.validate()
    payload = msg.payload()
    if len(payload) > MAX_PAYLOAD:  # cannot happen for validated messages; kept as a guard
        raise ProtocolError(f"encode_report(): payload must be <= {MAX_PAYLOAD} bytes, got {len(payload)}")
    body = bytes([msg.REPORT_ID, msg.seq, len(payload)]) + payload
    body += bytes(REPORT_SIZE - 2 - len(body))
    return body + struct.pack("<H", crc16(body))


def decode_report(data: bytes) -> Message:
    """Parse one 64-byte report; :class:`ProtocolError` on any malformed input (length,
    CRC, report id, payload length, non-zero padding, out-of-range fields)."""
    if not isinstance(data, (bytes, bytearray, memoryview, list, tuple)):  # bytes(10**12) would allocate
        raise ProtocolError(f"decode_report(): 'data' must be bytes or a list of ints, got {type(data).__name__}")
    if len(data) != REPORT_SIZE:
        raise ProtocolError(f"decode_report(): report must be {REPORT_SIZE} bytes, got {len(data)}")
    try:
        raw = bytes(data)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"decode_report(): 'data' must hold integers in [0, 255]: {exc}") from exc
    if len(raw) != REPORT_SIZE:
        raise ProtocolError(f"decode_report(): report must be {REPORT_SIZE} bytes, got {len(raw)}")
    (crc,) = struct.unpack_from("<H", raw, REPORT_SIZE - 2)
    if crc != crc16(raw[:-2]):
        raise ProtocolError(f"decode_report(): CRC mismatch (got 0x{crc:04x}, computed 0x{crc16(raw[:-2]):04x})")
    rid, seq, length = raw[0], raw[1], raw[2]
    cls = MESSAGES.get(rid)
    if cls is None:
        raise ProtocolError(f"decode_report(): unknown report id 0x{rid:02x}")
    if length > MAX_PAYLOAD:
        raise ProtocolError(f"decode_report(): payload length must be <= {MAX_PAYLOAD}, got {length}")
    if any(raw[HEADER_SIZE + length:REPORT_SIZE - 2]):
        raise ProtocolError(f"decode_report(): padding after the {length}-byte payload must be zero")
    return cls.from_payload(seq, raw[HEADER_SIZE:HEADER_SIZE + length])


def report_name(report_id: int) -> str:
    cls = MESSAGES.get(report_id)
    return cls.__name__ if cls else f"report 0x{report_id:02x}"


# -- chunking -----------------------------------------------------------------------------
def pattern_chunks(slot: int, levels) -> list[SetPattern]:
    """Split a flat sequence of 16-bit levels into :class:`SetPattern` reports (seq 0)."""
    vals = [int(v) for v in levels]
    if not vals:
        raise ProtocolError("pattern_chunks(): 'levels' must not be empty")
    count = -(-len(vals) // VALUES_PER_CHUNK)
    _u("chunk_count", count, 16, "pattern_chunks()")
    return [SetPattern(slot, i, count, tuple(vals[i * VALUES_PER_CHUNK:(i + 1) * VALUES_PER_CHUNK]))
            for i in range(count)]


def sequence_chunks(steps, repeats: int = 1) -> list[SetSequence]:
    """Split steps into :class:`SetSequence` reports (seq 0)."""
    steps = tuple(steps)
    if not steps:
        raise ProtocolError("sequence_chunks(): 'steps' must not be empty")
    count = -(-len(steps) // STEPS_PER_CHUNK)
    _u("n_steps", len(steps), 16, "sequence_chunks()")
    return [SetSequence(i, count, len(steps), repeats, steps[i * STEPS_PER_CHUNK:(i + 1) * STEPS_PER_CHUNK])
            for i in range(count)]
