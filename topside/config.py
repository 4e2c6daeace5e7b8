"""The topside configuration: one TOML file, validated at start-up, units in every key name.

Every key is optional; the defaults describe the paper's arm (three segments of 1/3 m, twelve
XM430-W350 servos on ids 1-12, twelve load cells on AIN0-AIN11). Unknown keys and out-of-range values
are errors naming the key. Degrees appear only here, at the edge, with a ``_deg`` suffix.

The controller's *nominal* model (stiffness, tendon stiffness) lives here too: the controller never
reads the twin's plant file.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pcc.geometry import ArmGeometry


class ConfigError(ValueError):
    """A configuration key is unknown, of the wrong type or out of range (the message names it)."""


TENSION_BALANCES = ("pair_sums", "least_tension")


@dataclass(frozen=True)
class ControlConfig:
    controller: str = "improved"
    """``improved`` (default) or ``paper``."""
    rate_hz: float = 50.0
    """Control rate; the IMU stream runs at 100 Hz."""
    gamma: float = 0.05
    """Paper law: reduction factor of ``delta_l = gamma J_l (q_d - q)`` per control cycle."""
    alpha_m_per_N: float = 0.0002
    """Tension rule: reel-in per newton below ``tau_min`` per cycle."""
    kp: float = 0.6
    """Improved: proportional gain on the curvature error (tendon length per tendon length)."""
    ki_per_s: float = 1.0
    """Improved: integral gain (1/s) on the curvature error. Its corner ``ki / kp`` (0.27 Hz) sits below the
    0.4-0.9 Hz at which an arm with mass in water answers: at 4/s (corner 1 Hz) the improved law hunted on the
    bead twin (docs/EXPERIMENTS.md); the quasi-static PCC twin, which has no such lag, never showed it."""
    kd_s: float = 0.3
    """Improved: derivative gain (s) on the filtered curvature error (brakes stick-slip jumps)."""
    reference_rate_deg_s: float = 20.0
    """Improved: a new goal is approached along a ramp of this rate per segment (0 = step)."""
    error_filter_s: float = 0.3
    """Improved: time constant (s) of the low-pass on the curvature error (0 = none). Faster answers a payload
    sooner but lets more IMU noise through (measured trade: docs/EXPERIMENTS.md)."""
    error_bypass_deg: float = 0.0
    """Improved: a segment's curvature error (deg) that jumps this far from its filtered value passes
    unfiltered (a payload or a push is acted on at once; IMU noise stays filtered). 0 = always filtered, the
    default (measured trade: docs/EXPERIMENTS.md)."""
    tension_balance: str = "pair_sums"
    """Improved, four tendons per segment: what the null-space mode between the two antagonist pairs holds
    equal. ``pair_sums`` (default): the tension sums of the two pairs. ``least_tension``: the least-loaded
    tendon of each pair, so every tendon that does not pull sits at the pretension and the arm carries the
    least tendon load for its bend (measured on the twins: docs/EXPERIMENTS.md)."""
    integral_deadband_deg: float = 0.15
    """Improved: curvature error (per segment) below which the integral holds still."""
    integral_zone_deg: float = 8.0
    """Improved: the integrator's input (curvature error per segment, beyond the dead band) saturates here, so
    a lasting error (a payload) is integrated away at most ``ki_per_s * integral_zone_deg`` (8 deg/s) per
    segment."""
    integral_limit_deg: float = 60.0
    """Improved: anti-windup bound of each segment's integral curvature vector."""
    tip_weight_filter_s: float = 0.0
    """Improved: time constant (s) with which the tip-weight integral follows the (unfiltered) curvature error
    along the bend a weight at the tip gives the arm with its tendons held (0 = off). What it integrates, a tip
    weight in newtons along the measured gravity, goes through the feed-forward's statics: the tendon tension
    and stretch that hold the goal under it (docs/DESIGN.md section 4.4). Off by default: it cuts a 300 g
    peak by a third on the bead twin, but keeps what it took for a weight after a push or a servo fault
    (measured in docs/EXPERIMENTS.md); 0.5 is the setting measured there."""
    tip_weight_gain: float = 0.3
    """Improved: the share of the tip weight not yet held that the feed-forward adds at once (the tip-weight
    mode's proportional action, beside its integral)."""
    tip_weight_deadband_deg: float = 1.0
    """Improved: the error along that bend below which the tip-weight integral holds still."""
    tip_weight_after_s: float = 5.0
    """Improved: the tip-weight mode engages only once the goal has been held this long (the arm settled) ..."""
    tip_weight_engage_deg: float = 2.0
    """... and the error along a tip weight's bend passes this (a load landing, leaving or a push)."""
    tip_weight_calm_s: float = 2.0
    """Improved: it lets go (keeping what it holds) once that error has stayed in the dead band this long ..."""
    tip_weight_engaged_max_s: float = 10.0
    """... or after this long engaged, and then not again until that error is back inside the engaging level: a
    lasting error that is no weight is the integral's."""
    tip_weight_max_N: float = 15.0
    """Improved: anti-windup bound of the tip-weight integral, either sign."""
    pretension_N: float = 1.5
    """Improved: target of each segment's least-loaded tendon (pretension shifting); raised while a tip load is
    carried (``load.carry_pretension_N``)."""
    pretension_gain_m_per_N_s: float = 0.002
    """Improved: rate of the common-mode length shift per newton of pretension error."""


@dataclass(frozen=True)
class NominalModelConfig:
    bending_stiffness_Nm_per_rad: tuple[float, ...] = (0.9, 0.6, 0.35)
    tendon_stiffness_N_per_m: float = 3000.0
    segment_wet_weight_N: tuple[float, ...] = (0.35, 0.35, 0.35)
    """Weight less buoyancy per segment: the sag-aware zero and the rod estimate (topside/shape.py), the
    load observer's statics (topside/load.py)."""
    payload_density_kg_m3: float = 7850.0
    """Density a payload is taken to have (steel), to turn its weight in water into a mass (topside/load.py)."""
    segment_mass_kg: tuple[float, ...] = (0.18, 0.18, 0.18)
    """Mass in air per segment, for the arm's inertia in the load observer (topside/motion.py): 16 PLA beads of
    10 g (the paper, Section II-A), the IMU's resin, the 2 mm NiTi rod (6.45 g/cm^3)."""
    arm_width_m: float = 0.062
    """The beads' width (the paper: 62 mm): the water the arm carries along (added mass) and its drag."""
    added_mass_coefficient: float = 1.0
    """Added mass of the arm moving across, per volume of a cylinder of ``arm_width_m`` (circular cylinder:
    1.0, DNV-RP-C205)."""
    drag_coefficient: float = 1.2
    """The arm's drag across, on its width (circular cylinder at sub-critical Reynolds numbers: 1.0-1.2,
    DNV-RP-C205)."""


SHAPE_MODELS = ("rod", "pcc")


@dataclass(frozen=True)
class ShapeConfig:
    """The shape estimate beyond PCC and the sag-aware zero (topside/shape.py, topside/zeroing.py)."""

    model: str = "rod"
    """``rod``: curvature varying along each segment as the statics prior says (weight distal to each
    point); ``pcc``: constant curvature (an arm that is PCC by construction, such as the PCC twin)."""
    imu_noise_deg: float = 0.5
    """RMS orientation noise of one IMU reading, for the tip covariance."""
    prior_uncertainty: float = 0.3
    """Relative uncertainty of the statics prior's curvature gradient, for the tip covariance."""
    sag_zero: bool = True
    """Zero against the sag the nominal model predicts under the measured gravity (False: arm straight)."""
    zero_friction_Nm: tuple[float, ...] = (0.021, 0.0175, 0.014)
    """Per segment: the friction band that holds a sagging arm short of its friction-free sag at the zero."""
    imu_from_end_m: tuple[float, ...] = (0.0104,)
    """Per tip IMU (or one for all): how far short of its segment's end the IMU reads the arm's orientation,
    the middle of the bead that holds it (the paper's arm: 16 beads per 1/3 m segment, half a pitch is
    10.4 mm). The shape estimate and task-space IK take each segment's own bend from it (the configuration
    stays the IMUs' relative rotations); 0 for IMUs at the segment ends."""
    imu_mount_yaw_deg: tuple[float, ...] = (90.0,)
    """Per tip IMU (or one for all): its yaw on the bead about the segment axis, from the mechanical drawing.
    The zero takes the tip IMUs' common yaw beyond it as their heading offset against the base IMU (which a
    bend would otherwise turn into a phi error); see ``Estimator.zero``."""
    heading_offset_max_deg: float = 10.0
    """A larger common offset is taken as a wrong drawing and left in the mountings (0: never separate)."""
    heading_spread_max_deg: float = 2.0
    """Nor is it separated when one tip IMU's yaw lies further than this from the others' mean: mounts that
    far from the drawing fix no common yaw (their mean error would read as heading, phi off by it)."""


@dataclass(frozen=True)
class LoadConfig:
    """The load observer (topside/load.py) and the improved law's feed-forward of the estimated payload."""

    estimate: bool = True
    """Estimate the external load (published in ArmState, payload events). false: neither, nor feed-forward."""
    feedforward: bool = False
    """Improved law: once a payload has landed, add the tendon change that holds the goal under its estimate
    (off by default: with the nominal tendon stiffness half the twin's it feeds its own pull back, measured in
    docs/EXPERIMENTS.md)."""
    feedforward_gain: float = 0.3
    """Fraction of the estimated payload the feed-forward holds (the integral takes the rest)."""
    filter_s: float = 0.1
    """Time constant (s) of the low-pass on the statics residual that the feed-forward uses."""
    report_filter_s: float = 0.4
    """Time constant (s) of the payload estimate published and used for the payload events."""
    motion: bool = True
    """Take the arm's own motion out of the residual: the tendons' pull on its inertia with the water it carries
    and on the water's drag (topside/motion.py; false: the statics alone)."""
    velocity_filter_s: float = 0.1
    """Time constant (s) of the low-pass on the curvature whose difference is the arm's velocity there."""
    detect_kg: float = 0.1
    """A payload above this lands, below half of it leaves ... (twice what the nominal statics' error reads as
    payload at a held bead-twin posture: at 0.05 kg, 0.05-0.07 kg "landed" at four of nine task targets)."""
    confirm_s: float = 0.5
    """... once the estimate has stayed past the level this long."""
    tare_s: float = 10.0
    """For this long after the goal changes the published payload stays what was carried into the move, and
    what the statics read beyond it becomes the tare (the nominal model's error at the new posture), taken out
    afterwards; no payload lands or leaves meanwhile (0 = no tare). A payload that lands this soon after a new
    goal is taken for model error. At 5 s the calibrated pitched bead arm, still settling, announced a 0.13 kg
    payload that was not there (docs/EXPERIMENTS.md)."""
    capstan_friction: float = 0.1
    """The tendons' friction coefficient on the beads' eyelets, with which the load observer takes each load cell's
    tension back to the arm's side (topside/capstan.py; 0 = off). 0.1: polymer line on PLA eyelets, 0.1-0.2 (an
    estimate). On the bead twin it takes out about 70 % of the friction's share of the payload estimate's
    over-read while the law reels in (docs/EXPERIMENTS.md); on an arm whose cells read the arm's own tension (the
    PCC twin) it reads friction that is not there."""
    fit_floor_Nm: float = 0.02
    """The payload fit weighs each curvature coordinate of the statics residual by ``1 / (floor^2 + friction^2)``:
    ``friction`` is how far the eyelet friction can move that coordinate (the capstan model's band, its tensions
    times ``sinh(mu beta)`` through ``A^T``), the floor what the nominal statics get wrong besides (N m; about the
    0.015 N m the unloaded bead twin's statics alone leave on segment 1). So the fit leans on the segments whose
    lines carry less friction. With ``capstan_friction = 0`` every coordinate weighs the same (plain least squares).
    On the bead twin the 300 g estimate 2 s after landing is 3.6 % off at worst (17.1 unweighted); with floors
    from 0.005 to 0.05 N m it stayed within 7.0 % (docs/EXPERIMENTS.md)."""
    capstan_wrap_rad: float = 0.16
    """... and each segment's eyelet misalignment a tendon passes, beside the bends (rad): an estimate, 0.01 rad per
    bead over a 16-bead segment."""
    landing_fit_s: float = 0.1
    """The landing detector (topside/landing.py): how long after a tip load lands (or leaves) its weight is read
    from the arm's first answer and the improved law's integral given the tendon change that holds it (0 = off).
    On the bead twin it cuts the 300 g peak from 15.8 to 9.7 deg of segment 1's curvature (docs/EXPERIMENTS.md)."""
    landing_response: tuple = ()
    """The arm's first answer to a tip weight, one row per control period after the landing, one number per
    segment: the curvature along the weight's moment on that segment, rad per N m (measured by ``python -m
    lab.experiments.landing``). Empty: the default arm's (``LANDING_RESPONSE_PAPER_ARM``, three segments)."""
    landing_min_N: float = 0.5
    """A change below this (N in water, about 60 g of steel) is left to the integral."""
    landing_min_fit: float = 0.6
    """... and so is one whose shape the response explains less well (R^2 below this)."""
    landing_after_s: float = 3.0
    """Armed once the goal has been held this long (and this long after each announcement) ..."""
    landing_calm_deg: float = 1.5
    """... where every segment's curvature was this close to the goal ..."""
    landing_calm_s: float = 2.0
    """... for this long before the change (a segment's stick-slip on the way back after a kick, read as a load
    on the first tenth of a second's segment 3 alone, is not announced). At 1 s, in 12 disturbance trials on the
    bead twin, the arm's hunting 4-6 s after a release was told twice as a load landing (1.6-1.7 N, R^2 0.60-0.61),
    the wrong kick putting the arm 4.9 deg off; at 2 s neither was, and every real landing and release still was
    (docs/EXPERIMENTS.md)."""
    landing_gain: float = 0.6
    """The share of the announced weight the kick holds (the integral takes the rest). Below 1: the nominal
    tendon stiffness is about 0.6 of what the bead twin's tendons stretch under a load (docs/EXPERIMENTS.md), so
    the nominal statics over-pull by 1 / 0.6."""
    carry_pretension_N: float = 1.5
    """While a tip load the detector told is carried (what it told landed, less what it told left, at least
    ``landing_min_N``), every segment's least-loaded tendon is held this much above ``control.pretension_N``
    (co-contraction; 0 = off) ..."""
    carry_hold_s: float = 8.0
    """... and for this long after the load is told gone. A tip load takes the antagonists of the tendons that
    hold it slack while the pretension shifting catches up (4.6 mm of common mode on segment 1 under 300 g on the
    bead twin): over the 4 s after a 300 g landing some tendon of segment 1 or 2 read below 0.5 N 64 % of the time
    at 1.5 N, 20-26 % at 3 N. Over 12 disturbance trials on the bead twin's default plant the median 300 g recovery
    went 9.7 / 9.5 / 5.1 -> 4.2 / 6.5 / 4.7 s (docs/EXPERIMENTS.md). Not raised for good: at 3 N throughout, the
    PCC twin's friction, which grows with the tendon load, put its Table I worst from 0.56 to 0.73 deg."""


@dataclass(frozen=True)
class LimitsConfig:
    tau_min_N: float = 1.0
    tau_max_N: float = 130.0
    """Never pulled past (1.3 N m on a 10 mm spool; an XM430-W350 stalls at 4.1 N m)."""
    tau_warn_N: float = 110.0
    hysteresis_N: float = 2.0
    """A reported tension condition (warning, alarm, slack) clears only this far back past its level."""
    tau_broken_N: float = 0.15
    """A tendon reading below this ..."""
    broken_after_m: float = 0.02
    """... while the nominal model has it stretched by more than this is reported slack or broken (the
    margin covers what the model leaves out: routing offsets, tendon stretch)."""
    step_max_m: float = 0.002
    """Largest tendon length change per control cycle."""
    travel_max_m: float = 0.06
    """Largest tendon length change from the zeroed length, either way."""
    theta_max_deg: float = 90.0
    current_warn_mA: float = 1500.0
    relax_tension_N: float = 0.5
    relax_step_m: float = 0.0005


@dataclass(frozen=True)
class SafetyConfig:
    imu_stale_s: float = 0.08
    """No valid ImuBatch for this long while ACTIVE -> HOLD (8 batches at 100 Hz; with the 50 Hz control tick
    the hold comes within 100 ms of the last batch)."""
    servo_error_cycles: int = 3
    """Consecutive failed servo cycles before a communication fault holds the arm."""
    zero_average_s: float = 1.0
    """Zeroing averages the IMUs over this long (the arm must stay straight and still meanwhile)."""
    auto_zero: bool = False
    """Zero on the first valid batch and run (twin and demo only; on the arm, zero by hand). With a
    calibration file already written, take that instead of zeroing, and run."""
    calibration_file: str = ""
    """Where a zero is saved and, on start, taken back from (see topside/calibration.py); empty: nowhere."""
    compass_swing: bool = True
    """``topside calibrate`` asks for two compass swings (the vehicle turned a full circle, topside/compass.py).
    false: a vehicle that cannot turn; the IMUs' heading errors are then fitted from the postures alone."""


@dataclass(frozen=True)
class ServoConfig:
    port: str = "/dev/ttyUSB0"
    baudrate: int = 1_000_000
    ids: tuple[int, ...] = tuple(range(1, 13))
    directions: tuple[int, ...] = (1,) * 12
    """+1 if positive ticks pay the tendon out, -1 if they reel it in, per servo."""
    spool_radius_m: float = 0.01
    profile_velocity_rad_s: float = 3.0
    """Spool speed limit (3 rad/s on a 10 mm spool = 30 mm/s of tendon)."""
    profile_acceleration_rad_s2: float = 0.0
    """0 = no acceleration limit, as on the servo."""
    current_limit_mA: float = 1800.0
    return_delay_us: int = 0


@dataclass(frozen=True)
class LoadCellConfig:
    channels: tuple[str, ...] = tuple(f"AIN{i}" for i in range(12))
    identifier: str = "ANY"
    calibration_file: str | None = None
    gain_N_per_V: float = 27.8
    """Nominal FC2231 (25 lbf): 0.5-4.5 V over 111 N, i.e. 0.036 V/N; replace by a fitted calibration file."""
    offset_V: float = 0.5


@dataclass(frozen=True)
class BaseConfig:
    """Where phi = 0 points: the base frame's orientation in the IMUs' (fused, absolute) world frame.

    A fused BNO055 reports orientation against gravity and magnetic north, so the base frame must be
    tied to that world frame. With a base IMU (the default, sensor ``imu_id``) it is measured all the
    time and the tip IMUs' common heading drift cancels; ``imu_mount_rpy_deg`` is how that IMU is bolted
    to the base (roll, pitch, yaw about x, y, z: R = Rz Ry Rx), known from the mechanical drawing.
    Without one (``imu_id = -1``) the base is fixed at ``fixed_rpy_deg`` in the world frame.
    """

    imu_id: int = 3
    imu_mount_rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)
    fixed_rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ZenohConfig:
    """Used by ``topside run`` where the command line gives no Zenoh option of its own."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "peer"
    config: str | None = None
    lease_ms: int | None = None


@dataclass(frozen=True)
class TopsideConfig:
    arm_id: str = "arm0"
    imu_ids: tuple[int, ...] = (0, 1, 2)
    """Sensor id in the ImuBatch of the IMU at the tip of each segment, base to tip."""
    base: BaseConfig = field(default_factory=lambda: BaseConfig())
    geometry: ArmGeometry = field(default_factory=ArmGeometry.paper)
    control: ControlConfig = field(default_factory=ControlConfig)
    model: NominalModelConfig = field(default_factory=NominalModelConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)
    load: LoadConfig = field(default_factory=LoadConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)
    load_cells: LoadCellConfig = field(default_factory=LoadCellConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)

    @property
    def base_imu_id(self) -> int | None:
        return None if self.base.imu_id < 0 else self.base.imu_id

    @property
    def theta_max_rad(self) -> float:
        return math.radians(self.limits.theta_max_deg)

    def replace(self, **sections: Any) -> TopsideConfig:
        """A copy with whole sections or section fields replaced: ``replace(control={"controller": "paper"})``."""
        changes = {}
        for name, value in sections.items():
            current = getattr(self, name)
            if isinstance(value, dict) and dataclasses.is_dataclass(current):
                value = _section(type(current), value, name, base=current)
            changes[name] = value
        return dataclasses.replace(self, **changes)

    def validate(self) -> TopsideConfig:
        n, n_t = self.geometry.n_segments, self.geometry.n_tendons
        _check(len(self.imu_ids) == n, "imu_ids", f"needs one id per segment ({n}), got {len(self.imu_ids)}")
        _check(self.base.imu_id not in self.imu_ids, "base.imu_id", "must differ from the segment imu_ids")
        _check(len(self.base.imu_mount_rpy_deg) == 3, "base.imu_mount_rpy_deg", "needs roll, pitch, yaw")
        _check(len(self.base.fixed_rpy_deg) == 3, "base.fixed_rpy_deg", "needs roll, pitch, yaw")
        _check(self.control.controller in ("paper", "improved"), "control.controller",
               f"must be 'paper' or 'improved', got {self.control.controller!r}")
        _check(self.control.tension_balance in TENSION_BALANCES, "control.tension_balance",
               f"must be one of {', '.join(map(repr, TENSION_BALANCES))}, got {self.control.tension_balance!r}")
        _check(self.control.tension_balance == "pair_sums" or self.geometry.tendons_per_segment == 4,
               "control.tension_balance", "'least_tension' needs four tendons per segment (two antagonist pairs)")
        _check(0 < self.control.rate_hz <= 1000, "control.rate_hz", "must be in (0, 1000]")
        _check(len(self.model.bending_stiffness_Nm_per_rad) == n, "model.bending_stiffness_Nm_per_rad",
               f"needs {n} values")
        _check(self.load.filter_s >= 0 and self.load.report_filter_s >= 0 and self.load.confirm_s >= 0
               and self.load.tare_s >= 0, "load", "filter_s, report_filter_s, confirm_s and tare_s must be >= 0")
        _check(self.load.detect_kg > 0, "load.detect_kg", "must be > 0")
        _check(math.isfinite(self.load.fit_floor_Nm) and self.load.fit_floor_Nm > 0, "load.fit_floor_Nm",
               "must be > 0 (N m)")
        _check(self.load.velocity_filter_s >= 0, "load.velocity_filter_s", "must be >= 0")
        m = self.model
        _check(m.arm_width_m > 0 and m.added_mass_coefficient >= 0 and m.drag_coefficient >= 0
               and all(v >= 0 for v in m.segment_mass_kg), "model",
               "arm_width_m must be > 0, added_mass_coefficient, drag_coefficient and segment_mass_kg >= 0")
        _check(0.0 <= self.load.capstan_friction <= 1.0 and 0.0 <= self.load.capstan_wrap_rad <= 2.0 * math.pi,
               "load", "capstan_friction must lie in [0, 1] and capstan_wrap_rad in [0, 2 pi]")
        _check(self.load.landing_fit_s >= 0 and self.load.landing_after_s >= 0 and self.load.landing_calm_s >= 0
               and self.load.landing_calm_deg > 0 and self.load.landing_min_N > 0, "load",
               "landing_fit_s, landing_after_s and landing_calm_s must be >= 0, landing_calm_deg and "
               "landing_min_N > 0")
        _check(0.0 <= self.load.landing_min_fit <= 1.0 and 0.0 <= self.load.landing_gain <= 2.0, "load",
               "landing_min_fit must lie in [0, 1] and landing_gain in [0, 2]")
        _check(0.0 <= self.load.carry_pretension_N <= self.limits.tau_max_N and self.load.carry_hold_s >= 0, "load",
               "carry_pretension_N must lie in [0, limits.tau_max_N] and carry_hold_s be >= 0")
        response_error = landing_response_error(self.load.landing_response, n)
        _check(response_error is None, "load.landing_response", response_error or "")
        _check(self.shape.model in SHAPE_MODELS, "shape.model", f"must be one of {', '.join(SHAPE_MODELS)}")
        _check(self.shape.heading_offset_max_deg >= 0 and self.shape.heading_spread_max_deg >= 0, "shape",
               "heading_offset_max_deg and heading_spread_max_deg must be >= 0")
        for section, key in (("model", "segment_wet_weight_N"), ("model", "segment_mass_kg"),
                             ("shape", "zero_friction_Nm"), ("shape", "imu_mount_yaw_deg"),
                             ("shape", "imu_from_end_m")):
            values = getattr(getattr(self, section), key)
            _check(len(values) in (1, 3, n), f"{section}.{key}", f"needs {n} values (or one for every segment)")
            if len(values) != n:  # the default (or one value) for every segment
                return self.replace(**{section: {key: (values[0],) * n}}).validate()
        _check(all(0.0 <= d < 0.5 * length for d, length in zip(self.shape.imu_from_end_m,
                                                                  self.geometry.segment_lengths_m, strict=True)),
               "shape.imu_from_end_m", "must lie in [0, half the segment's length)")
        _check(len(self.servo.ids) == n_t, "servo.ids", f"needs {n_t} ids (one servo per tendon)")
        _check(len(set(self.servo.ids)) == n_t, "servo.ids", "ids must be distinct")
        _check(len(self.servo.directions) == n_t and all(d in (-1, 1) for d in self.servo.directions),
               "servo.directions", f"needs {n_t} values of +1 or -1")
        _check(len(self.load_cells.channels) == n_t, "load_cells.channels", f"needs {n_t} channels")
        lim = self.limits
        _check(0 <= lim.tau_min_N < lim.tau_warn_N <= lim.tau_max_N, "limits",
               "needs 0 <= tau_min_N < tau_warn_N <= tau_max_N")
        _check(0 < lim.theta_max_deg <= 180, "limits.theta_max_deg", "must be in (0, 180]")
        _check(lim.step_max_m > 0 and lim.travel_max_m > 0, "limits", "step_max_m and travel_max_m must be > 0")
        _check(self.safety.imu_stale_s > 0, "safety.imu_stale_s", "must be > 0")
        return self


def landing_response_error(rows: Any, n_segments: int) -> str | None:
    """What is wrong with a ``load.landing_response`` for an arm of ``n_segments`` (None: nothing; empty is the
    default arm's): rows of one finite number per segment."""
    if not isinstance(rows, (list, tuple)) or not all(isinstance(row, (list, tuple)) for row in rows):
        return "must be a list of rows of numbers"
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for row in rows for v in row):
        return "must be a list of rows of numbers"
    if any(len(row) != n_segments or not all(math.isfinite(v) for v in row) for row in rows):
        shape = sorted({len(row) for row in rows})
        return f"needs rows of {n_segments} finite numbers (one per segment), got rows of {shape}"
    return None


def _check(ok: bool, key: str, text: str) -> None:
    if not ok:
        raise ConfigError(f"{key}: {text}")


def _section(cls: type, table: dict[str, Any], prefix: str, base: Any = None) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}: must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in table.items():
        if key not in fields:
            raise ConfigError(f"{prefix}.{key}: unknown key (known: {', '.join(sorted(fields))})")
        default = getattr(base if base is not None else cls(), key)
        if isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{prefix}.{key}: must be a list")
            value = tuple(value)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"{prefix}.{key}: must be true or false")
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise ConfigError(f"{prefix}.{key}: must be a string")
        elif isinstance(default, float):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ConfigError(f"{prefix}.{key}: must be a finite number")
            value = float(value)
        elif isinstance(default, int):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{prefix}.{key}: must be an integer")
        values[key] = value
    return dataclasses.replace(base, **values) if base is not None else cls(**values)


def config_from_dict(d: dict[str, Any]) -> TopsideConfig:
    sections = {f.name: f for f in dataclasses.fields(TopsideConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in d.items():
        if key not in sections:
            raise ConfigError(f"{key}: unknown key (known: {', '.join(sorted(sections))})")
        if key == "geometry":
            try:
                kwargs[key] = ArmGeometry.from_dict(value)
            except ValueError as exc:
                raise ConfigError(f"geometry: {exc}") from None
        elif key == "arm_id":
            kwargs[key] = str(value)
        elif key == "imu_ids":
            kwargs[key] = tuple(int(v) for v in value)
        else:
            kwargs[key] = _section(type(getattr(TopsideConfig(), key)), value, key)
    return TopsideConfig(**kwargs).validate()


def load_config(path: str | Path | None) -> TopsideConfig:
    """The configuration in ``path`` (TOML), or the default one for ``None``."""
    if path is None:
        return TopsideConfig().validate()
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return config_from_dict(data)
