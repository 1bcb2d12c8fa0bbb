"""Drive an LED dome over USB HID with the patterns that drive vhr's simulator (seed 3.6, 5.2.1).

- :mod:`~vhr.hardware.protocol`: vhr's HID protocol (64-byte reports, CRC-16), the codec
  :func:`encode_report` / :func:`decode_report`; the table is in ``docs/hid_protocol.md``.
- :class:`DomeController`: info, upload_pattern, upload_sequence, configure_sync, arm,
  trigger, stop, status, each acknowledged, with timeouts and bounded retries.
- :class:`~vhr.hardware.transport.HidapiTransport` (cython-hidapi's ``hid`` module passed
  in) and :class:`~vhr.hardware.fake.FakeDomeDevice` (a device model with a virtual or
  real clock and fault injection; ``VHR_DOME=fake`` or ``--fake`` in the CLI).
- :mod:`~vhr.hardware.sequencer`: OLAT and flat-light sequences from ``vhr.stage.patterns``;
  :mod:`~vhr.hardware.bridge`: which pattern each camera frame saw, rendered in one call.
"""

from vhr.hardware.controller import DomeController, TransferStats
from vhr.hardware.errors import (
    DeviceError,
    DeviceNotFound,
    Disconnected,
    HardwareError,
    ProtocolError,
    Timeout,
)
from vhr.hardware.fake import FakeDomeDevice, FaultPlan, RealClock, VirtualClock
from vhr.hardware.protocol import decode_report, encode_report

__all__ = ["DomeController", "TransferStats", "DeviceError", "DeviceNotFound", "Disconnected", "HardwareError",
           "ProtocolError", "Timeout", "FakeDomeDevice", "FaultPlan", "RealClock", "VirtualClock",
           "decode_report", "encode_report"]
