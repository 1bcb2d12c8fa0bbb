"""USB HID transport over cython-hidapi (``pip install 'vhr[hid]'``, module ``hid``).

The ``hid`` module is passed in (``HidapiTransport.open(hid)``), so tests hand in a mock
(in the manner of liquidctl's ``MockHidapiDevice``) and importing vhr never needs it;
:func:`import_hid` imports it lazily with a message naming the extra. hidapi's
``write()`` returns -1 on failure instead of raising: that is checked on every report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vhr.hardware.errors import DeviceNotFound, Disconnected, ProtocolError
from vhr.hardware.protocol import PRODUCT_ID, REPORT_SIZE, USAGE_PAGE, VENDOR_ID


def import_hid():
    """The cython-hidapi ``hid`` module, or :class:`DeviceNotFound` naming the ``vhr[hid]`` extra."""
    try:
        import hid  # noqa: PLC0415 - optional dependency, imported on use
    except ImportError as exc:
        raise DeviceNotFound("the 'hid' module (cython-hidapi) is not installed: pip install 'vhr[hid]' "
                             "(or use --fake / VHR_DOME=fake)") from exc
    return hid


@dataclass(frozen=True)
class DeviceEntry:
    """One enumerated dome interface (a row of ``hid.enumerate()``)."""

    path: bytes
    vendor_id: int
    product_id: int
    serial: str
    product: str
    manufacturer: str
    usage_page: int
    interface: int

    def line(self) -> str:
        p = self.path.decode(errors="replace") if isinstance(self.path, bytes) else str(self.path)
        return (f"{self.vendor_id:04x}:{self.product_id:04x} serial={self.serial or '-'} "
                f"usage_page=0x{self.usage_page:04x} {self.manufacturer} {self.product} path={p}").strip()


def enumerate_domes(hid, vid: int = VENDOR_ID, pid: int = PRODUCT_ID, serial: str | None = None,
                    usage_page: int | None = USAGE_PAGE) -> list[DeviceEntry]:
    """Dome interfaces matching VID/PID, the serial (if given) and the vendor usage page."""
    out = []
    for d in hid.enumerate(vid, pid):
        if d.get("vendor_id") != vid or d.get("product_id") != pid:
            continue
        if serial is not None and (d.get("serial_number") or "") != serial:
            continue
        # usage_page is 0 where the platform's hidapi backend cannot read it (libusb): keep those
        if usage_page is not None and d.get("usage_page", 0) not in (usage_page, 0):
            continue
        out.append(DeviceEntry(d["path"], vid, pid, d.get("serial_number") or "", d.get("product_string") or "",
                               d.get("manufacturer_string") or "", int(d.get("usage_page", 0)),
                               int(d.get("interface_number", -1))))
    return out


class HidapiTransport:
    """64-byte reports over an opened ``hid.device()``.

    Reports carry their report id in byte 0, as hidapi expects for numbered reports:
    ``write()`` gets all 64 bytes and must return 64; ``read(64)`` returns them.
    """

    def __init__(self, hid, entry: DeviceEntry) -> None:
        self.hid = hid
        self.entry = entry
        self.dev = None
        self._open()

    @classmethod
    def open(cls, hid=None, vid: int = VENDOR_ID, pid: int = PRODUCT_ID, serial: str | None = None,
             usage_page: int | None = USAGE_PAGE) -> "HidapiTransport":
        """Open the first (or the ``serial``) dome; :class:`DeviceNotFound` if there is none."""
        hid = import_hid() if hid is None else hid
        found = enumerate_domes(hid, vid, pid, serial, usage_page)
        if not found:
            which = f" with serial {serial!r}" if serial else ""
            raise DeviceNotFound(f"no dome controller {vid:04x}:{pid:04x}{which} on usage page 0x{usage_page or 0:04x}; "
                                 "is it plugged in? (vhr dome list; --fake for the simulated one)")
        return cls(hid, found[0])

    def _open(self) -> None:
        dev = self.hid.device()
        try:
            dev.open_path(self.entry.path)
        except (OSError, IOError, ValueError) as exc:
            raise DeviceNotFound(f"cannot open dome at {self.entry.path!r}: {exc}; on Linux install "
                                 "vhr/hardware/udev/99-vhr-dome.rules (docs/hid_protocol.md, Permissions)") from exc
        self.dev = dev

    def write(self, report: bytes) -> None:
        if self.dev is None:
            raise Disconnected("dome transport is closed")
        if len(report) != REPORT_SIZE:
            raise ProtocolError(f"HidapiTransport.write(): 'report' must be {REPORT_SIZE} bytes, got {len(report)}")
        try:
            n = self.dev.write(bytes(report))
        except (OSError, IOError, ValueError) as exc:
            raise Disconnected(f"hid write failed: {exc}") from exc
        if n < 0:
            raise Disconnected(f"hid write() returned {n}: {self._error()}")
        if n != REPORT_SIZE:
            raise ProtocolError(f"hid write() sent {n} of {REPORT_SIZE} bytes")

    def read(self, timeout_s: float) -> bytes | None:
        if self.dev is None:
            raise Disconnected("dome transport is closed")
        try:
            data = self.dev.read(REPORT_SIZE, max(1, math.ceil(timeout_s * 1000)))
        except (OSError, IOError, ValueError) as exc:
            raise Disconnected(f"hid read failed: {exc}") from exc
        if not data:
            return None
        return bytes(data)

    def _error(self) -> str:
        err = getattr(self.dev, "error", None)
        try:
            return str(err()) if callable(err) else "no error text"
        except (OSError, IOError, ValueError):
            return "no error text"

    def close(self) -> None:
        if self.dev is not None:
            self.dev.close()
            self.dev = None

    def reopen(self) -> None:
        """After a replug: find the same device again (by serial, else VID/PID) and open it."""
        self.close()
        found = enumerate_domes(self.hid, self.entry.vendor_id, self.entry.product_id,
                                self.entry.serial or None, self.entry.usage_page or None)
        if not found:
            raise DeviceNotFound(f"dome {self.entry.serial or self.entry.path!r} not found after reconnect")
        self.entry = found[0]
        self._open()
