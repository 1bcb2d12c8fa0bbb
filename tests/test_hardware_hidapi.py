"""HidapiTransport against a mocked ``hid`` module (after liquidctl's MockHidapiDevice)."""

from __future__ import annotations

import struct
from collections import deque

import numpy as np
import pytest

from vhr.hardware import DomeController
from vhr.hardware import protocol as P
from vhr.hardware.errors import DeviceNotFound, Disconnected, ProtocolError, Timeout
from vhr.hardware.transport import HidapiTransport, enumerate_domes
from vhr.stage import patterns as pat
from vhr.stage.dome import Dome


class MockHidapiDevice:
    """A ``hid.device()`` stand-in: records writes, replays queued reads or asks a responder."""

    def __init__(self, module) -> None:
        self.module = module
        self.path = None
        self.sent: list[bytes] = []
        self.reads: list[tuple[int, int]] = []
        self.closed = False

    def open_path(self, path) -> None:
        if path in self.module.unopenable:
            raise OSError("open failed")
        self.path = path
        self.module.opened.append(self)

    def write(self, data) -> int:
        data = bytes(data)
        self.sent.append(data)
        if self.module.write_results:
            return self.module.write_results.popleft()
        if self.module.responder is not None:
            reply = self.module.responder(data)
            if reply is not None:
                self.module.queue.append(reply)
        return len(data)

    def read(self, max_length, timeout_ms=0):
        self.reads.append((max_length, timeout_ms))
        if self.module.queue:
            return list(self.module.queue.popleft())[:max_length]
        return []

    def error(self):
        return "mock: device unplugged"

    def close(self) -> None:
        self.closed = True


class MockHidModule:
    """A ``hid`` module stand-in: ``enumerate`` and ``device``."""

    def __init__(self, devices) -> None:
        self.devices = devices
        self.queue: deque[bytes] = deque()
        self.write_results: deque[int] = deque()
        self.responder = None
        self.opened: list[MockHidapiDevice] = []
        self.unopenable: set = set()

    def enumerate(self, vid=0, pid=0):
        return [d for d in self.devices if (not vid or d["vendor_id"] == vid) and (not pid or d["product_id"] == pid)]

    def device(self):
        return MockHidapiDevice(self)


def _entry(path, serial="A1", usage_page=P.USAGE_PAGE, vid=P.VENDOR_ID, pid=P.PRODUCT_ID):
    return {"path": path, "vendor_id": vid, "product_id": pid, "serial_number": serial, "release_number": 0x100,
            "manufacturer_string": "vhr", "product_string": "dome", "usage_page": usage_page, "usage": 1,
            "interface_number": 0}


def _auto_ack(data: bytes) -> bytes:
    msg = P.decode_report(data)
    if isinstance(msg, P.GetInfo):
        return P.encode_report(P.Info(1, 1, 2, 3, 60, 3, 16, 64, seq=msg.seq))
    held = msg.chunk_index + 1 if isinstance(msg, P.SetPattern) else 0  # the device's cumulative count
    return P.encode_report(P.Ack(msg.REPORT_ID, 0, held, seq=msg.seq))


@pytest.fixture
def hid():
    return MockHidModule([_entry(b"/dev/hidraw3", "A1"), _entry(b"/dev/hidraw4", "B2"),
                          _entry(b"/dev/hidraw5", "C3", usage_page=0x0001),  # keyboard-ish interface
                          _entry(b"/dev/hidraw6", "D4", vid=0x046D)])


def test_enumerate_filters_vid_pid_serial_and_usage_page(hid):
    assert [e.serial for e in enumerate_domes(hid)] == ["A1", "B2"]
    assert [e.path for e in enumerate_domes(hid, serial="B2")] == [b"/dev/hidraw4"]
    assert enumerate_domes(hid, serial="C3") == []
    assert "usage_page=0xff56" in enumerate_domes(hid)[0].line()


def test_open_by_serial_uses_open_path(hid):
    t = HidapiTransport.open(hid, serial="B2")
    assert hid.opened[-1].path == b"/dev/hidraw4" and t.entry.serial == "B2"


def test_no_device_and_unopenable_device_are_device_not_found(hid):
    with pytest.raises(DeviceNotFound, match="no dome controller.*serial 'Z9'"):
        HidapiTransport.open(hid, serial="Z9")
    hid.unopenable.add(b"/dev/hidraw3")
    with pytest.raises(DeviceNotFound, match="udev"):
        HidapiTransport.open(hid, serial="A1")


def test_info_sends_exactly_the_expected_bytes(hid):
    hid.responder = _auto_ack
    ctl = DomeController(HidapiTransport.open(hid), timeout_s=0.05)
    info = ctl.info()
    dev = hid.opened[-1]
    body = bytes([0x01, 0x01, 0x00]) + bytes(59)
    crc = P.crc16(body)
    assert dev.sent == [body + struct.pack("<H", crc)]
    assert dev.sent[0].hex() == "010100" + "00" * 59 + f"{crc & 0xFF:02x}{crc >> 8:02x}"
    assert dev.reads == [(64, 50)]
    assert (info.n_leds, info.slots, info.firmware) == (60, 16, "1.2.3")


def test_pattern_upload_bytes_are_the_encoded_chunks(hid):
    hid.responder = _auto_ack
    dome = Dome.make("t", 60, 2.0, 6)
    p = pat.from_weights(dome, np.random.default_rng(5).random((60, 3)))
    ctl = DomeController(HidapiTransport.open(hid))
    ctl.info()
    ctl.upload_pattern(2, p)
    sent = hid.opened[-1].sent[1:]
    expected = [P.encode_report(P.SetPattern(c.slot, c.chunk_index, c.chunk_count, c.values, seq=2 + i))
                for i, c in enumerate(P.pattern_chunks(2, p.quantize(16).reshape(-1)))]
    assert sent == expected and len(sent) == 7
    values = [v for raw in sent for v in P.decode_report(raw).values]
    assert values == p.quantize(16).reshape(-1).tolist()


def test_write_minus_one_is_a_disconnect_not_success(hid):
    hid.responder = _auto_ack
    ctl = DomeController(HidapiTransport.open(hid))
    hid.write_results.append(-1)
    with pytest.raises(Disconnected, match="write\\(\\) returned -1: mock: device unplugged"):
        ctl.info()
    assert ctl.stats.commands == 0 and ctl.stats.reports_sent == 0
    assert not hid.queue  # the mock never answered a report hidapi reported as failed


def test_short_write_is_a_protocol_error(hid):
    t = HidapiTransport.open(hid)
    hid.write_results.append(10)
    with pytest.raises(ProtocolError, match="sent 10 of 64"):
        t.write(P.encode_report(P.GetStatus()))
    with pytest.raises(ProtocolError, match="64 bytes"):
        t.write(b"\x01\x02")


def test_empty_read_is_a_timeout_and_the_same_bytes_are_resent(hid):
    ctl = DomeController(HidapiTransport.open(hid), timeout_s=0.01, retries=2)
    with pytest.raises(Timeout, match="3 attempts"):
        ctl.status()
    sent = hid.opened[-1].sent
    assert len(sent) == 3 and sent[0] == sent[1] == sent[2]
    assert hid.opened[-1].reads == [(64, 10)] * 3


def test_corrupted_reply_is_retried(hid):
    good = P.encode_report(P.Status(int(P.State.IDLE), seq=1))
    bad = bytearray(good)
    bad[5] ^= 0x40
    hid.queue.extend([bytes(bad), good])
    ctl = DomeController(HidapiTransport.open(hid))
    assert ctl.status().state == P.State.IDLE
    assert ctl.stats.corrupt_replies == 1 and ctl.stats.retries == 1


def test_read_error_and_reopen(hid):
    t = HidapiTransport.open(hid, serial="A1")
    first = hid.opened[-1]

    def boom(*a, **k):
        raise OSError("read error")

    first.read = boom
    with pytest.raises(Disconnected, match="read failed"):
        t.read(0.01)
    t.reopen()
    assert first.closed and hid.opened[-1] is not first and hid.opened[-1].path == b"/dev/hidraw3"
    hid.devices = []
    with pytest.raises(DeviceNotFound, match="after reconnect"):
        t.reopen()


def test_missing_hid_module_names_the_extra(monkeypatch):
    import builtins

    from vhr.hardware import transport

    real = builtins.__import__

    def fake_import(name, *a, **k):
        if name == "hid":
            raise ImportError("No module named 'hid'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(DeviceNotFound, match=r"vhr\[hid\]"):
        transport.import_hid()


def test_a_device_spewing_garbage_times_out_instead_of_hanging(hid):
    dome = Dome.make("t", 60, 2.0, 6)

    def garbage_after_chunk0(data):
        msg = P.decode_report(data)
        if isinstance(msg, P.GetInfo) or (isinstance(msg, P.SetPattern) and msg.chunk_index == 0):
            return _auto_ack(data)
        hid.queue.extend([bytes(64)] * 3)  # three malformed reports per chunk, never an Ack
        return None

    hid.responder = garbage_after_chunk0
    ctl = DomeController(HidapiTransport.open(hid), timeout_s=0.01, retries=3, window=4)
    with pytest.raises(Timeout, match="chunk 1 of slot 0 after 4 attempts"):
        ctl.upload_pattern(0, pat.flat(dome))
    assert ctl.stats.corrupt_replies > 10
