"""Byte transports between a driver and an instrument (real or emulated).

:mod:`~labrig.transport.base`: the :class:`Transport` interface (text, queries, IEEE-488.2
blocks, a timeout in s), its errors and the wire log (DEBUG on ``labrig.wire.<name>``);
:mod:`~labrig.transport.loopback`: in-process, to an emulator object;
:mod:`~labrig.transport.visa` and :mod:`~labrig.transport.serial`: pyvisa and pyserial.
"""

from labrig.transport.base import (WIRE_LOGGER, WIRE_PREVIEW_BYTES, Transport, TransportError,
                                   TransportTimeout, default_name, wire_preview)
from labrig.transport.loopback import LoopbackTransport

__all__ = ["Transport", "TransportError", "TransportTimeout", "LoopbackTransport", "default_name",
           "wire_preview", "WIRE_LOGGER", "WIRE_PREVIEW_BYTES"]
