"""A dynamixel_sdk ``PortHandler`` that waits for the servos' answer instead of spinning on the port.

The SDK opens the serial port with ``timeout=0`` and reads in a loop until the status packet is in or
its packet timeout passes (``protocol2_packet_handler.rxPacket``): every wait for an answer burns a
whole CPU core. In a control process that runs under ``SCHED_FIFO`` that spin takes the core from
everything else of lower priority, on the twin's PC the servo emulator that has to answer. This handler
changes only the waiting: when no byte is there, ``readPort`` sleeps in ``select`` until one arrives or
the packet's own timeout is over (at most ``MAX_WAIT_S`` per call, so the SDK's loop keeps its say),
and returns what is there. Bytes, framing, timeouts and results are the SDK's.
"""

from __future__ import annotations

import select

from dynamixel_sdk import PortHandler

MAX_WAIT_S = 0.005
"""Longest single sleep in ``readPort``; the SDK checks its packet timeout between calls."""


class WaitingPortHandler(PortHandler):
    """``PortHandler`` whose ``readPort`` blocks (without spinning) until data or the packet timeout."""

    def readPort(self, length: int) -> bytes:
        data = self.ser.read(length)
        if data or length <= 0:
            return data
        remaining_ms = self.packet_timeout - self.getTimeSinceStart() if self.packet_timeout else 0.0
        wait_s = min(max(remaining_ms, 0.0) / 1e3, MAX_WAIT_S)
        if wait_s > 0.0:
            select.select([self.ser.fileno()], [], [], wait_s)
            data = self.ser.read(length)
        return data
