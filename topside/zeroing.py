"""The arm's zero: recorded where the arm stands (averaged over a second), or taken back from its file.

A new zero takes the arm to be where the nominal model (:mod:`topside.shape`) puts it under the gravity the
base IMU measures and the tensions the load cells read (``shape.sag_zero``, the default): a soft arm under a
tilted gravity sags, and a zero that called it straight would carry that sag into every later estimate.
The zero reports that sag and its uncertainty (the friction band, ``D_i / K_i``); ``topside calibrate``
later fits the sag that the postures it drives agree with (:mod:`topside.calibrate`).

Zeroing records each IMU's mounting (through a fresh :class:`topside.estimation.Estimator`), the base
frame in the world (the base IMU's reading less its known mounting) and the servo positions at which
every tendon has its zero length. It needs valid IMU data, connected servos and working load cells, and
averages ``safety.zero_average_s`` of batches: one noisy sample would bias every later estimate. It is
refused while ACTIVE.

Taking a saved zero back (``safety.calibration_file``, see :mod:`topside.calibration`) waits for a valid
batch and the servo positions, estimates where the arm stands and holds it there: goal = estimate, tendon
command = present tendon lengths. A saved zero from which a servo is beyond the travel limit (the servos
were power-cycled) is refused: zero again.

:meth:`ZeroProcedure.step` returns a :class:`Zeroed` when a zero takes effect; the node applies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_bridge.servo_bus import TendonMap
from pcc.geometry import from_kappa
from pcc.rotations import quaternion_conjugate, quaternion_from_rpy_deg, quaternion_multiply
from topside.calibration import CalibrationError, load_calibration, save_calibration
from topside.config import TopsideConfig
from topside.estimation import EstimationError, Estimator
from topside.events import Reporter
from topside.hardware import ArmHardware
from topside.shape import ArmModel, sag


def estimator_for(config: TopsideConfig, base_quat_wxyz: np.ndarray | None = None) -> Estimator:
    """An estimator for ``config``'s arm, with the tip IMUs' mounting yaw from the drawing."""
    return Estimator(config.geometry, base_quat_wxyz=base_quat_wxyz,
                     mount_yaw_rad=np.radians(config.shape.imu_mount_yaw_deg),
                     heading_offset_max_rad=math.radians(config.shape.heading_offset_max_deg),
                     heading_spread_max_rad=math.radians(config.shape.heading_spread_max_deg))


def mean_quaternions(samples: np.ndarray) -> np.ndarray:
    """Average of nearby unit quaternions (m, ..., 4), sign-aligned to the first, renormalised.

    Example: ``mean_quaternions(np.array([[1, 0, 0, 0], [-1, 0, 0, 0]]))`` -> ``[1, 0, 0, 0]``.
    """
    signs = np.sign(np.sum(samples * samples[:1], axis=-1, keepdims=True))
    mean = np.mean(samples * np.where(signs == 0, 1.0, signs), axis=0)
    return mean / np.linalg.norm(mean, axis=-1, keepdims=True)


@dataclass(frozen=True)
class Zeroed:
    """A zero that took effect: the estimator to use and the configuration the arm is at (n, 2).
    ``fresh`` is True for a new zero (arm straight, controller reset), False for a saved one (held warm)."""

    estimator: Estimator
    q: np.ndarray
    fresh: bool


class ZeroProcedure:
    """See the module docstring."""

    def __init__(self, config: TopsideConfig, hardware: ArmHardware, reporter: Reporter) -> None:
        self.config = config
        self.hardware = hardware
        self.reporter = reporter
        self.requested = config.safety.auto_zero
        self._samples: list[tuple[np.ndarray, np.ndarray | None]] = []
        self._tensions: list[np.ndarray] = []
        self.model = ArmModel.from_config(config)
        """The nominal model the sag is predicted with (replaced by a calibration's fit)."""
        self.report: dict = {}
        """The last new zero: sag per segment (deg), its friction uncertainty (deg), gravity in the base."""
        self._saved: dict | None = None
        """A saved zero taken back at start, applied once data and servo positions are in."""
        self._base_mount = quaternion_from_rpy_deg(config.base.imu_mount_rpy_deg)

    @property
    def pending(self) -> bool:
        """A zero is asked for, or a saved one waits to be taken back."""
        return self.requested or self._saved is not None

    def add_sample(self, quats: np.ndarray, base: np.ndarray | None) -> None:
        """One valid batch (tip quaternions (n, 4), base quaternion or None) while zeroing is asked for."""
        if self.requested:
            self._samples.append((quats.copy(), None if base is None else base.copy()))
            self._tensions.append(np.nan_to_num(np.asarray(self.hardware.tensions, dtype=float)))

    def step(self, now_s: float, estimator: Estimator, quats: np.ndarray | None, base: np.ndarray | None,
             data_ok: bool) -> Zeroed | None:
        """Advance the zero asked for (or the saved one) with the last valid batch ``quats``/``base``;
        ``data_ok`` is False while the IMU data are invalid or stale."""
        if self.requested:
            return self._zero(now_s, estimator, quats, base, data_ok)
        if self._saved is not None:
            return self._resume(now_s, quats, base, data_ok)
        return None

    # -- a new zero ----------------------------------------------------------------------------------------
    def _zero(self, now_s: float, estimator: Estimator, quats, base, data_ok: bool) -> Zeroed | None:
        safety, hw = self.reporter.safety, self.hardware
        if safety.active:
            self.requested = False
            self.reporter.event("warning", "zero_refused", "zeroing refused while ACTIVE: hold or stop first",
                                now_s=now_s)
            return None
        if quats is None or not data_ok:
            return None  # wait for a valid batch
        if not hw.servo_connected or "loadcell_fault" in safety.causes:
            self._samples.clear()
            self._tensions.clear()
            return None
        needed = max(1, round(self.config.safety.zero_average_s * self.config.control.rate_hz))
        if len(self._samples) < needed:
            return None
        tips = mean_quaternions(np.stack([q for q, _ in self._samples]))
        base_mean = None if base is None else mean_quaternions(np.stack([b for _, b in self._samples]))
        tensions = np.mean(self._tensions, axis=0) if self._tensions else np.zeros(self.config.geometry.n_tendons)
        self._samples.clear()
        self._tensions.clear()
        self.requested = False
        if base_mean is not None:
            # The base frame in the world now: the base IMU's reading less its known mounting.
            base_world = quaternion_multiply(base_mean, quaternion_conjugate(self._base_mount))
            estimator = estimator_for(self.config, base_world)
        estimator.zero(tips, base_imu_wxyz=base_mean)
        k_zero = self._sag(estimator, base_mean, tensions)
        if k_zero is not None:
            estimator.zero(tips, base_imu_wxyz=base_mean, k_at_zero=k_zero)
        self.report["heading_offset_deg"] = round(math.degrees(estimator.heading_offset_rad), 3)
        if estimator.zero_note:
            self.reporter.event("info", "zero_heading_offset", estimator.zero_note, now_s=now_s)
        hw.tendon_map = TendonMap(self.config.servo.spool_radius_m, self.config.servo.directions,
                                  hw.motor_ticks.astype(float))
        hw.l_cmd = np.zeros(self.config.geometry.n_tendons)
        self._saved = None
        return Zeroed(estimator, from_kappa(estimator.k_zero), fresh=True)

    def _sag(self, estimator: Estimator, base: np.ndarray | None, tensions: np.ndarray) -> np.ndarray | None:
        """The sag (n, 2) the nominal model predicts now, or None with ``shape.sag_zero`` off."""
        gravity = estimator.gravity_in_base(base)
        predicted = sag(self.config.geometry, self.model, gravity, tensions)
        self.report = {"sag_deg": np.degrees(np.linalg.norm(predicted.k, axis=1)).round(3).tolist(),
                       "sag_kappa_deg": np.degrees(predicted.k).round(3).tolist(),
                       "uncertainty_deg": np.degrees(predicted.uncertainty_rad).round(3).tolist(),
                       "gravity_base": gravity.round(4).tolist(), "sag_aware": self.config.shape.sag_zero,
                       "tensions_N": np.round(tensions, 3).tolist()}
        return predicted.k if self.config.shape.sag_zero else None

    # -- the zero kept in a file ---------------------------------------------------------------------------
    def _identity(self) -> dict:
        c = self.config
        return {"arm_id": c.arm_id, "n_segments": c.geometry.n_segments, "servo_ids": list(c.servo.ids),
                "imu_ids": list(c.imu_ids), "base_imu_id": c.base_imu_id}

    def save(self, now_s: float | None, estimator: Estimator) -> None:
        """Write the zero in use to ``safety.calibration_file`` (if one is set)."""
        path = self.config.safety.calibration_file
        if not path or self.hardware.tendon_map is None:
            return
        try:
            save_calibration(path, {**self._identity(), "estimator": estimator.calibration(),
                                    "tendon_zero_ticks": self.hardware.tendon_map.zero_ticks.tolist()})
        except OSError as exc:
            self.reporter.event("warning", "calibration_not_saved", f"cannot write {path}: {exc}; a restarted "
                                "topside will need zeroing again", now_s=now_s)

    def load(self) -> None:
        """Check the saved zero at start; it is taken back by ``step`` once data and positions are in."""
        path = self.config.safety.calibration_file
        if not path:
            return
        n_t = self.config.geometry.n_tendons
        try:
            data = load_calibration(path, expect=self._identity())
            zero_ticks = np.asarray(data["tendon_zero_ticks"], dtype=float)
            if zero_ticks.shape != (n_t,) or not np.all(np.isfinite(zero_ticks)):
                raise CalibrationError(f"{path}: tendon_zero_ticks must be {n_t} numbers")
            estimator = estimator_for(self.config)
            estimator.restore(data["estimator"])
        except FileNotFoundError:
            return
        except (CalibrationError, EstimationError, KeyError, TypeError, ValueError) as exc:
            self.reporter.event("warning", "calibration_rejected", f"{exc}; zero the arm")
            return
        self._saved = {**data, "restored": estimator}
        self.requested = False

    def _resume(self, now_s: float, quats, base, data_ok: bool) -> Zeroed | None:
        hw, safety = self.hardware, self.reporter.safety
        if quats is None or not data_ok:
            return None
        if not hw.servo_connected or "servo_fault" in safety.causes or not hw.positions_read:
            return None
        data, self._saved = self._saved, None
        servo = self.config.servo
        tendon_map = TendonMap(servo.spool_radius_m, servo.directions, data["tendon_zero_ticks"])
        l_now = tendon_map.length_change_from_ticks(hw.motor_ticks.astype(float))
        travel = self.config.limits.travel_max_m
        if np.any(np.abs(l_now) > travel):
            worst = int(np.argmax(np.abs(l_now)))
            self.reporter.event("warning", "calibration_rejected", f"servo {servo.ids[worst]} is "
                                f"{l_now[worst] * 1e3:+.0f} mm of tendon from its saved zero, beyond the "
                                f"{travel * 1e3:.0f} mm travel (servos power-cycled?): zero the arm", now_s=now_s)
            return None
        estimator = data["restored"]
        try:
            q = estimator.estimate(quats, base_imu_wxyz=base)
        except EstimationError as exc:
            self._saved = data
            self.reporter.set_cause("imu_invalid", str(exc), now_s)
            return None
        hw.tendon_map, hw.l_cmd = tendon_map, l_now
        return Zeroed(estimator, q, fresh=False)

    def announce(self, now_s: float, zeroed: Zeroed) -> None:
        """Say what took effect, save a new zero, and run if ``safety.auto_zero``."""
        if zeroed.fresh:
            r = self.report
            where = (f"arm taken to sag {r.get('sag_deg')} deg per segment (+- {r.get('uncertainty_deg')} deg of "
                     f"friction) under gravity {r.get('gravity_base')} in the base frame" if r.get("sag_aware")
                     else "arm taken to be straight")
            self.reporter.event("info", "zeroed", f"IMU mountings and tendon zero lengths recorded: {where}",
                                now_s=now_s)
            self.save(now_s, zeroed.estimator)
        else:
            self.reporter.event("info", "calibration_loaded", f"zero of {self.config.safety.calibration_file} "
                                "taken back; holding where the arm stands", now_s=now_s)
        if self.config.safety.auto_zero:
            self.reporter.safety.run_requested = True
