"""The arm's hardware as the topside sees it: twelve servos on one bus, the tendon map, the load cells.

A ros2_control-like lifecycle: :meth:`ArmHardware.configure` connects both devices (the servos get their
profiles and limits, hold where they stand, then torque comes on); :meth:`read` reads positions, currents
and tensions each cycle; :meth:`write` sends tendon lengths as goal ticks; recovery is part of ``read``: a
servo that reports a hardware error is rebooted (at most once a second) and reconnected, and since a
reboot loses the multi-turn count, the zero is shifted by the whole turns the present position jumped,
so the restored goal does not spin the spool. Every fault becomes a hold cause through the
:class:`topside.events.Reporter`; nothing here decides a mode.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from firmware_bridge import xm430_table as xt
from firmware_bridge.errors import DeviceError, LoadCellError, ServoCommError, ServoError, ServoHardwareError
from firmware_bridge.servo_bus import TendonMap
from topside.config import TopsideConfig
from topside.events import Reporter

log = logging.getLogger(__name__)

RECOVER_INTERVAL_S = 1.0
"""Least time between two reconnection or reboot attempts."""


class ArmHardware:
    """See the module docstring. ``servos`` is a :class:`firmware_bridge.servo_bus.ServoBus` (or one on a
    loopback port); ``load_cells`` a :class:`firmware_bridge.labjack.LoadCells`."""

    def __init__(self, config: TopsideConfig, servos, load_cells, reporter: Reporter) -> None:
        self.config = config
        self.servos = servos
        self.load_cells = load_cells
        self.reporter = reporter
        n_t = config.geometry.n_tendons
        self.tendon_map: TendonMap | None = None
        """Ticks <-> tendon length change; None until the arm is zeroed."""
        self.l_cmd = np.zeros(n_t)
        """The tendon length changes last written (m, + pays out)."""
        self.tensions = np.zeros(n_t)
        self.motor_ticks = np.zeros(n_t, dtype=np.int64)
        self.servo_connected = False
        self.positions_read = False
        self.on_zero_shifted: Callable[[float], None] | None = None
        """Called (with now_s) after a reconnect shifted the zero by whole turns, to save it."""
        self._loadcells_connected = False
        self._servo_errors = 0
        self._recover_at = 0.0
        self._current_warn = np.zeros(n_t, bool)

    # -- lifecycle -----------------------------------------------------------------------------------------
    def configure(self, now_s: float) -> None:
        """Connect the servos and the load cells (a failure is a hold cause, retried by ``read``)."""
        self._activate_servos(now_s)
        try:
            self.load_cells.connect()
            self._loadcells_connected = True
        except LoadCellError as exc:
            self.reporter.set_cause("loadcell_fault", f"load cells not ready: {exc}")

    def _activate_servos(self, now_s: float) -> None:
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
            self.reporter.set_cause("servo_fault", f"servo bus not ready: {exc}", now_s)
            self._recover_at = now_s + RECOVER_INTERVAL_S
            return
        self.servo_connected = True
        self.reporter.safety.holding_torque = True
        self.reporter.clear_cause("servo_fault", now_s)

    # -- read ------------------------------------------------------------------------------------------------
    def read(self, now_s: float, *, servos: bool = True, load_cells: bool = True) -> None:
        """Read the servo state and/or the tensions; reconnect or recover what failed."""
        if servos:
            self._read_servos(now_s)
        if load_cells:
            self._read_load_cells(now_s)

    def _read_servos(self, now_s: float) -> None:
        ids = self.config.servo.ids
        if not self.servo_connected:
            if now_s >= self._recover_at:
                self._recover_at = now_s + RECOVER_INTERVAL_S
                self._reconnect(now_s)
            return
        try:
            states = self.servos.read_state()
            self.motor_ticks = np.array([states[i].position_ticks for i in ids], dtype=np.int64)
            self.positions_read = True
            self._check_currents(np.array([abs(states[i].current_mA) for i in ids]), now_s)
            self._servo_errors = 0
            self.reporter.clear_cause("servo_fault", now_s)
        except ServoHardwareError as exc:
            self.reporter.set_cause("servo_fault", str(exc), now_s)
            self._reboot(exc, now_s)
        except ServoCommError as exc:
            self._servo_errors += 1
            if self._servo_errors >= self.config.safety.servo_error_cycles:
                self.reporter.set_cause("servo_fault", f"{self._servo_errors} failed servo cycles: {exc}", now_s)

    def _read_load_cells(self, now_s: float) -> None:
        try:
            if not self._loadcells_connected:
                self.load_cells.connect()
                self._loadcells_connected = True
            self.tensions = np.asarray(self.load_cells.read_tensions_N(), dtype=float)
            self.reporter.clear_cause("loadcell_fault", now_s)
        except LoadCellError as exc:
            self.reporter.set_cause("loadcell_fault", str(exc), now_s)

    def _check_currents(self, currents: np.ndarray, now_s: float) -> None:
        warn_mA = self.config.limits.current_warn_mA
        high = currents > warn_mA
        for i in np.flatnonzero(high & ~self._current_warn):
            self.reporter.event("warning", "servo_current", f"servo id {self.config.servo.ids[i]} draws "
                                f"{currents[i]:.0f} mA (warning above {warn_mA:.0f})", now_s=now_s)
        self._current_warn = high

    @property
    def l_present(self) -> np.ndarray:
        """The tendon length changes at the servos' last read positions (m, + pays out): where the spools
        are, which lags ``l_cmd`` while a servo runs at its profile velocity. ``l_cmd`` until the arm is
        zeroed and its positions read."""
        if self.tendon_map is None or not self.positions_read:
            return self.l_cmd
        return self.tendon_map.length_change_from_ticks(self.motor_ticks)

    # -- write -----------------------------------------------------------------------------------------------
    def write(self, l_cmd: np.ndarray, now_s: float) -> bool:
        """Send tendon length changes ``l_cmd`` (m) as goal ticks; True if the bus took them."""
        if self.tendon_map is None:
            return False
        goals = self.tendon_map.ticks_from_length_change(l_cmd)
        try:
            self.servos.write_goal_ticks(dict(zip(self.config.servo.ids, goals.tolist(), strict=True)))
        except ServoError as exc:
            self._servo_errors += 1
            self.reporter.set_cause("servo_fault", f"goal write failed: {exc}", now_s)
            return False
        except DeviceError as exc:  # pragma: no cover - defensive
            self.reporter.set_cause("servo_fault", str(exc), now_s)
            return False
        self.l_cmd = l_cmd
        return True

    # -- recover ---------------------------------------------------------------------------------------------
    def _reboot(self, exc: ServoHardwareError, now_s: float) -> None:
        """Reboot the servos that report an error (clears a shutdown), at most once a second; they are
        reconnected on the next cycle and hold the position they stopped at."""
        if now_s < self._recover_at:
            return
        self._recover_at = now_s + RECOVER_INTERVAL_S
        faulty = sorted(getattr(exc, "hardware_errors", {}) or self.config.servo.ids)
        try:
            self.servos.reboot(faulty)
        except ServoError as reboot_exc:
            self.reporter.event("warning", "servo_recovery", f"reboot of ids {faulty} failed: {reboot_exc}",
                                now_s=now_s)
            return
        self.servo_connected = False
        self.positions_read = False  # renumbered by the reboot: unknown until the reconnect reads them
        self._recover_at = now_s  # reconnect (configure, hold, torque on) on the next cycle
        self.reporter.event("info", "servo_recovery", f"rebooted servo ids {faulty} after: {exc}", now_s=now_s)

    def _reconnect(self, now_s: float) -> None:
        try:
            self.servos.close()
        except ServoError:
            pass
        self._activate_servos(now_s)
        if not self.servo_connected or self.tendon_map is None:
            return
        # A REBOOT loses the multi-turn count: the present position jumps by whole turns although the
        # spool did not move. Shift the zero by those turns, or the restored goal spins the spool.
        try:
            states = self.servos.read_state()
        except ServoError as exc:
            self.reporter.set_cause("servo_fault", f"cannot read positions after reconnecting: {exc}", now_s)
            return
        present = np.array([states[i].position_ticks for i in self.config.servo.ids], dtype=float)
        turns = np.rint((present - self.motor_ticks) / xt.TICKS_PER_REV)
        # The positions in the new numbering, with the zero shifted below: l_present stays continuous (with the
        # old positions and the new zero it would be off by a whole turn, 63 mm, until the next read).
        self.motor_ticks = present.astype(np.int64)
        self.positions_read = True
        if np.any(turns):
            self.tendon_map.zero_ticks = self.tendon_map.zero_ticks + turns * xt.TICKS_PER_REV
            log.info("servo positions renumbered by %s turns on reconnect; zero shifted", turns.tolist())
            if self.on_zero_shifted is not None:
                self.on_zero_shifted(now_s)  # or a restarted topside would take the old numbering back
        # Keep the zero: command the last goal again, so the arm resumes where it was held.
        goals = self.tendon_map.ticks_from_length_change(self.l_cmd)
        try:
            self.servos.write_goal_ticks(dict(zip(self.config.servo.ids, goals.tolist(), strict=True)))
        except ServoError as exc:
            self.reporter.set_cause("servo_fault", f"cannot restore goals: {exc}", now_s)
