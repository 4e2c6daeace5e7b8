"""The twin as a node: ``TwinNode.tick(now_s)`` steps the twin in real (or virtual) time and publishes it.

Published (protocol.keys.sim(arm_id, ...)): ``imu`` a ``SimImu`` (flattened (w, x, y, z) per segment-tip
BNO055, sensor order = segment order), ``load_cells`` a ``SimLoadCells`` (volts per tendon, index
``i * n_t + j``), ``truth`` a ``SimTruth`` (configuration, tip, tensions and the whole backbone,
``Twin.backbone_m()`` flattened). Subscribed: ``cmd``, ``SimCommand(action, params)``:

    payload {mass_kg}                 point_force {s_m, fx, fy, fz, duration_s} (starts now)
    servo_crc {id, count}             servo_no_answer {id, on}        servo_overload {id}
    loadcell_disconnect {channel}     loadcell_reconnect {channel}    (a disconnected channel reads 0.0 V)
    tendon_break {tendon}             tendon_repair {tendon}          reset_disturbances {}
    vehicle_yaw {turn_deg, rate_deg_s} (the vehicle turns about the vertical from now: every IMU's heading)
    vehicle_tilt {gx, gy, gz, duration_s} (the vehicle tilts until gravity runs along g in the base frame)

Commands arrive on the transport's thread; they are queued and applied at the start of the next tick.
Anything malformed is logged and ignored. IMU faults belong to the subsea node's own emulators.
"""

from __future__ import annotations

import logging
import math
import queue

import numpy as np

from firmware_bridge import xm430_table as xt
from protocol import ProtocolError, SimCommand, SimImu, SimLoadCells, SimTruth, decode, keys
from protocol.transport import Publisher, Received, Transport
from sim.twin import Twin

__all__ = ["TwinNode", "MAX_STEP_S", "RAIL_V"]

log = logging.getLogger(__name__)

MAX_STEP_S = 0.25
"""Longest time stepped in one tick: a stalled process resumes instead of replaying the gap at once."""
RAIL_V = 10.0
"""The LabJack's input range (+-10 V): load-cell voltages saturate there."""


class TwinNode:
    """Step machine around a ``Twin``. Context manager; ``close()`` is idempotent (the transport stays open)."""

    def __init__(self, twin: Twin, transport: Transport, arm_id: str, *, rate_hz: float = 100.0):
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.twin = twin
        self.transport = transport
        self.arm_id = arm_id
        self.rate_hz = float(rate_hz)
        self.publisher = Publisher(transport, "twin")
        self.key_imu = keys.sim(arm_id, "imu")
        self.key_load_cells = keys.sim(arm_id, "load_cells")
        self.key_truth = keys.sim(arm_id, "truth")
        self.key_cmd = keys.sim(arm_id, "cmd")
        self.disconnected: set[int] = set()
        """Load-cell channels whose cable is unplugged (read 0.0 V)."""
        self.commands_applied = 0
        self.commands_rejected = 0
        self._commands: queue.SimpleQueue[SimCommand] = queue.SimpleQueue()
        self._last_s: float | None = None
        self._subscription = None

    def start(self) -> TwinNode:
        """Subscribe to the command key (once)."""
        if self._subscription is None:
            self._subscription = self.transport.subscribe(self.key_cmd, self._on_command)
        return self

    def close(self) -> None:
        subscription, self._subscription = self._subscription, None
        if subscription is not None:
            subscription.close()

    def __enter__(self) -> TwinNode:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.close()

    # -- the step -------------------------------------------------------------------------------------
    def tick(self, now_s: float, *, publish: bool = True) -> None:
        """Apply queued commands, step the twin by the time since the last tick, publish.

        ``publish=False``: publish nothing this tick (in lockstep, a sample that no reader takes before the
        next one; see LockstepSystem.read_imus_at_control_rate). The sensors' noise is drawn all the same,
        so the readings that are published do not depend on how many were skipped."""
        self.start()
        while True:
            try:
                self._apply(self._commands.get_nowait())
            except queue.Empty:
                break
        if self._last_s is not None:
            dt_s = now_s - self._last_s
            if dt_s > MAX_STEP_S:
                log.warning("tick %.3f s after the last one; stepping only %.3f s", dt_s, MAX_STEP_S)
                dt_s = MAX_STEP_S
            if dt_s > 0.0:
                self.twin.step(dt_s)
        self._last_s = now_s
        self._publish(publish)

    def _publish(self, publish: bool = True) -> None:
        twin = self.twin
        wants = self.transport.has_subscribers
        if not (publish and (wants(self.key_imu) or wants(self.key_load_cells) or wants(self.key_truth))):
            twin.skip_sensor_sample()
            return
        quats = twin.imu_readings().ravel()
        volts = np.clip(twin.load_cell_voltages(), -RAIL_V, RAIL_V)
        for channel in self.disconnected:
            volts[channel] = 0.0
        parts = [quats, volts]
        truth = wants(self.key_truth)  # nobody listens in a lockstep run; over Zenoh, always sent
        if truth:
            q, tip, tensions = twin.q.ravel(), twin.tip_xyz(), twin.tensions_N()
            backbone = twin.backbone_m().ravel()
            parts += [q, tip, tensions, backbone]
        if not np.isfinite(np.concatenate(parts)).all():
            log.error("twin state is not finite at t = %.3f s; nothing published", twin.time_s)
            return
        send = self.publisher.send
        send(self.key_imu, SimImu(quats=quats.tolist()))
        send(self.key_load_cells, SimLoadCells(volts=volts.tolist()))
        if truth:
            send(self.key_truth, SimTruth(time_s=twin.time_s, q=q.tolist(), tip_xyz_m=tip.tolist(),
                                          tensions_N=tensions.tolist(), backbone_m=backbone.tolist()))

    # -- commands -------------------------------------------------------------------------------------
    def _on_command(self, sample: Received) -> None:
        try:
            message = decode(sample.payload)
        except ProtocolError as exc:
            self.commands_rejected += 1
            log.warning("ignored a malformed message on %s: %s", sample.key, exc)
            return
        if not isinstance(message, SimCommand):
            self.commands_rejected += 1
            log.warning("ignored a %s on %s (expected SimCommand)", type(message).__name__, sample.key)
            return
        self._commands.put(message)

    def _apply(self, command: SimCommand) -> None:
        handler = _ACTIONS.get(command.action)
        if handler is None:
            self.commands_rejected += 1
            log.warning("ignored unknown twin action %r (known: %s)", command.action, ", ".join(sorted(_ACTIONS)))
            return
        try:
            handler(self, command.params)
        except (KeyError, ValueError, TypeError) as exc:
            self.commands_rejected += 1
            log.warning("ignored twin command %s %s: %s", command.action, dict(command.params), exc)
            return
        self.commands_applied += 1
        log.info("twin command %s %s", command.action, dict(command.params))

    def _servo(self, params):
        bus = getattr(self.twin.servos, "bus", None)
        if bus is None:
            raise ValueError("the twin's servos are not XM430 emulators (sim.devices.attach_servos)")
        device_id = _index(params, "id", 0, 252)
        if device_id not in bus.servos:
            raise ValueError(f"no servo id {device_id} on the bus ({sorted(bus.servos)})")
        return bus.servos[device_id]

    def _payload(self, params) -> None:
        self.twin.set_tip_payload(float(params["mass_kg"]))

    def _point_force(self, params) -> None:
        now = self.twin.time_s
        duration = float(params["duration_s"])
        force = [float(params[name]) for name in ("fx", "fy", "fz")]
        self.twin.add_point_force(float(params["s_m"]), force, now, now + duration)

    def _vehicle_yaw(self, params) -> None:
        self.twin.yaw_vehicle(float(params["turn_deg"]), float(params["rate_deg_s"]))

    def _vehicle_tilt(self, params) -> None:
        self.twin.tilt_vehicle([float(params[name]) for name in ("gx", "gy", "gz")], float(params["duration_s"]))

    def _servo_crc(self, params) -> None:
        self._servo(params).corrupt_next_status(_index(params, "count", 0, 1_000_000))

    def _servo_no_answer(self, params) -> None:
        self._servo(params).no_answer = bool(params["on"])

    def _servo_overload(self, params) -> None:
        self._servo(params).inject_hardware_error(xt.HARDWARE_ERROR_OVERLOAD)

    def _loadcell_disconnect(self, params) -> None:
        self.disconnected.add(_index(params, "channel", 0, self.twin.geometry.n_tendons - 1))

    def _loadcell_reconnect(self, params) -> None:
        self.disconnected.discard(_index(params, "channel", 0, self.twin.geometry.n_tendons - 1))

    def _tendon_break(self, params) -> None:
        self.twin.break_tendon(_index(params, "tendon", 0, self.twin.geometry.n_tendons - 1), True)

    def _tendon_repair(self, params) -> None:
        self.twin.break_tendon(_index(params, "tendon", 0, self.twin.geometry.n_tendons - 1), False)

    def _reset_disturbances(self, params) -> None:
        """Payload, point forces, cut tendons, unplugged cells and servo comm faults all cleared.

        A servo's Hardware Error Status stays set: on an XM430 only a REBOOT clears it.
        """
        twin = self.twin
        twin.set_tip_payload(0.0)
        twin.clear_point_forces()
        for tendon in range(twin.geometry.n_tendons):
            twin.break_tendon(tendon, False)
        self.disconnected.clear()
        bus = getattr(twin.servos, "bus", None)
        if bus is not None:
            for servo in bus.servos.values():
                servo.no_answer = False
                servo.corrupt_next_status(0)


def _index(params, name: str, lo: int, hi: int) -> int:
    value = params[name]
    if not math.isfinite(value) or value != int(value) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {value!r}")
    return int(value)


_ACTIONS = {
    "payload": TwinNode._payload,
    "point_force": TwinNode._point_force,
    "servo_crc": TwinNode._servo_crc,
    "servo_no_answer": TwinNode._servo_no_answer,
    "servo_overload": TwinNode._servo_overload,
    "loadcell_disconnect": TwinNode._loadcell_disconnect,
    "loadcell_reconnect": TwinNode._loadcell_reconnect,
    "tendon_break": TwinNode._tendon_break,
    "tendon_repair": TwinNode._tendon_repair,
    "reset_disturbances": TwinNode._reset_disturbances,
    "vehicle_yaw": TwinNode._vehicle_yaw,
    "vehicle_tilt": TwinNode._vehicle_tilt,
}
