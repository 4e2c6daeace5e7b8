"""The subsea node: read every IMU once per cycle, publish one ImuBatch, report sensor faults as events.

Nothing else runs subsea: no estimation, no control. The node holds the liveliness token
``arm/<id>/alive/subsea`` from :meth:`SubseaNode.start` to :meth:`SubseaNode.close`, so topside sees
it vanish when the process dies (or, with the announced lease, when it freezes).
"""

from __future__ import annotations

import logging
import secrets
import time
from collections.abc import Callable
from typing import Any

from firmware_bridge.tca9548a import TCA9548A
from protocol import keys
from protocol.messages import Event, ImuBatch, ImuSample
from protocol.transport import Handle, Transport
from subsea_node.config import SubseaConfig
from subsea_node.sensors import SensorChannel, Transition

log = logging.getLogger(__name__)

_EVENT_LEVEL = {Transition.FAULT: "warning", Transition.RECOVERED: "info", Transition.READY: "info"}


def new_src() -> str:
    """``subsea:<4 hex digits>``: a fresh publisher identity per start."""
    return f"subsea:{secrets.token_hex(2)}"


class SubseaNode:
    """The step machine of the subsea process; ``bus`` is an ``smbus2.SMBus`` or an emulator."""

    def __init__(self, config: SubseaConfig, bus: Any, transport: Transport, *,
                 clock: Callable[[], float] = time.monotonic, clock_ns: Callable[[], int] = time.time_ns,
                 src: str | None = None) -> None:
        self.config = config
        self.clock_ns = clock_ns
        """Wall clock of the messages' ``t_ns`` (virtual in lockstep, like ``clock``)."""
        self.bus = bus
        self.transport = transport
        self.clock = clock
        self.src = src or new_src()
        self.imu_key = keys.imu(config.arm_id)
        self.event_key = keys.event(config.arm_id)
        self.alive_key = keys.alive(config.arm_id, "subsea")
        muxes = TCA9548A.group(bus, [m.address for m in config.muxes])
        self.muxes = {m.address: m for m in muxes}
        self.channels = [
            SensorChannel(s, self.muxes[s.mux], reinit=config.reinit, clock=clock) for s in config.sensors
        ]
        self.seq = 0
        self.event_seq = 0
        self.last_batch: ImuBatch | None = None
        self._token: Handle | None = None
        self._started = False
        self._closed = False

    # --- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        """Declare the liveliness token and begin every sensor; a sensor that fails is retried later."""
        if self._closed:
            raise RuntimeError("SubseaNode is closed")
        if self._started:
            return
        self._started = True
        self._token = self.transport.declare_token(self.alive_key)
        now_s = self.clock()
        for channel in self.channels:
            channel.start(now_s)
        self._publish_transitions()
        log.info("subsea node %s started: %d sensor(s), publishing on %s", self.src, len(self.channels),
                 self.imu_key)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for channel in self.channels:
            channel.close()
        if self._token is not None:
            try:
                self._token.close()
            except Exception:  # a dead transport must not stop the rest of the shutdown
                log.exception("undeclaring %s", self.alive_key)
            self._token = None

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> SubseaNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the cycle --------------------------------------------------------------------------------
    def tick(self, now_s: float) -> ImuBatch:
        """Read every sensor once and publish one ImuBatch (and an Event per fault or recovery)."""
        if not self._started:
            raise RuntimeError("SubseaNode.tick before start()")
        t_ns = self.clock_ns()
        samples = [channel.read(now_s) for channel in self.channels]
        self._check_stuck(now_s, samples)
        self.seq += 1
        batch = ImuBatch(seq=self.seq, t_ns=t_ns, src=self.src, sensors=samples)
        self.transport.publish(self.imu_key, batch)
        self.last_batch = batch
        self._publish_transitions()
        return batch

    def _check_stuck(self, now_s: float, samples: list[ImuSample]) -> None:
        """A sensor whose data froze while another's kept changing is reported stuck."""
        limit = self.config.stuck_cycles
        if limit <= 0 or len(self.channels) < 2:
            return
        frozen = [c.ok and c.unchanged_reads >= limit for c in self.channels]
        moving = [c.ok and c.unchanged_reads == 0 for c in self.channels]
        for i, channel in enumerate(self.channels):
            if frozen[i] and any(m for j, m in enumerate(moving) if j != i):
                channel.mark_stuck(now_s, channel.unchanged_reads + 1)
                samples[i] = channel.bad_sample()

    def _publish_transitions(self) -> None:
        for channel in self.channels:
            transition = channel.transition
            if transition is None:
                continue
            channel.transition = None
            text = channel.error if transition is Transition.FAULT else f"{channel.label}: ok"
            self.event_seq += 1
            event = Event(seq=self.event_seq, t_ns=self.clock_ns(), src=self.src,
                          level=_EVENT_LEVEL[transition], code=transition.value, text=text)
            self.transport.publish(self.event_key, event)

    # --- inspection ---------------------------------------------------------------------------------
    @property
    def ok_count(self) -> int:
        return sum(c.ok for c in self.channels)
