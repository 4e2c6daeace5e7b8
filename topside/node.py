"""The topside node: estimation, control, tension supervision, safety, set-points, telemetry.

A step machine (DESIGN.md section 2): ``tick(now_s)`` reads what arrived (IMU batches, commands,
liveliness), reads the servos and the load cells, estimates the configuration, updates the safety
mode, and only when ACTIVE computes and writes new tendon goals; then it publishes ``ArmState``. The
same code runs against hardware, the twin's emulators in lockstep, and real processes over Zenoh.

Nothing here moves a motor blind: in any mode but ACTIVE no goal is written, except while relaxing,
which only pays tendons out and only with working load cells.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from firmware_bridge import xm430_table as xt
from firmware_bridge.errors import DeviceError, LoadCellError, ServoCommError, ServoError, ServoHardwareError
from firmware_bridge.servo_bus import TendonMap
from protocol import (
    ArmState,
    Event,
    ImuBatch,
    ModeCommand,
    ProtocolError,
    Received,
    Setpoint,
    StiffnessCommand,
    Transport,
    decode,
    keys,
)
from protocol.transport import Publisher
from topside.calibration import CalibrationError, load_calibration, save_calibration
from topside.config import TopsideConfig
from topside.controllers import make_controller
from topside.estimation import EstimationError, Estimator, quaternion_conjugate, quaternion_multiply
from topside.ik import solve_ik
from topside.kinematics import canonical, rotation_to_quaternion
from topside.safety import SafetyMachine
from topside.tension import TensionSupervisor

log = logging.getLogger(__name__)

MAX_PENDING_COMMANDS = 256
EVENTS_PER_CODE_PER_S = 5.0


def _rpy_quaternion(rpy_deg) -> np.ndarray:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), angles in degrees (the configuration's edge)."""
    r, p, y = (math.radians(float(v)) for v in rpy_deg)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rot = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                    [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                    [-sp, cp * sr, cp * cr]])
    return rotation_to_quaternion(rot)


def _mean_quaternions(samples: np.ndarray) -> np.ndarray:
    """Average of nearby unit quaternions (m, ..., 4), sign-aligned to the first, renormalised."""
    signs = np.sign(np.sum(samples * samples[:1], axis=-1, keepdims=True))
    mean = np.mean(samples * np.where(signs == 0, 1.0, signs), axis=0)
    return mean / np.linalg.norm(mean, axis=-1, keepdims=True)


class _EventLimiter:
    """At most a few events per code per second; the rest are counted and reported later."""

    def __init__(self, per_s: float) -> None:
        self.per_s = per_s
        self._tokens: dict[str, float] = {}
        self._last: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    def allow(self, code: str, now_s: float) -> bool:
        tokens = self._tokens.get(code, self.per_s)
        tokens = min(self.per_s, tokens + (now_s - self._last.get(code, now_s)) * self.per_s)
        self._last[code] = now_s
        if tokens >= 1.0:
            self._tokens[code] = tokens - 1.0
            return True
        self._tokens[code] = tokens
        self.suppressed[code] = self.suppressed.get(code, 0) + 1
        return False


class TopsideNode:
    """See the module docstring. ``servos`` is a :class:`firmware_bridge.servo_bus.ServoBus` (or one on a
    loopback port); ``load_cells`` a :class:`firmware_bridge.labjack.LoadCells`."""

    def __init__(self, config: TopsideConfig, transport: Transport, servos, load_cells, *,
                 clock_ns: Callable[[], int] = time.time_ns, src: str | None = None) -> None:
        self.config = config
        self.transport = transport
        self.servos = servos
        self.load_cells = load_cells
        self.geometry = config.geometry
        self.arm_id = config.arm_id
        n, n_t = self.geometry.n_segments, self.geometry.n_tendons
        self.publisher = Publisher(transport, "topside", src=src, clock_ns=clock_ns)
        self.estimator = Estimator(self.geometry, base_quat_wxyz=_rpy_quaternion(config.base.fixed_rpy_deg))
        self._base_mount = _rpy_quaternion(config.base.imu_mount_rpy_deg)
        self._base_quat: np.ndarray | None = None
        self.controller = make_controller(config.control.controller, self.geometry, config.control, config.model,
                                          config.limits)
        self.supervisor = TensionSupervisor(config.limits, n_t, config.control.alpha_m_per_N)
        self.safety = SafetyMachine()
        self.tendon_map: TendonMap | None = None
        self.l_cmd = np.zeros(n_t)
        self._rest_lengths = np.cumsum(self.geometry.segment_lengths_m)[:, None]
        self.q = np.zeros((n, 2))
        self.q_valid = False
        self.q_goal = np.zeros((n, 2))
        self.tip_goal: np.ndarray | None = None
        self.tip_xyz_m = np.zeros(3)
        """The tip position of ``q`` (m, base frame) at the last cycle, zeros while ``q`` is not valid."""
        self.setpoint_id = 0
        self.tensions = np.zeros(n_t)
        self.motor_ticks = np.zeros(n_t, dtype=np.int64)
        self.relaxing = False
        self._lock = threading.Lock()
        self._latest_batch: Received | None = None
        self._commands: deque[Received] = deque()
        self._dropped_commands = 0
        self._subsea_alive: bool | None = None
        self._last_valid_imu_s: float | None = None
        self._last_batch_quats: np.ndarray | None = None
        self._imu_seq = 0
        self._imu_src = ""
        self._last_control_s: float | None = None
        self._servo_errors = 0
        self._servo_recover_at = 0.0
        self._servo_connected = False
        self._loadcells_connected = False
        self._current_warn = np.zeros(n_t, bool)
        self._last_seq: dict[tuple[str, str], int] = {}
        self._limiter = _EventLimiter(EVENTS_PER_CODE_PER_S)
        self._zero_requested = config.safety.auto_zero
        self._calibration: dict | None = None
        self._positions_read = False
        """A saved zero taken back at start, applied once data and servo positions are in (_try_resume)."""
        self._zero_samples: list[tuple[np.ndarray, np.ndarray | None]] = []
        self._handles = []
        self._started = False
        self._closed = False
        self.control_period_s = 1.0 / config.control.rate_hz
        self.cycles = 0
        self.writes = 0
        self.e2e_ns: deque[int] = deque(maxlen=200_000)
        """ImuBatch read time (subsea clock) to goals written, for each control write on a new batch."""
        self._batch_t_ns: int | None = None
        self.missed_spans_s: list[tuple[float, float, int]] = []
        """Where the first 1000 missed deadlines fell on the monotonic clock, as (start, end, deadlines):
        (read, write, 1) of each goal write later than one control period after its batch's read (the read
        time converted from the subsea clock), and the stretch and length of each run of batches never used."""
        self.batches_superseded = 0
        """ImuBatches that arrived while an earlier one was still waiting for a tick (the earlier one is dropped)."""
        self.batches_skipped = 0
        """Gaps in the subsea node's sequence numbers: batches never used (lost on the way or superseded)."""
        self.wake = threading.Event()
        """Set whenever an ImuBatch arrives, so an event-driven runner can tick at once."""

    # -- lifecycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """Subscribe, declare the liveliness token, connect the devices (failures become hold causes)."""
        if self._started:
            return
        self._started = True
        t = self.transport
        self._handles.append(t.subscribe(keys.imu(self.arm_id), self._on_imu))
        self._handles.append(t.subscribe(f"{keys.arm(self.arm_id)}/cmd/*", self._on_command))
        self._handles.append(t.watch_liveliness(keys.alive(self.arm_id, "subsea"), self._on_liveliness))
        self._handles.append(t.declare_token(keys.alive(self.arm_id, "topside")))
        self._connect_servos(0.0)
        self._connect_load_cells()
        self._event("info", "started", f"topside started, controller {self.controller.name}")
        self._load_calibration()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for handle in self._handles:
            handle.close()
        self._handles.clear()

    def __enter__(self) -> TopsideNode:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- inbox (transport threads) -------------------------------------------------------------------------
    def _on_imu(self, sample: Received) -> None:
        with self._lock:
            if self._latest_batch is not None:
                self.batches_superseded += 1
            self._latest_batch = sample
        self.wake.set()

    def _on_command(self, sample: Received) -> None:
        with self._lock:
            if len(self._commands) >= MAX_PENDING_COMMANDS:
                self._commands.popleft()
                self._dropped_commands += 1
            self._commands.append(sample)

    def _on_liveliness(self, key: str, alive: bool) -> None:
        with self._lock:
            self._subsea_alive = alive
        self.wake.set()

    # -- the cycle ---------------------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """One cycle; see the module docstring."""
        with self._lock:
            batch, self._latest_batch = self._latest_batch, None
            commands = list(self._commands)
            self._commands.clear()
            dropped, self._dropped_commands = self._dropped_commands, 0
            subsea_alive = self._subsea_alive
        if dropped:
            self._event("warning", "command_flood", f"{dropped} commands dropped: more than "
                        f"{MAX_PENDING_COMMANDS} arrived in one cycle", now_s=now_s)
        self._batch_t_ns = None
        self._read_imu(batch, now_s)
        self._check_liveliness(subsea_alive)
        for sample in commands:
            self._handle_command(sample, now_s)
        # On a new batch, the servo state (not an input of the control law) is read after the goals are
        # written, so the bus round trip is not in the IMU-to-goal latency; a fault it finds holds the arm
        # from this cycle's transition on.
        servos_after = self._batch_t_ns is not None and not self._zero_requested
        self._read_devices(now_s, servos=not servos_after)
        if self._zero_requested:
            self._try_zero(now_s)
        elif self._calibration is not None:
            self._try_resume(now_s)
        self._transition("tick", now_s)
        due = self._last_control_s is None or now_s - self._last_control_s >= 0.9 * self.control_period_s
        if due and self.q_valid:
            if self.safety.active:
                self._control(now_s)
            elif self.relaxing:
                self._relax(now_s)
        if servos_after:
            self._read_devices(now_s, load_cells=False)
            self._transition("servo state", now_s)
        self._publish_state()
        self.cycles += 1

    # -- IMU ---------------------------------------------------------------------------------------------
    def _read_imu(self, sample: Received | None, now_s: float) -> None:
        stale_s = self.config.safety.imu_stale_s
        if sample is not None:
            try:
                batch = decode(sample.payload, ImuBatch)
            except ProtocolError as exc:
                self._set_cause("imu_invalid", f"malformed ImuBatch: {exc}", now_s)
                batch = None
            if batch is not None and self._fresh(sample.key, batch):
                if batch.src == self._imu_src and batch.seq > self._imu_seq + 1:
                    skipped = batch.seq - self._imu_seq - 1
                    self.batches_skipped += skipped
                    if len(self.missed_spans_s) < 1000:
                        t = time.monotonic()
                        self.missed_spans_s.append((t - (skipped + 1) * self.control_period_s, t, skipped))
                self._imu_seq, self._imu_src = batch.seq, batch.src
                self._batch_t_ns = batch.t_ns
                self._use_batch(batch, now_s)
        if self._last_valid_imu_s is None or now_s - self._last_valid_imu_s > stale_s:
            age = "none yet" if self._last_valid_imu_s is None else f"{(now_s - self._last_valid_imu_s) * 1e3:.0f} ms"
            self._set_cause("imu_stale", f"no valid ImuBatch for {stale_s * 1e3:.0f} ms (last: {age})", now_s)
            self.q_valid = False
        else:
            self._clear_cause("imu_stale", now_s)

    def _fresh(self, key: str, message) -> bool:
        """Reject a replayed or reordered message (sequence not above the last one from its publisher)."""
        ident = (key, message.src)
        last = self._last_seq.get(ident)
        if last is not None and message.seq <= last:
            self._event("warning", "replayed_message", f"{type(message).__name__} seq {message.seq} from "
                        f"{message.src!r} on {key} is not after {last}: ignored", code_key="replayed")
            return False
        self._last_seq[ident] = message.seq
        return True

    def _use_batch(self, batch: ImuBatch, now_s: float) -> None:
        by_id = {s.id: s for s in batch.sensors}
        quats = np.empty((self.geometry.n_segments, 4))
        for seg, sensor_id in enumerate(self.config.imu_ids):
            s = by_id.get(sensor_id)
            if s is None:
                self._set_cause("imu_invalid", f"ImuBatch {batch.seq} has no sensor {sensor_id} (segment {seg + 1})",
                                now_s)
                return
            if not s.ok:
                self._set_cause("imu_invalid", f"IMU {sensor_id} (segment {seg + 1}) not ok: {s.error}", now_s)
                return
            quats[seg] = (s.w, s.x, s.y, s.z)
        base = None
        base_id = self.config.base_imu_id
        if base_id is not None:
            b = by_id.get(base_id)
            if b is None or not b.ok:
                why = "missing" if b is None else f"not ok: {b.error}"
                self._set_cause("imu_invalid", f"base IMU {base_id} {why}", now_s)
                return
            base = np.array([b.w, b.x, b.y, b.z])
        try:
            if self.estimator.zeroed:
                q = self.estimator.estimate(quats, base_imu_wxyz=base)
            else:  # before zeroing, only check the quaternions
                q = None
                Estimator(self.geometry).zero(quats, base_imu_wxyz=base)
        except EstimationError as exc:
            self._set_cause("imu_invalid", str(exc), now_s)
            return
        self._clear_cause("imu_invalid", now_s)
        self._last_valid_imu_s = now_s
        self._last_batch_quats = quats
        self._base_quat = base
        if self._zero_requested:
            self._zero_samples.append((quats.copy(), None if base is None else base.copy()))
        if q is not None:
            self.q = q
            self.q_valid = True

    def _check_liveliness(self, alive: bool | None) -> None:
        if alive is False:
            self._set_cause("subsea_lost", "the subsea node's liveliness token is gone")
        elif alive:
            self._clear_cause("subsea_lost")

    # -- devices -------------------------------------------------------------------------------------------
    def _connect_servos(self, now_s: float) -> None:
        s = self.config.servo
        try:
            self.servos.connect()
            self.servos.configure(profile_velocity_rad_s=s.profile_velocity_rad_s,
                                  profile_acceleration_rad_s2=s.profile_acceleration_rad_s2,
                                  current_limit_mA=s.current_limit_mA, return_delay_us=s.return_delay_us)
            states = self.servos.read_state()
            # Hold where they are: goal = present position before torque comes on.
            self.servos.write_goal_ticks({i: st.position_ticks for i, st in states.items()})
            self.servos.torque(True)
        except ServoError as exc:
            self._set_cause("servo_fault", f"servo bus not ready: {exc}", now_s)
            self._servo_recover_at = now_s + 1.0
            return
        self._servo_connected = True
        self.safety.holding_torque = True
        self._clear_cause("servo_fault", now_s)

    def _connect_load_cells(self) -> None:
        try:
            self.load_cells.connect()
            self._loadcells_connected = True
        except LoadCellError as exc:
            self._set_cause("loadcell_fault", f"load cells not ready: {exc}")

    def _read_devices(self, now_s: float, *, servos: bool = True, load_cells: bool = True) -> None:
        if servos:
            self._read_servos(now_s)
        if load_cells:
            self._read_load_cells(now_s)

    def _read_servos(self, now_s: float) -> None:
        ids = self.config.servo.ids
        if not self._servo_connected:
            if now_s >= self._servo_recover_at:
                self._servo_recover_at = now_s + 1.0
                self._reconnect_servos(now_s)
            return
        try:
            states = self.servos.read_state()
            self.motor_ticks = np.array([states[i].position_ticks for i in ids], dtype=np.int64)
            self._positions_read = True
            currents = np.array([abs(states[i].current_mA) for i in ids])
            self._check_currents(currents, now_s)
            self._servo_errors = 0
            self._clear_cause("servo_fault", now_s)
        except ServoHardwareError as exc:
            self._set_cause("servo_fault", str(exc), now_s)
            self._recover_hardware_error(exc, now_s)
        except ServoCommError as exc:
            self._servo_errors += 1
            if self._servo_errors >= self.config.safety.servo_error_cycles:
                self._set_cause("servo_fault", f"{self._servo_errors} failed servo cycles: {exc}", now_s)

    def _read_load_cells(self, now_s: float) -> None:
        try:
            if not self._loadcells_connected:
                self.load_cells.connect()
                self._loadcells_connected = True
            self.tensions = np.asarray(self.load_cells.read_tensions_N(), dtype=float)
            self._clear_cause("loadcell_fault", now_s)
        except LoadCellError as exc:
            self._set_cause("loadcell_fault", str(exc), now_s)

    def _check_currents(self, currents: np.ndarray, now_s: float) -> None:
        high = currents > self.config.limits.current_warn_mA
        for i in np.flatnonzero(high & ~self._current_warn):
            self._event("warning", "servo_current", f"servo id {self.config.servo.ids[i]} draws "
                        f"{currents[i]:.0f} mA (warning above {self.config.limits.current_warn_mA:.0f})",
                        now_s=now_s)
        self._current_warn = high

    def _recover_hardware_error(self, exc: ServoHardwareError, now_s: float) -> None:
        """Reboot the servos that report an error (clears a shutdown), at most once a second, then hold
        the position they stopped at."""
        if now_s < self._servo_recover_at:
            return
        self._servo_recover_at = now_s + 1.0
        faulty = sorted(getattr(exc, "hardware_errors", {}) or self.config.servo.ids)
        try:
            self.servos.reboot(faulty)
        except ServoError as reboot_exc:
            self._event("warning", "servo_recovery", f"reboot of ids {faulty} failed: {reboot_exc}", now_s=now_s)
            return
        self._servo_connected = False
        self._servo_recover_at = now_s  # reconnect (configure, hold, torque on) on the next cycle
        self._event("info", "servo_recovery", f"rebooted servo ids {faulty} after: {exc}", now_s=now_s)

    def _reconnect_servos(self, now_s: float) -> None:
        try:
            self.servos.close()
        except ServoError:
            pass
        self._connect_servos(now_s)
        if self._servo_connected and self.tendon_map is not None:
            # A REBOOT loses the multi-turn count: the present position jumps by whole turns although the
            # spool did not move. Shift the zero by those turns, or the restored goal spins the spool.
            try:
                states = self.servos.read_state()
            except ServoError as exc:
                self._set_cause("servo_fault", f"cannot read positions after reconnecting: {exc}", now_s)
                return
            present = np.array([states[i].position_ticks for i in self.config.servo.ids], dtype=float)
            turns = np.rint((present - self.motor_ticks) / xt.TICKS_PER_REV)
            if np.any(turns):
                self.tendon_map.zero_ticks = self.tendon_map.zero_ticks + turns * xt.TICKS_PER_REV
                log.info("servo positions renumbered by %s turns on reconnect; zero shifted", turns.tolist())
                self._save_calibration(now_s)  # or a restarted topside would take the old numbering back
            # Keep the zero: command the last goal again, so the arm resumes where it was held.
            goals = self.tendon_map.ticks_from_length_change(self.l_cmd)
            try:
                self.servos.write_goal_ticks(dict(zip(self.config.servo.ids, goals.tolist(), strict=True)))
            except ServoError as exc:
                self._set_cause("servo_fault", f"cannot restore goals: {exc}", now_s)

    # -- zeroing -----------------------------------------------------------------------------------------
    def _try_zero(self, now_s: float) -> None:
        if self.safety.active:
            self._zero_requested = False
            self._event("warning", "zero_refused", "zeroing refused while ACTIVE: hold or stop first", now_s=now_s)
            return
        if self._last_batch_quats is None or "imu_invalid" in self.safety.causes or "imu_stale" in self.safety.causes:
            return  # wait for a valid batch
        if not self._servo_connected or "loadcell_fault" in self.safety.causes:
            self._zero_samples.clear()
            return
        needed = max(1, round(self.config.safety.zero_average_s * self.config.control.rate_hz))
        if len(self._zero_samples) < needed:
            return  # average the IMUs over zero_average_s: one noisy sample would bias every estimate
        quats = _mean_quaternions(np.stack([q for q, _ in self._zero_samples]))
        base = None if self._base_quat is None else _mean_quaternions(np.stack([b for _, b in self._zero_samples]))
        self._zero_samples.clear()
        self._zero_requested = False
        if base is not None:
            # The base frame in the world now: the base IMU's reading less its known mounting.
            base_world = quaternion_multiply(base, quaternion_conjugate(self._base_mount))
            self.estimator = Estimator(self.geometry, base_quat_wxyz=base_world)
        self.estimator.zero(quats, base_imu_wxyz=base)
        self.tendon_map = TendonMap(self.config.servo.spool_radius_m, self.config.servo.directions,
                                    self.motor_ticks.astype(float))
        self.l_cmd = np.zeros(self.geometry.n_tendons)
        self.q = np.zeros_like(self.q)
        self.q_valid = True
        self.q_goal = np.zeros_like(self.q)
        self.controller.reset(self.tensions)
        self.supervisor.reset(self.l_cmd)
        self.safety.zeroed = True
        self._calibration = None
        self._event("info", "zeroed", "IMU mountings and tendon zero lengths recorded (arm straight)", now_s=now_s)
        self._save_calibration(now_s)
        if self.config.safety.auto_zero:
            self.safety.run_requested = True

    # -- the zero kept in a file (topside/calibration.py) ----------------------------------------------------
    def _calibration_identity(self) -> dict:
        return {"arm_id": self.arm_id, "n_segments": self.geometry.n_segments,
                "servo_ids": list(self.config.servo.ids), "imu_ids": list(self.config.imu_ids),
                "base_imu_id": self.config.base_imu_id}

    def _save_calibration(self, now_s: float) -> None:
        path = self.config.safety.calibration_file
        if not path or self.tendon_map is None:
            return
        try:
            save_calibration(path, {**self._calibration_identity(), "estimator": self.estimator.calibration(),
                                    "tendon_zero_ticks": self.tendon_map.zero_ticks.tolist()})
        except OSError as exc:
            self._event("warning", "calibration_not_saved", f"cannot write {path}: {exc}; a restarted topside "
                        "will need zeroing again", now_s=now_s)

    def _load_calibration(self) -> None:
        path = self.config.safety.calibration_file
        if not path:
            return
        try:
            data = load_calibration(path, expect=self._calibration_identity())
            zero_ticks = np.asarray(data["tendon_zero_ticks"], dtype=float)
            if zero_ticks.shape != (self.geometry.n_tendons,) or not np.all(np.isfinite(zero_ticks)):
                raise CalibrationError(f"{path}: tendon_zero_ticks must be {self.geometry.n_tendons} numbers")
            estimator = Estimator(self.geometry)
            estimator.restore(data["estimator"])  # checked now, applied in _try_resume
        except FileNotFoundError:
            return
        except (CalibrationError, EstimationError, KeyError, TypeError, ValueError) as exc:
            self._event("warning", "calibration_rejected", f"{exc}; zero the arm", now_s=None)
            return
        self._calibration = {**data, "restored": estimator}
        self._zero_requested = False

    def _try_resume(self, now_s: float) -> None:
        """Take back the saved zero once a valid batch and the servo positions are in: estimate where the
        arm is, hold it there (goal = estimate, command = present tendon lengths, controller warm)."""
        if self._last_batch_quats is None or "imu_invalid" in self.safety.causes or "imu_stale" in self.safety.causes:
            return
        if not self._servo_connected or "servo_fault" in self.safety.causes or not self._positions_read:
            return
        data, self._calibration = self._calibration, None
        estimator = data["restored"]
        tendon_map = TendonMap(self.config.servo.spool_radius_m, self.config.servo.directions,
                               data["tendon_zero_ticks"])
        l_now = tendon_map.length_change_from_ticks(self.motor_ticks.astype(float))
        travel = self.config.limits.travel_max_m
        if np.any(np.abs(l_now) > travel):
            worst = int(np.argmax(np.abs(l_now)))
            self._event("warning", "calibration_rejected", f"servo {self.config.servo.ids[worst]} is "
                        f"{l_now[worst] * 1e3:+.0f} mm of tendon from its saved zero, beyond the "
                        f"{travel * 1e3:.0f} mm travel (servos power-cycled?): zero the arm", now_s=now_s)
            return
        try:
            q = estimator.estimate(self._last_batch_quats, base_imu_wxyz=self._base_quat)
        except EstimationError as exc:
            self._calibration = data
            self._set_cause("imu_invalid", str(exc), now_s)
            return
        self.estimator, self.tendon_map = estimator, tendon_map
        self.l_cmd = l_now
        self.q, self.q_valid = q, True
        self.q_goal = q.copy()
        self.supervisor.reset(self.l_cmd)  # the controller warm-starts from l_cmd on ACTIVE (resume)
        self.safety.zeroed = True
        self._event("info", "calibration_loaded", f"zero of {self.config.safety.calibration_file} taken back; "
                    "holding where the arm stands", now_s=now_s)
        if self.config.safety.auto_zero:
            self.safety.run_requested = True

    # -- commands ----------------------------------------------------------------------------------------
    def _handle_command(self, sample: Received, now_s: float) -> None:
        try:
            message = decode(sample.payload)
        except ProtocolError as exc:
            self._event("warning", "bad_command", f"on {sample.key}: {exc}", now_s=now_s)
            return
        name = sample.key.rsplit("/", 1)[-1]
        expected = {"setpoint": Setpoint, "mode": ModeCommand, "stiffness": StiffnessCommand}.get(name)
        if expected is None or not isinstance(message, expected):
            self._event("warning", "bad_command", f"{type(message).__name__} on {sample.key} is not a command "
                        "this key takes", now_s=now_s)
            return
        if not self._fresh(sample.key, message):
            return
        if isinstance(message, Setpoint):
            self._handle_setpoint(message, now_s)
        elif isinstance(message, ModeCommand):
            self._handle_mode(message, now_s)
        else:
            self._handle_stiffness(message, now_s)

    def _reject(self, sp: Setpoint, why: str, now_s: float) -> None:
        self._event("warning", "setpoint_rejected", f"set-point {sp.id} rejected: {why}; keeping goal "
                    f"{self.setpoint_id}", now_s=now_s)

    def _handle_setpoint(self, sp: Setpoint, now_s: float) -> None:
        n = self.geometry.n_segments
        theta_max = self.config.theta_max_rad
        if sp.kind == "config":
            if len(sp.q_d) != 2 * n:
                self._reject(sp, f"q_d has {len(sp.q_d)} values, this arm needs {2 * n} (phi, theta per segment)",
                             now_s)
                return
            q_d = canonical(np.asarray(sp.q_d, dtype=float).reshape(n, 2))
            worst = float(np.max(q_d[:, 1]))
            if worst > theta_max + 1e-9:
                seg = int(np.argmax(q_d[:, 1])) + 1
                self._reject(sp, f"theta of segment {seg} is {math.degrees(worst):.1f} deg, beyond theta_max "
                             f"{self.config.limits.theta_max_deg:g} deg", now_s)
                return
            self.q_goal = q_d
            self.tip_goal = None
        else:
            target = np.asarray(sp.t_d_m, dtype=float)
            start = self.q if self.q_valid else self.q_goal
            result = solve_ik(self.geometry, target, start, theta_max=theta_max)
            if not result.success:
                self._reject(sp, f"target {np.round(target, 4).tolist()} m unreachable ({result.reason}; closest "
                             f"{result.residual_m * 1e3:.1f} mm away)", now_s)
                return
            self.q_goal = canonical(result.q)
            self.tip_goal = target
        self.setpoint_id = sp.id
        self._event("info", "setpoint_accepted", f"set-point {sp.id} ({sp.kind}) accepted", level_ok=True,
                    now_s=now_s)

    def _handle_mode(self, cmd: ModeCommand, now_s: float) -> None:
        s = self.safety
        if cmd.mode == "run":
            s.clear_cause("operator_hold")
            if s.clear_cause("tendon_broken"):
                # The operator has inspected the tendon: start watching it afresh.
                self.supervisor.broken[:] = False
            self.relaxing = False
            s.stopped = False
            if not s.zeroed:
                self._event("warning", "run_refused", "run refused: the arm is not zeroed", now_s=now_s)
                return
            s.run_requested = True
        elif cmd.mode == "hold":
            s.set_cause("operator_hold", cmd.reason or "operator hold")
        elif cmd.mode == "stop":
            s.stop(cmd.reason or "operator stop")
            self.relaxing = False
        elif cmd.mode == "relax":
            s.set_cause("operator_hold", "relaxing: paying tendons out")
            self.relaxing = True
        elif cmd.mode == "zero":
            self._zero_requested = True
        self._transition(f"operator {cmd.mode}" + (f": {cmd.reason}" if cmd.reason else ""), now_s)

    def _handle_stiffness(self, cmd: StiffnessCommand, now_s: float) -> None:
        n = self.geometry.n_segments
        if len(cmd.pretension_N) != n:
            self._event("warning", "stiffness_rejected", f"stiffness needs {n} values, got {len(cmd.pretension_N)}",
                        now_s=now_s)
            return
        if self.controller.name != "improved":
            self._event("warning", "stiffness_rejected", "the paper controller has no pretension control",
                        now_s=now_s)
            return
        self.controller.set_stiffness(np.asarray(cmd.pretension_N))
        self._event("info", "stiffness", f"extra pretension per segment {list(cmd.pretension_N)} N", now_s=now_s)

    # -- control -----------------------------------------------------------------------------------------
    def _control(self, now_s: float) -> None:
        dt = self.control_period_s
        if self._last_control_s is not None:
            dt = min(max(now_s - self._last_control_s, 0.5 * dt), 2.0 * dt)
        self._last_control_s = now_s
        proposed = self.controller.update(self.q.copy(), self.q_goal, self.l_cmd, self.tensions, dt)
        if not np.all(np.isfinite(proposed)):
            # A law of one's own (or a corner a law did not foresee) must not reach the servos as NaN: they keep
            # their goals, and the law takes up again from where the arm is and what the motors hold.
            bad = np.flatnonzero(~np.isfinite(proposed)).tolist()
            self._event("error", "control_fault", f"controller {self.controller.name!r} gave a non-finite command "
                        f"for tendons {bad}: the servos keep their goals; the controller restarts from the arm's "
                        "present configuration", now_s=now_s)
            self.controller.resume(self.q.copy(), self.l_cmd.copy())
            return
        path = (self.geometry.tendon_lengths(self.q) - self._rest_lengths).reshape(-1)
        result = self.supervisor.apply(self.l_cmd, proposed, self.tensions, expected_stretch_m=path - self.l_cmd)
        for level, code, text in result.events:
            self._event(level, code, text, now_s=now_s)
        if np.any(self.supervisor.broken):
            broken = np.flatnonzero(self.supervisor.broken).tolist()
            self._set_cause("tendon_broken", f"tendons {broken} slack or broken", now_s)
            return
        self._clear_cause("tendon_broken", now_s)
        self._write(result.l_cmd, now_s)

    def _relax(self, now_s: float) -> None:
        if "loadcell_fault" in self.safety.causes or not self._servo_connected:
            return
        self._last_control_s = now_s
        lim = self.config.limits
        taut = self.tensions > lim.relax_tension_N
        if not np.any(taut):
            self.relaxing = False
            self._event("info", "relaxed", f"every tendon at or below {lim.relax_tension_N:g} N", now_s=now_s)
            return
        self._write(np.clip(self.l_cmd + np.where(taut, lim.relax_step_m, 0.0), -lim.travel_max_m,
                            lim.travel_max_m), now_s)

    def _write(self, l_cmd: np.ndarray, now_s: float) -> None:
        if self.tendon_map is None:
            return
        goals = self.tendon_map.ticks_from_length_change(l_cmd)
        try:
            self.servos.write_goal_ticks(dict(zip(self.config.servo.ids, goals.tolist(), strict=True)))
        except ServoError as exc:
            self._servo_errors += 1
            self._set_cause("servo_fault", f"goal write failed: {exc}", now_s)
            return
        except DeviceError as exc:  # pragma: no cover - defensive
            self._set_cause("servo_fault", str(exc), now_s)
            return
        self.l_cmd = l_cmd
        self.writes += 1
        if self._batch_t_ns is not None:
            e2e_ns = self.publisher.clock_ns() - self._batch_t_ns
            self.e2e_ns.append(e2e_ns)
            self._batch_t_ns = None
            if e2e_ns > self.control_period_s * 1e9 and len(self.missed_spans_s) < 1000:
                written = time.monotonic()
                self.missed_spans_s.append((written - e2e_ns / 1e9, written, 1))

    # -- safety and telemetry ----------------------------------------------------------------------------
    def _set_cause(self, name: str, text: str, now_s: float | None = None) -> None:
        if self.safety.set_cause(name, text):
            self._event("warning" if name != "servo_fault" else "error", name, text, now_s=now_s)

    def _clear_cause(self, name: str, now_s: float | None = None) -> None:
        if self.safety.clear_cause(name):
            self._event("info", name + "_cleared", f"{name} cleared", now_s=now_s)

    def _transition(self, reason: str, now_s: float | None = None) -> None:
        transition = self.safety.update(reason)
        if transition is not None:
            level = "warning" if transition.after in ("HOLD", "STOPPED") else "info"
            self._event(level, "mode", f"{transition.before} -> {transition.after}: {transition.reason}",
                        force=True)
            if transition.after == "ACTIVE":
                self._last_control_s = None
                if self.q_valid:
                    self.controller.resume(self.q.copy(), self.l_cmd)

    def _event(self, level: str, code: str, text: str, *, now_s: float | None = None, force: bool = False,
               level_ok: bool = False, code_key: str | None = None) -> None:
        now = time.monotonic() if now_s is None else now_s
        if not force and not self._limiter.allow(code_key or code, now):
            return
        log.log(logging.WARNING if level in ("warning", "error", "critical") else logging.INFO, "%s: %s", code, text)
        self.publisher.send(keys.event(self.arm_id), Event(level=level, code=code, text=text[:1000],
                                                          mode=self.safety.mode))

    def _publish_state(self) -> None:
        n_t = self.geometry.n_tendons
        tip = self.geometry.tip(self.q)[:3, 3] if self.q_valid else np.zeros(3)
        self.tip_xyz_m = tip
        key = keys.state(self.arm_id)
        if not self.publisher.transport.has_subscribers(key):
            return  # nobody listens (a lockstep run); over Zenoh, always sent
        tip_d = self.tip_goal if self.tip_goal is not None else self.geometry.tip(self.q_goal)[:3, 3]
        faults = [f"{k}: {v}"[:1000] for k, v in self.safety.causes.items()]
        state = ArmState(
            mode=self.safety.mode, controller=self.controller.name,
            q=self.q.reshape(-1).tolist(), q_d=self.q_goal.reshape(-1).tolist(),
            tip_xyz_m=tip.tolist(), tip_d_xyz_m=np.asarray(tip_d).tolist(),
            tendon_lengths_m=self.l_cmd.tolist(), tensions_N=np.nan_to_num(self.tensions[:n_t]).tolist(),
            motor_ticks=self.motor_ticks.tolist(), faults=faults[:64], imu_seq=self._imu_seq,
            setpoint_id=self.setpoint_id,
        )
        self.publisher.send(key, state)
