"""Typed errors of the dome controller (``vhr.hardware``).

All derive from :class:`HardwareError` (a :class:`vhr.errors.VhrError`); the CLI prints
them as one line and exits with code 1.
"""

from __future__ import annotations

from vhr.errors import VhrError


class HardwareError(VhrError, RuntimeError):
    """Base class of every error the dome controller raises."""


class DeviceNotFound(HardwareError):
    """No matching device, it cannot be opened (permissions: see docs/hid_protocol.md), or
    the ``hid`` module (``pip install 'vhr[hid]'``) is missing."""


class Disconnected(DeviceNotFound):
    """The device went away while in use (``write()`` returned -1, ``read()`` failed)."""


class Timeout(HardwareError):
    """No valid acknowledgement within the timeout, after every retry."""


class ProtocolError(HardwareError):
    """A malformed report: wrong length, bad CRC, unknown report id, bad field."""


class DeviceError(HardwareError):
    """The device answered with an error code (see ``vhr.hardware.protocol.ErrorCode``).

    Attributes: ``code`` (int), ``command`` (the report name it answered), ``detail`` (int).
    """

    def __init__(self, code: int, command: str = "", detail: int = 0, message: str | None = None) -> None:
        from vhr.hardware.protocol import error_name

        self.code = int(code)
        self.command = command
        self.detail = int(detail)
        text = message or (f"dome rejected {command or 'a command'}: error 0x{self.code:02x} "
                           f"{error_name(self.code)} (detail {self.detail})")
        super().__init__(text)
