"""Codec of vhr's dome HID protocol: exact round trips, strict decoding, CRC-16."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhr.hardware import protocol as P
from vhr.hardware.errors import ProtocolError

FAST = settings(max_examples=150, deadline=None)

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)


def _crc_reference(data: bytes) -> int:
    """Bitwise CRC-16/CCITT-FALSE, independent of binascii."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@st.composite
def set_pattern(draw):
    count = draw(st.integers(1, 0xFFFF))
    return P.SetPattern(draw(u16), draw(st.integers(0, count - 1)), count,
                        tuple(draw(st.lists(u16, min_size=1, max_size=P.VALUES_PER_CHUNK))), seq=draw(u8))


steps = st.builds(P.Step, u16, st.integers(1, 0xFFFF), u32, u32)


@st.composite
def set_sequence(draw):
    count = draw(st.integers(1, 0xFFFF))
    return P.SetSequence(draw(st.integers(0, count - 1)), count, draw(st.integers(1, 0xFFFF)), draw(u16),
                         tuple(draw(st.lists(steps, min_size=1, max_size=P.STEPS_PER_CHUNK))), seq=draw(u8))


messages = st.one_of(
    st.builds(P.GetInfo, seq=u8), st.builds(P.Arm, seq=u8), st.builds(P.Trigger, seq=u8),
    st.builds(P.Stop, seq=u8), st.builds(P.GetStatus, seq=u8), set_pattern(), set_sequence(),
    st.builds(P.CameraSync, st.integers(1, 0xFFFFFFFF), u32, u32, u32, st.integers(0, 3), seq=u8),
    st.builds(P.Ack, u8, u8, u16, seq=u8),
    st.builds(P.Info, u8, u8, u8, u8, st.integers(1, P.MAX_LEDS), st.integers(1, 4), u16, u16, seq=u8),
    st.builds(P.Status, st.sampled_from([int(s) for s in P.State]), u16, u32, u16, u16,
              st.integers(-32768, 32767), u8, u16, seq=u8),
)


def test_crc16_check_value_and_reference():
    assert P.crc16(b"123456789") == 0x29B1  # the catalogued check value of CRC-16/CCITT-FALSE
    assert _crc_reference(b"123456789") == 0x29B1
    body = bytes(range(62))
    assert P.crc16(body) == _crc_reference(body)


def test_golden_bytes_of_get_info():
    raw = P.encode_report(P.GetInfo(seq=7))
    body = bytes([0x01, 7, 0]) + bytes(59)
    assert raw == body + struct.pack("<H", _crc_reference(body))
    assert len(raw) == 64


def test_golden_bytes_of_camera_sync():
    raw = P.encode_report(P.CameraSync(72000, 2000, 500, 100, 1, seq=3))
    assert raw[:3] == bytes([0x04, 3, 17])
    assert raw[3:20] == struct.pack("<IIIIB", 72000, 2000, 500, 100, 1)
    assert not any(raw[20:62])


@FAST
@given(messages)
def test_every_report_type_round_trips_exactly(msg):
    raw = P.encode_report(msg)
    assert len(raw) == P.REPORT_SIZE
    back = P.decode_report(raw)
    assert back == msg and type(back) is type(msg)
    assert P.encode_report(back) == raw


def test_strategies_cover_every_report_type():
    seen = set()

    @settings(max_examples=300, deadline=None)
    @given(messages)
    def collect(m):
        seen.add(type(m))

    collect()
    assert seen == set(P.MESSAGES.values())


@FAST
@given(st.binary(min_size=0, max_size=80))
def test_random_bytes_raise_protocol_error_only(data):
    try:
        msg = P.decode_report(data)
    except ProtocolError:
        return
    assert P.encode_report(msg) == data  # the rare accepted string is canonical


@FAST
@given(st.lists(st.integers(-300, 300), min_size=64, max_size=64))
def test_lists_of_ints_as_hidapi_returns_raise_protocol_error_only(data):
    try:
        msg = P.decode_report(data)
    except ProtocolError:
        return
    assert list(P.encode_report(msg)) == data


def test_decode_accepts_the_list_hidapi_read_returns():
    raw = P.encode_report(P.Status(2, 5, 7, seq=9))
    assert P.decode_report(list(raw)) == P.Status(2, 5, 7, seq=9)


@FAST
@given(st.binary(min_size=62, max_size=62))
def test_random_bodies_with_valid_crc_decode_canonically_or_raise(body):
    data = body + struct.pack("<H", P.crc16(body))
    try:
        msg = P.decode_report(data)
    except ProtocolError:
        return
    assert P.encode_report(msg) == data


@FAST
@given(messages, st.integers(0, 63), st.integers(0, 7))
def test_any_single_bit_flip_is_rejected(msg, byte, bit):
    raw = bytearray(P.encode_report(msg))
    raw[byte] ^= 1 << bit
    with pytest.raises(ProtocolError):
        P.decode_report(bytes(raw))


@pytest.mark.parametrize("bad", [None, 5, 10**12, "x" * 64, b"", bytes(63), bytes(65), bytes(64), [256] * 64,
                                 [-1] * 64, [0.5] * 64, memoryview(bytes(64)), object()])
def test_decode_rejects_non_reports(bad):
    with pytest.raises(ProtocolError):
        P.decode_report(bad)


def _with_crc(body: bytes) -> bytes:
    body = body + bytes(62 - len(body))
    return body + struct.pack("<H", P.crc16(body))


@pytest.mark.parametrize("body, why", [
    (bytes([0x7F, 0, 0]), "unknown report id"),
    (bytes([0x01, 0, 60]), "payload length"),
    (bytes([0x01, 0, 1, 9]), "GetInfo payload"),
    (bytes([0x01, 0, 0, 0, 1]), "padding"),
    (bytes([0x02, 0, 6]) + struct.pack("<HHH", 0, 0, 1), "SetPattern payload"),
    (bytes([0x02, 0, 8]) + struct.pack("<HHHH", 0, 2, 2, 5), "chunk_index"),
    (bytes([0x03, 0, 20]) + struct.pack("<HHHHHHII", 0, 1, 1, 1, 0, 0, 0, 0), "frames"),
    (bytes([0x82, 0, 16]) + struct.pack("<BHIHHhBH", 9, 0, 0, 0, 0, 0, 0, 0), "state"),
])
def test_decode_names_what_is_wrong(body, why):
    with pytest.raises(ProtocolError, match=why):
        P.decode_report(_with_crc(body))


@pytest.mark.parametrize("msg", [
    P.GetInfo(seq=256), P.SetPattern(0, 0, 1, (70000,)), P.SetPattern(0, 0, 1, tuple(range(27))),
    P.SetPattern(0, 1, 1, (0,)), P.SetSequence(steps=()), P.CameraSync(freq_mhz=0),
    P.Info(n_leds=0), P.Status(state=17), P.Ack(code=-1),
])
def test_encode_rejects_fields_that_do_not_fit(msg):
    with pytest.raises(ProtocolError):
        P.encode_report(msg)


def test_chunking_covers_1024_leds_of_4_channels():
    levels = list(range(1024 * 4))
    chunks = P.pattern_chunks(3, [v & 0xFFFF for v in levels])
    assert len(chunks) == -(-4096 // 26) == 158
    flat = [v for c in chunks for v in P.decode_report(P.encode_report(c)).values]
    assert flat == levels
    assert {c.chunk_count for c in chunks} == {158}
    seqs = P.sequence_chunks([P.Step(i) for i in range(41)])
    assert len(seqs) == 11 and sum(len(c.steps) for c in seqs) == 41
