"""The operator's side of ``topside calibrate`` over the key space, for the drivers that run the split system.

``topside calibrate`` (a ``calibrate`` mode request) drives its postures by itself and twice asks for a compass
swing (an Event ``calibrate_swing``: turn the vehicle one full circle). On the twin the operator's turn is a
``vehicle_yaw`` sim command. :class:`CalibrationOperator` answers each swing asked for once and tells when the
calibration has ended (one of ``CALIBRATE_DONE``). The Zenoh experiment driver and the soak both use it.
"""

from __future__ import annotations

from collections.abc import Callable

from protocol import Event
from topside.calibrate import CALIBRATE_DONE, SWING_RATE_DEG_S

__all__ = ["CalibrationOperator"]


class CalibrationOperator:
    """``events()``: the topside's Events since the ``calibrate`` request, oldest first; ``sim_command(action,
    **params)``: sends a twin command. Call :meth:`poll` while waiting."""

    def __init__(self, events: Callable[[], list[Event]], sim_command: Callable[..., None]) -> None:
        self._events = events
        self._sim_command = sim_command
        self._answered = 0

    def poll(self) -> Event | None:
        """Turn the vehicle a full circle for each compass swing asked for since the last poll; the event that
        ended the calibration, or None while it runs."""
        events = self._events()
        swings = sum(1 for e in events if e.code == "calibrate_swing")
        while self._answered < swings:
            self._answered += 1
            self._sim_command("vehicle_yaw", turn_deg=360.0, rate_deg_s=SWING_RATE_DEG_S)
        return next((e for e in events if e.code in CALIBRATE_DONE), None)
