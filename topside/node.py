"""The topside node: one tick of the arm's loop, read -> estimate -> safety -> control -> write -> publish.

``tick(now_s)`` takes what arrived (IMU batches, commands, liveliness), reads the servos and the load
cells (:mod:`topside.hardware`), estimates the configuration (:mod:`topside.estimation`), advances a zero
(:mod:`topside.zeroing`), updates the safety mode (:mod:`topside.safety`), and only when ACTIVE computes
new tendon lengths with the control law (:mod:`topside.controllers`), passes them through the tension
supervisor (:mod:`topside.tension`) and writes them; then it publishes ``ArmState``. The same code runs
against hardware, the twin's emulators in lockstep, and real processes over Zenoh.

Nothing here moves a motor blind: in any mode but ACTIVE no goal is written, except while relaxing,
which only pays tendons out and only with working load cells. A control law that returns a non-finite
command is never written; after ``CONTROL_FAULT_CYCLES`` such cycles in a row the arm holds with cause
``control_fault`` until the operator runs it again.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from pcc.rotations import quaternion_from_rpy_deg
from protocol import ArmState, ImuBatch, ProtocolError, Received, Transport, decode, keys
from protocol.transport import Publisher
from topside.capstan import CapstanCompensation
from topside.commands import CommandHandler, ReplayGuard
from topside.config import TopsideConfig
from topside.controllers import make_controller
from topside.estimation import EstimationError, Estimator
from topside.events import Reporter
from topside.hardware import ArmHardware
from topside.landing import LandingDetector
from topside.latency import LatencyMonitor
from topside.load import LoadObserver
from topside.safety import SafetyMachine
from topside.small_arrays import finite
from topside.tension import TensionSupervisor
from topside.warmup import warm_up
from topside.zeroing import Zeroed, ZeroProcedure, estimator_for

MAX_PENDING_COMMANDS = 256
CONTROL_FAULT_CYCLES = 3
"""Non-finite commands in a row from the control law before the arm holds with cause ``control_fault``."""


class TopsideNode:
    """See the module docstring. ``servos`` and ``load_cells`` are handed to :class:`ArmHardware`."""

    def __init__(self, config: TopsideConfig, transport: Transport, servos, load_cells, *,
                 clock_ns: Callable[[], int] = time.time_ns, src: str | None = None) -> None:
        self.config = config
        self.transport = transport
        self.geometry = config.geometry
        self.arm_id = config.arm_id
        self.publisher = Publisher(transport, "topside", src=src, clock_ns=clock_ns)
        self.safety = SafetyMachine()
        self.reporter = Reporter(self.publisher, self.arm_id, self.safety)
        self.hardware = ArmHardware(config, servos, load_cells, self.reporter)
        self.estimator = estimator_for(config, quaternion_from_rpy_deg(config.base.fixed_rpy_deg))
        self.controller = make_controller(config.control.controller, self.geometry, config.control, config.model,
                                          config.limits)
        self.supervisor = TensionSupervisor(config.limits, self.geometry.n_tendons, config.control.alpha_m_per_N)
        self.load = LoadObserver(self.geometry, config.model, config.load, self.reporter,
                                 imu_from_end_m=config.shape.imu_from_end_m)
        self.landing = LandingDetector(self.geometry, config.load, 1.0 / config.control.rate_hz, self.reporter)
        self.capstan = CapstanCompensation(self.geometry.n_segments, self.geometry.tendons_per_segment,
                                           config.load.capstan_friction, config.load.capstan_wrap_rad,
                                           config.model.tendon_stiffness_N_per_m)
        self.zeroing = ZeroProcedure(config, self.hardware, self.reporter)
        self.hardware.on_zero_shifted = lambda now_s: self.zeroing.save(now_s, self.estimator)
        self.guard = ReplayGuard(self.reporter)
        self.commands = CommandHandler(config, self.reporter, self.guard, self.zeroing, self.supervisor,
                                       self.controller)
        self.control_period_s = 1.0 / config.control.rate_hz
        self.latency = LatencyMonitor(self.control_period_s)
        self._rest_lengths = np.cumsum(self.geometry.segment_lengths_m)[:, None]
        self.q = np.zeros((self.geometry.n_segments, 2))
        self.q_valid = False
        self.tip_xyz_m = np.zeros(3)
        """The tip position of ``q`` (m, base frame) at the last cycle, zeros while ``q`` is not valid."""
        self._lock = threading.Lock()
        self._latest_batch: Received | None = None
        self._inbox: deque[Received] = deque()
        self._dropped_commands = 0
        self._subsea_alive: bool | None = None
        self._last_valid_imu_s: float | None = None
        self._last_quats: np.ndarray | None = None
        self._base_quat: np.ndarray | None = None
        self._last_control_s: float | None = None
        self._held_for_swing = False
        self._control_faults = 0
        self._handles = []
        self._started = False
        self._closed = False
        self.cycles = 0
        self.writes = 0
        self.wake = threading.Event()
        """Set whenever an ImuBatch arrives, so an event-driven runner can tick at once."""

    # -- lifecycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """Subscribe, declare the liveliness token, configure the hardware (failures become hold causes)."""
        if self._started:
            return
        self._started = True
        warm_up(self.config)  # the compiled kernels loaded now, not in the first cycles after the zero
        t = self.transport
        self._handles.append(t.subscribe(keys.imu(self.arm_id), self._on_imu))
        self._handles.append(t.subscribe(f"{keys.arm(self.arm_id)}/cmd/*", self._on_command))
        self._handles.append(t.watch_liveliness(keys.alive(self.arm_id, "subsea"), self._on_liveliness))
        self._handles.append(t.declare_token(keys.alive(self.arm_id, "topside")))
        self.hardware.configure(0.0)
        self.reporter.event("info", "started", f"topside started, controller {self.controller.name}")
        self.zeroing.load()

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
                self.latency.batches_superseded += 1
            self._latest_batch = sample
        self.wake.set()

    def _on_command(self, sample: Received) -> None:
        with self._lock:
            if len(self._inbox) >= MAX_PENDING_COMMANDS:
                self._inbox.popleft()
                self._dropped_commands += 1
            self._inbox.append(sample)

    def _on_liveliness(self, key: str, alive: bool) -> None:
        with self._lock:
            self._subsea_alive = alive
        self.wake.set()

    # -- the cycle ---------------------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """One cycle; see the module docstring."""
        with self._lock:
            batch, self._latest_batch = self._latest_batch, None
            commands = list(self._inbox)
            self._inbox.clear()
            dropped, self._dropped_commands = self._dropped_commands, 0
            subsea_alive = self._subsea_alive
        if dropped:
            self.reporter.event("warning", "command_flood", f"{dropped} commands dropped: more than "
                                f"{MAX_PENDING_COMMANDS} arrived in one cycle", now_s=now_s)
        self.latency.batch_t_ns = None
        self._read_imu(batch, now_s)
        if subsea_alive is False:
            self.reporter.set_cause("subsea_lost", "the subsea node's liveliness token is gone")
        elif subsea_alive:
            self.reporter.clear_cause("subsea_lost")
        for sample in commands:
            reason = self.commands.handle(sample, now_s, self.q if self.q_valid else None)
            if reason is not None:
                self._transition(reason)
        # On a new batch, the servo state (not an input of the control law) is read after the goals are
        # written, so the bus round trip is not in the IMU-to-goal latency; a fault it finds holds the arm
        # from this cycle's transition on.
        servos_after = self.latency.batch_t_ns is not None and not self.zeroing.requested
        self.hardware.read(now_s, servos=not servos_after)
        if self.zeroing.pending:
            data_ok = not ("imu_invalid" in self.safety.causes or "imu_stale" in self.safety.causes)
            zeroed = self.zeroing.step(now_s, self.estimator, self._last_quats, self._base_quat, data_ok)
            if zeroed is not None:
                self._apply_zero(zeroed, now_s)
        self._transition("tick")
        due = self._last_control_s is None or now_s - self._last_control_s >= 0.9 * self.control_period_s
        if due and self.q_valid:
            if self.safety.active:
                self._control(now_s)
            elif self.commands.goal.relaxing:
                self._relax(now_s)
        if servos_after:
            self.hardware.read(now_s, load_cells=False)
            self._transition("servo state")
        self.commands.model.tick(now_s, self)  # the shape estimate; the calibration postures when asked for
        self._publish_state()
        self.cycles += 1

    # -- IMU ---------------------------------------------------------------------------------------------
    def _read_imu(self, sample: Received | None, now_s: float) -> None:
        stale_s = self.config.safety.imu_stale_s
        if sample is not None:
            try:
                batch = decode(sample.payload, ImuBatch)
            except ProtocolError as exc:
                self.reporter.set_cause("imu_invalid", f"malformed ImuBatch: {exc}", now_s)
                batch = None
            if batch is not None and self.guard.fresh(sample.key, batch):
                self.latency.on_batch(batch.src, batch.seq, batch.t_ns)
                self._use_batch(batch, now_s)
        if self._last_valid_imu_s is None or now_s - self._last_valid_imu_s > stale_s:
            age = "none yet" if self._last_valid_imu_s is None else f"{(now_s - self._last_valid_imu_s) * 1e3:.0f} ms"
            self.reporter.set_cause("imu_stale", f"no valid ImuBatch for {stale_s * 1e3:.0f} ms (last: {age})", now_s)
            self.q_valid = False
        else:
            self.reporter.clear_cause("imu_stale", now_s)

    def _sensor_quats(self, batch: ImuBatch, now_s: float) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The tip quaternions (n, 4) in segment order and the base IMU's (or None); None if one is bad."""
        by_id = {s.id: s for s in batch.sensors}
        quats = np.empty((self.geometry.n_segments, 4))
        for seg, sensor_id in enumerate(self.config.imu_ids):
            s = by_id.get(sensor_id)
            if s is None or not s.ok:
                why = (f"ImuBatch {batch.seq} has no sensor {sensor_id} (segment {seg + 1})" if s is None
                       else f"IMU {sensor_id} (segment {seg + 1}) not ok: {s.error}")
                self.reporter.set_cause("imu_invalid", why, now_s)
                return None
            quats[seg] = (s.w, s.x, s.y, s.z)
        base_id = self.config.base_imu_id
        if base_id is None:
            return quats, None
        b = by_id.get(base_id)
        if b is None or not b.ok:
            self.reporter.set_cause("imu_invalid", f"base IMU {base_id} "
                                    f"{'missing' if b is None else f'not ok: {b.error}'}", now_s)
            return None
        return quats, np.array([b.w, b.x, b.y, b.z])

    def _use_batch(self, batch: ImuBatch, now_s: float) -> None:
        sensors = self._sensor_quats(batch, now_s)
        if sensors is None:
            return
        quats, base = sensors
        try:
            if self.estimator.zeroed:
                q = self.estimator.estimate(quats, base_imu_wxyz=base)
            else:  # before zeroing, only check the quaternions
                q = None
                Estimator(self.geometry).zero(quats, base_imu_wxyz=base)
        except EstimationError as exc:
            self.reporter.set_cause("imu_invalid", str(exc), now_s)
            return
        self.reporter.clear_cause("imu_invalid", now_s)
        self._last_valid_imu_s = now_s
        self._last_quats, self._base_quat = quats, base
        self.zeroing.add_sample(quats, base)
        if q is not None:
            self.q, self.q_valid = q, True

    def _apply_zero(self, zeroed: Zeroed, now_s: float) -> None:
        self.estimator = zeroed.estimator
        self.q, self.q_valid = zeroed.q, True
        self.commands.goal.q = zeroed.q.copy()
        if zeroed.fresh:
            self.controller.reset(self.hardware.tensions)
            self.landing.forget()
        self.supervisor.reset()  # a saved zero: the controller warm-starts on ACTIVE
        self.landing.reset()
        self.safety.zeroed = True
        self.zeroing.announce(now_s, zeroed)

    # -- control -----------------------------------------------------------------------------------------
    def _control(self, now_s: float) -> None:
        dt = self.control_period_s
        if self._last_control_s is not None:
            dt = min(max(now_s - self._last_control_s, 0.5 * dt), 2.0 * dt)
        self._last_control_s = now_s
        # The load observer's estimate enters this cycle's command only through its feed-forward; without it,
        # the observer runs after the goals are written (the same inputs, so the same estimate), off the path
        # from the IMU batch to the servos.
        ahead = self.config.load.feedforward
        tip_weight = self.config.control.tip_weight_filter_s > 0.0  # the only user of the law's gravity
        if tip_weight or self.landing.enabled:
            gravity = self.estimator.gravity_in_base(self._base_quat)
        if tip_weight:
            self.controller.set_gravity(gravity)
        if ahead:
            self.controller.set_tip_load(self._observe_load(now_s, dt))
        if self.landing.enabled:
            weight_N = self.landing.update(now_s, self.q, self.commands.goal.q, gravity, dt)
            if weight_N:
                self.controller.kick(self.config.load.landing_gain * weight_N, gravity)
            carrying = self.landing.carrying(now_s)
            self.controller.set_carry_pretension(self.config.load.carry_pretension_N if carrying else 0.0)
        held = self.commands.model.motors_held  # a compass swing: the servos hold the arm, not the loop
        if self._held_for_swing and not held:  # control takes over where the servos held it
            self.controller.resume(self.q.copy(), self.hardware.l_cmd.copy())
        self._held_for_swing = held
        self._command(now_s, dt, held=held)
        if not ahead:
            self._observe_load(now_s, dt)

    def _observe_load(self, now_s: float, dt: float) -> np.ndarray:
        tensions = self.hardware.tensions
        band = None
        if self.capstan.enabled:
            wrap = self.capstan.wrap_rad(self.q)  # once for both
            band = self.capstan.band_N(self.q, tensions, wrap)
            tensions = self.capstan.arm_side(self.q, tensions, self.hardware.l_present, wrap)
        return self.load.update(now_s, self.q, tensions, self.estimator, self._base_quat, dt,
                                goal_q=self.commands.goal.q, friction_band_N=band)

    def _command(self, now_s: float, dt: float, held: bool = False) -> None:
        """The law's command, through the tension supervision, to the servos (unless a limit holds the arm).
        ``held``: the law is not run and the servos are sent where they are, the supervision still watching."""
        hw, goal = self.hardware, self.commands.goal
        proposed = hw.l_cmd.copy() if held else self.controller.update(self.q.copy(), goal.q, hw.l_cmd, hw.tensions, dt)
        if not np.all(np.isfinite(proposed)):
            self._control_fault(proposed, now_s)
            return
        self._control_faults = 0
        path = (self.geometry.tendon_lengths(self.q) - self._rest_lengths).reshape(-1)
        # Stretched as far as the spools have got, not as far as they were sent: a servo running at its profile
        # velocity lags a reversal by tens of millimetres, and its tendon is slack meanwhile.
        result = self.supervisor.apply(hw.l_cmd, proposed, hw.tensions, expected_stretch_m=path - hw.l_present)
        self.controller.note_saturation(result.saturated)
        for level, code, text in result.events:
            self.reporter.event(level, code, text, now_s=now_s)
        if np.any(self.supervisor.broken):
            broken = np.flatnonzero(self.supervisor.broken).tolist()
            self.reporter.set_cause("tendon_broken", f"tendons {broken} slack or broken", now_s)
            # The arm holds; only the broken tendons' servos give back what the law reeled in while they read
            # nothing (TensionSupervisor.paid_back): that moves no part of the arm.
            held = self.supervisor.paid_back(hw.l_cmd)
            if not np.array_equal(held, hw.l_cmd):
                self._write(held, now_s)
            return
        self.reporter.clear_cause("tendon_broken", now_s)
        self._write(result.l_cmd, now_s)

    def _control_fault(self, proposed: np.ndarray, now_s: float) -> None:
        """A non-finite command never reaches the servos: they keep their goals and the law restarts from
        where the arm is; repeated, it holds the arm."""
        self._control_faults += 1
        bad = np.flatnonzero(~np.isfinite(proposed)).tolist()
        text = (f"controller {self.controller.name!r} gave a non-finite command for tendons {bad}: the servos keep "
                "their goals; the controller restarts from the arm's present configuration")
        if self._control_faults >= CONTROL_FAULT_CYCLES:
            self.reporter.set_cause("control_fault", f"{text} ({self._control_faults} cycles in a row: holding; "
                                    "run again to retry)", now_s)
            self._control_faults = 0
            self._transition("control fault")
        else:
            self.reporter.event("error", "control_fault", text, now_s=now_s)
        self.controller.resume(self.q.copy(), self.hardware.l_cmd.copy())

    def _relax(self, now_s: float) -> None:
        if "loadcell_fault" in self.safety.causes or not self.hardware.servo_connected:
            return
        self._last_control_s = now_s
        lim = self.config.limits
        taut = self.hardware.tensions > lim.relax_tension_N
        if not np.any(taut):
            self.commands.goal.relaxing = False
            self.reporter.event("info", "relaxed", f"every tendon at or below {lim.relax_tension_N:g} N", now_s=now_s)
            return
        self._write(np.clip(self.hardware.l_cmd + np.where(taut, lim.relax_step_m, 0.0), -lim.travel_max_m,
                            lim.travel_max_m), now_s)

    def _write(self, l_cmd: np.ndarray, now_s: float) -> None:
        if self.hardware.write(l_cmd, now_s):
            self.writes += 1
            self.latency.on_written(self.publisher.clock_ns())

    # -- safety and telemetry ----------------------------------------------------------------------------
    def _transition(self, reason: str) -> None:
        transition = self.safety.update(reason)
        if transition is None:
            return
        level = "warning" if transition.after in ("HOLD", "STOPPED") else "info"
        self.reporter.event(level, "mode", f"{transition.before} -> {transition.after}: {transition.reason}",
                            force=True)
        if transition.after == "ACTIVE":
            self._last_control_s = None
            self.landing.reset()
            if self.q_valid:
                self.controller.resume(self.q.copy(), self.hardware.l_cmd)

    def _publish_state(self) -> None:
        hw, goal = self.hardware, self.commands.goal
        tip = self.geometry.tip(self.q)[:3, 3] if self.q_valid else np.zeros(3)
        self.tip_xyz_m = tip
        key = keys.state(self.arm_id)
        if not self.publisher.transport.has_subscribers(key):
            return  # nobody listens (a lockstep run); over Zenoh, always sent
        tip_d = goal.tip_d(self.geometry)
        faults = [f"{k}: {v}"[:1000] for k, v in self.safety.causes.items()]
        self.publisher.send(key, ArmState(
            mode=self.safety.mode, controller=self.controller.name,
            q=self.q.reshape(-1).tolist(), q_d=goal.q.reshape(-1).tolist(),
            tip_xyz_m=tip.tolist(), tip_d_xyz_m=np.asarray(tip_d).tolist(),
            tendon_lengths_m=hw.l_cmd.tolist(), tensions_N=finite(hw.tensions).tolist(),
            motor_ticks=hw.motor_ticks.tolist(), faults=faults[:64], imu_seq=self.latency.seq,
            setpoint_id=goal.setpoint_id, **self.load.state_fields(), **self.commands.model.shape.state_fields(),
        ))

