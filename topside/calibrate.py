"""The arm's nominal model in force, the shape estimate made with it, and ``topside calibrate``, which fits it.

:class:`ArmModelTracker` holds the :class:`topside.shape.ArmModel` the topside uses, updates the
:class:`topside.shape.ShapeEstimator` every cycle and, on ``topside calibrate`` (a ``calibrate`` mode
request while ACTIVE), drives :data:`STEPS` under control (the :data:`POSTURES`, then the last of them, straight,
again with every segment's pretension ``COCONTRACTION_N`` higher), ``HOLD_S`` each (up to ``HOLD_MAX_S`` until it
settles), averaging the last ``AVERAGE_S`` of each: tip and base quaternions, tensions, tendon commands. At the
postures of ``SWING_AFTER`` it holds the servos still and asks for a compass swing (the vehicle turned a full circle;
:mod:`topside.compass` fits every IMU's heading error from it). Then it fits:

1. statics and zero: the zero's configuration ``k_zero`` (2n, it fixes the IMU mountings), the bending
   stiffness per segment ``K_i`` and the wet weight ``w`` (shared), by Gauss-Newton on the residuals
   ``(K_i k_p,i - w G_i(k_p) + (A^T tau_p)_i) / FRICTION_SCALE_NM`` of every posture p (``k_p`` re-estimated
   from the raw readings with the mountings ``k_zero`` gives) and on each segment's twist (``Rr_i`` about its
   own z axis, ``/ TWIST_SCALE_RAD``): a bend has none, and a wrong zero tilts the mountings so that the bent
   postures show one. That is what pins ``k_zero``: friction leaves the statics of a sag uncertain by
   ``D_i / K_i`` (11 deg on segment 1 of a soft, rough arm), the twist is measured to a tenth of a degree.
   Weak priors pull toward the nominal values and the predicted sag, the zero's weak within the plane of the
   base axis and gravity (``K_ZERO_PRIOR_RAD``: friction holds a sag short of its full size) and tight across
   it (``ZERO_ACROSS_RAD``: gravity bends a slack arm in that plane only), tight all round when gravity is
   along the base axis (it bends a slack arm in no direction). An arm that twists by itself (the
   twist left after a first fit above ``TWIST_LIMIT_DEG``: a bead chain) is fitted again with the twist
   weighted at ``ARM_TWIST_SCALE`` times what is left of it and the heading errors held near zero.
   Each tip IMU's heading error ``a sin h + b cos h`` (``h`` its heading; ``Estimator.heading_error``) is
   fitted with them: it too shows as twist and curvature that the bends do not explain. The tip IMUs' common
   heading offset (``Estimator.heading_offset_rad``) is the zero's, taken again at each fitted ``k_zero``:
   fitted as well, it traded with the heading errors and the friction (8-10 deg off on the hard plant).
2. tendons: the tendon stiffness ``k_t`` from a co-contraction step at the last, straight posture: every segment's
   pretension raised by ``COCONTRACTION_N`` (the improved law's stiffness request), the tendons shorten
   together and the arm does not bend, so ``k_t`` is the tension change over the stretch change, least squares
   over the taut tendons (the line slides straight through the eyelets there: no bend, little capstan
   friction). Then the proximal routing radius ``r_p`` from the taut tendons of every posture,
   ``tau = k_t (A_j(r_p) (k_p - k_zero) - l_cmd_j) + c_j`` (linear least squares in ``c_j``, and in ``k_t`` too
   if the step gave none, for each ``r_p`` of a grid, the best kept); then step 1 again with that routing.
   Fitted from the bent postures alone, ``k_t`` took the bead chain's friction and its own tendon paths for
   compliance: 1034 N/m on a twin whose drive trains are 6000 N/m (docs/EXPERIMENTS.md).

Friction is the fit's noise: a bead that sticks holds up to its band either way, so the residual left is
of that size. The fit (parameters before and after, residual RMS before and after) is an event and
``result``; it takes effect at once (estimator, law, load observer, IK) and is saved beside the zero
(``<safety.calibration_file>.model.json``), from where ``topside run`` takes it (:func:`apply_saved_model`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pcc.geometry import ArmGeometry, canonical, to_kappa
from pcc.ik import solve_ik
from topside.compass import fit_swings
from topside.config import TopsideConfig
from topside.estimation import EstimationError, Estimator, heading_of
from topside.least_squares import levenberg_marquardt
from topside.shape import ArmModel, ShapeEstimator, gravity_forces, sag, tendon_forces
from topside.zeroing import mean_quaternions

G_M_S2 = 9.80665
HOLD_S = 7.0
HOLD_MAX_S = 16.0
"""A posture that has not settled after ``HOLD_S`` is held on, up to this long, until it does."""
AVERAGE_S = 1.5
FRICTION_SCALE_NM = 0.05
"""Scale of the statics residual (N m): about a bead friction band."""
TWIST_SCALE_RAD = math.radians(0.1)
"""Scale of the twist residual: a PCC bend has no twist, so a zero (mounting) error shows as one."""
HEADING_PRIOR_RAD = math.radians(3.0)
"""Prior scale of each IMU's heading-error amplitudes."""
HELD_HEADING_RAD = math.radians(0.05)
"""The same after a compass swing: its heading errors are held (the postures cannot tell them from a zero)."""
TWIST_LIMIT_DEG = 0.3
"""Twist left after the fit beyond which the arm is taken to twist by itself (see :func:`fit`)."""
ARM_TWIST_SCALE = 3.0
"""On an arm that twists by itself, the twist is weighted at this many times the RMS the first fit leaves of
it: most of what is left is the arm's own twist, not a zero error, and at its own RMS it pulled the zero off
the sag's plane by 3.5 deg on the pitched bead plant (docs/EXPERIMENTS.md)."""
K_ZERO_PRIOR_RAD = 0.3
"""The zero's prior width about the predicted sag, within the sag's plane (the friction band's scale)."""
ZERO_ACROSS_RAD = math.radians(0.3)
"""The zero's prior width across the plane of the base axis and gravity: gravity bends a slack arm in that
plane only, so the zero leaves it by no more than friction kept of the arm's bends before (an arm zeroed after
it was bent and not let sag is outside this prior: relax it first)."""
SAG_PLANE_MIN_DEG = 5.0
"""Gravity closer than this to the base axis defines no sag plane: the slack arm is then straight but for what
friction kept of its bends before, and the zero's prior is ``ZERO_ACROSS_RAD`` all round."""
ROUTING_GRID = np.linspace(0.0, 0.5, 11)
"""Proximal routing radii tried, as fractions of the tendon radius."""
STEADY_DEG = 1.0
"""A posture whose curvature moved more than this while averaged (second half against first) is left out ..."""
MIN_POSTURES = 5
"""... and with fewer steady postures than this nothing is fitted."""
IK_CORRECTIONS = 4
"""Fixed-point passes of PCC inverse kinematics aimed off by the rod model's correction."""
POSTURES = (
    ((0, 0), (0, 0), (0, 0)),
    ((0, 30), (90, 25), (180, 20)), ((90, 30), (180, 25), (-90, 20)),
    ((180, 30), (-90, 25), (0, 20)), ((-90, 30), (0, 25), (90, 20)),
    ((45, 20), (45, 35), (45, 40)), ((135, 20), (135, 35), (135, 40)),
    ((-135, 20), (-135, 35), (-135, 40)), ((-45, 20), (-45, 35), (-45, 40)),
    ((0, 0), (0, 0), (0, 0)),
)
"""(phi, theta) in degrees per segment: bends every way, with the distal weight on either side."""
COCONTRACTION_N = 5.0
"""The pretension step (N, every segment) after the last (straight) posture that measures the tendon stiffness."""
COCONTRACTION_MIN_M = 2e-4
"""A step whose tendons' stretch changed by less than this (RMS, m) measures no stiffness (the fit's is kept)."""
TENDON_CHECK_FACTOR = 1.5
"""A tendon whose step stiffness is this many times off the others' median is reported (``calibrate_tendon``)."""
CALIBRATE_DONE = ("calibrated", "calibrate_refused", "calibrate_aborted", "calibrate_failed")
"""The event codes that end a ``calibrate`` request: the fit, or why there is none."""
SWING_RATE_DEG_S = 12.0
"""How fast the vehicle is asked to turn in a compass swing (the request says at most 15 deg/s; the twin's
harness turns it at this rate)."""
SWING_AFTER = (0, 5)
"""The postures (indices into :data:`POSTURES`) held again for a compass swing, straight and bent: their tip
headings sit differently against the base's, which separates the base IMU's error from the tips'."""
SWING_SETTLE_S = 2.0
"""The arm held this long before the swing is asked for."""
SWING_TURN_DEG = 350.0
"""A swing is done once the base IMU's heading has gone this far round ..."""
SWING_MAX_S = 90.0
"""... and skipped (``calibrate_swing_skipped``) if it has not within this long of being asked for."""
STEPS = tuple(
    [step for i, p in enumerate(POSTURES)
     for step in ((p, 0.0, "sample"), *(((p, 0.0, "swing"),) if i in SWING_AFTER else ()))]
    + [(POSTURES[-1], COCONTRACTION_N, "sample")])
"""What ``topside calibrate`` drives: (posture, pretension added to every segment in N, what is taken there: a
``sample`` of the held posture, or a compass ``swing``, the vehicle turned a full circle with the arm held,
topside/compass.py). The last two steps are the co-contraction pair, at the end so that the postures are not
taken after a pretension cycle (the tendons' friction remembers it: first, the fitted zero of segment 3 moved
0.1-0.2 deg across the sag's plane)."""
COCONTRACTION_PAIR = (len(STEPS) - 2, len(STEPS) - 1)


def model_path(config: TopsideConfig) -> Path | None:
    """Where a fit is saved: beside the zero file, or None without one."""
    path = config.safety.calibration_file
    return Path(path + ".model.json") if path else None


def config_with_model(config: TopsideConfig, model: ArmModel) -> TopsideConfig:
    """``config`` with the nominal model and the routing of ``model``."""
    g = config.geometry
    geometry = ArmGeometry(g.n_segments, g.segment_lengths_m, g.tendons_per_segment, g.tendon_angles_rad,
                           g.tendon_radius_m, model.proximal_routing_radius_m)
    return config.replace(geometry=geometry, model={
        "bending_stiffness_Nm_per_rad": tuple(model.bending_stiffness_Nm_per_rad),
        "segment_wet_weight_N": tuple(model.wet_weight_N),
        "tendon_stiffness_N_per_m": float(model.tendon_stiffness_N_per_m)})


def apply_saved_model(config: TopsideConfig) -> TopsideConfig:
    """``config`` with the saved fit beside its zero, if there is one (``topside run``)."""
    path = model_path(config)
    if path is None or not path.exists():
        return config
    data = json.loads(path.read_text())["model"]
    model = ArmModel(tuple(data["bending_stiffness_Nm_per_rad"]), tuple(data["wet_weight_N"]),
                     float(data["tendon_stiffness_N_per_m"]), float(data["proximal_routing_radius_m"]),
                     tuple(config.shape.zero_friction_Nm))
    return config_with_model(config, model).validate()


@dataclass
class Sample:
    """One posture's averages."""

    tips: np.ndarray
    base: np.ndarray | None
    tensions_N: np.ndarray
    l_cmd_m: np.ndarray


def _geometry_with(geometry: ArmGeometry, r_p: float) -> ArmGeometry:
    g = geometry
    return ArmGeometry(g.n_segments, g.segment_lengths_m, g.tendons_per_segment, g.tendon_angles_rad,
                       g.tendon_radius_m, r_p)


def _zero_prior(gravity_base: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The zero's prior axes and widths: rows of the unit curvature directions along and across the plane of
    the base axis and gravity, in which alone gravity bends a slack arm (every segment's in its own frame, the
    same for all), with ``K_ZERO_PRIOR_RAD`` along and ``ZERO_ACROSS_RAD`` across. With gravity within
    ``SAG_PLANE_MIN_DEG`` of the base axis there is no such plane: ``ZERO_ACROSS_RAD`` both ways."""
    g = np.array([0.0, 0.0, -1.0]) if gravity_base is None else np.asarray(gravity_base, dtype=float)
    horizontal = math.hypot(g[0], g[1])
    if horizontal < math.sin(math.radians(SAG_PLANE_MIN_DEG)) * float(np.linalg.norm(g)):
        return np.eye(2), np.array([ZERO_ACROSS_RAD, ZERO_ACROSS_RAD])
    u = g[:2] / horizontal
    return np.array([u, [-u[1], u[0]]]), np.array([K_ZERO_PRIOR_RAD, ZERO_ACROSS_RAD])


def _statics_fit(geometry, estimator: Estimator, samples: list[Sample], model: ArmModel, k_prior: np.ndarray,
                 iterations: int = 8, twist_scale_rad: float = TWIST_SCALE_RAD,
                 heading_prior_rad: float = HEADING_PRIOR_RAD, gravity_at_zero: np.ndarray | None = None,
                 heading_center: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Step 1 of the module docstring; returns the parameter vector and the residual RMS before / after."""
    n = geometry.n_segments
    axes, zero_scale = _zero_prior(gravity_at_zero)
    k_nom = np.log(np.asarray(model.bending_stiffness_Nm_per_rad, dtype=float))
    w_nom = math.log(float(np.mean(model.wet_weight_N)))
    q_t = [tendon_forces(geometry, s.tensions_N).reshape(-1) for s in samples]
    center = np.zeros(2 * n) if heading_center is None else np.asarray(heading_center, dtype=float)

    def residuals(x: np.ndarray, statics_only: bool = False) -> np.ndarray:
        estimator.heading_error = x[3 * n + 1:].reshape(n, 2)
        estimator.rezero(x[:2 * n].reshape(n, 2))
        stiff = np.repeat(np.exp(x[2 * n:3 * n]), 2)
        w = math.exp(x[3 * n])
        out = []
        for s, qt in zip(samples, q_t, strict=True):
            k = estimator.estimate_kappa(s.tips, base_imu_wxyz=s.base)
            g = estimator.gravity_in_base(s.base)
            unit = gravity_forces(geometry, k, g, np.ones(n)).reshape(-1)
            out.append((stiff * k.reshape(-1) - w * unit - qt) / FRICTION_SCALE_NM)
            if not statics_only:
                out.append(estimator.twist_rad(s.tips, base_imu_wxyz=s.base) / twist_scale_rad)
        if not statics_only:
            off = (x[:2 * n] - k_prior.reshape(-1)).reshape(n, 2)
            out.append((off @ axes.T / zero_scale).reshape(-1))
            out.append((x[2 * n:3 * n] - k_nom) / 0.7)
            out.append(np.array([(x[3 * n] - w_nom) / 0.7]))
            out.append((x[3 * n + 1:] - center) / heading_prior_rad)
        return np.concatenate(out)

    x = np.concatenate([k_prior.reshape(-1), k_nom, [w_nom], estimator.heading_error.reshape(-1)])
    before = float(np.sqrt(np.mean(residuals(x, True) ** 2))) * FRICTION_SCALE_NM
    x, _ = levenberg_marquardt(residuals, x, iterations)
    after = float(np.sqrt(np.mean(residuals(x, True) ** 2))) * FRICTION_SCALE_NM
    twist = np.concatenate([estimator.twist_rad(s.tips, base_imu_wxyz=s.base) for s in samples])
    return x, {"statics_rms_before_Nm": before, "statics_rms_after_Nm": after,
               "twist_rms_after_deg": float(np.degrees(np.sqrt(np.mean(twist ** 2))))}


def _tendon_fit(geometry: ArmGeometry, ks: list[np.ndarray], k_zero: np.ndarray, samples: list[Sample],
                taut_N: float = 3.0, k_t: float | None = None) -> tuple[float, float, float]:
    """Step 2: ``(r_p, k_t, residual RMS in N)``, the routing of the grid that fits the tensions best; ``k_t``
    is fitted with it unless given (the co-contraction step's)."""
    best = (0.0, math.nan, math.inf)
    n_t = geometry.n_tendons
    free = 0 if k_t is not None else 1  # columns: [k_t,] c_0 .. c_{n_t - 1}
    for frac in ROUTING_GRID:
        a = _geometry_with(geometry, frac * geometry.tendon_radius_m).tendon_jacobian_kappa()
        rows, rhs = [], []
        for k, s in zip(ks, samples, strict=True):
            stretch = a @ (k - k_zero).reshape(-1) - s.l_cmd_m
            for j in np.flatnonzero(s.tensions_N > taut_N):
                row = np.zeros(free + n_t)
                row[free + j] = 1.0
                if free:
                    row[0] = stretch[j]
                rows.append(row)
                rhs.append(s.tensions_N[j] - (0.0 if free else k_t * stretch[j]))
        if len(rows) < 2 * (free + n_t):
            continue
        sol, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
        rms = float(np.sqrt(np.mean((np.array(rows) @ sol - np.array(rhs)) ** 2)))
        stiffness = float(sol[0]) if free else float(k_t)
        if rms < best[2] and stiffness > 0.0:
            best = (frac * geometry.tendon_radius_m, stiffness, rms)
    return best


def _step_changes(geometry: ArmGeometry, k_before: np.ndarray, k_after: np.ndarray, before: Sample, after: Sample,
                  taut_N: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pretension step's stretch change ``A (k_after - k_before) - d l_cmd``, tension change, and which tendons
    were taut (above ``taut_N``) in both samples."""
    a = geometry.tendon_jacobian_kappa()
    d_stretch = a @ (np.asarray(k_after) - np.asarray(k_before)).reshape(-1) - (after.l_cmd_m - before.l_cmd_m)
    taut = (before.tensions_N > taut_N) & (after.tensions_N > taut_N)
    return d_stretch, after.tensions_N - before.tensions_N, taut


def cocontraction_stiffness(geometry: ArmGeometry, k_before: np.ndarray, k_after: np.ndarray, before: Sample,
                            after: Sample, taut_N: float = 1.0) -> float | None:
    """The tendon stiffness (N/m) from two samples at one posture, the pretension raised between them:
    ``d tau_j = k_t d s_j`` with the stretch change ``d s_j = A_j (k_after - k_before) - d l_cmd_j`` (the bend
    that moved with the step taken out), least squares over the tendons taut in both (above ``taut_N``: the
    straight arm's tendons carry only the pretension, 1.5 N by default). None when the stretch
    barely changed (below ``COCONTRACTION_MIN_M`` RMS) or the fit is not positive.

    Example: every tendon 3 N -> 8 N as the drives reel in 1 mm, the arm still: 5000 N/m."""
    d_stretch, d_tau, taut = _step_changes(geometry, k_before, k_after, before, after, taut_N)
    if not np.any(taut) or float(np.sqrt(np.mean(d_stretch[taut] ** 2))) < COCONTRACTION_MIN_M:
        return None
    k_t = float(d_tau[taut] @ d_stretch[taut] / (d_stretch[taut] @ d_stretch[taut]))
    return k_t if k_t > 0.0 else None


def cocontraction_each(geometry: ArmGeometry, k_before: np.ndarray, k_after: np.ndarray, before: Sample,
                       after: Sample, taut_N: float = 1.0) -> np.ndarray:
    """Each tendon's stiffness (N/m) from the same step, ``d tau_j / d s_j``; NaN for a tendon slack in either
    sample or whose stretch moved by less than ``COCONTRACTION_MIN_M`` (a health check: a tendon far from the
    others is frayed, slipping at its anchor or routed wrong)."""
    d_stretch, d_tau, taut = _step_changes(geometry, k_before, k_after, before, after, taut_N)
    ok = taut & (np.abs(d_stretch) >= COCONTRACTION_MIN_M)
    return np.where(ok, d_tau / np.where(ok, d_stretch, 1.0), np.nan)


def odd_tendons(each_N_per_m: np.ndarray, factor: float = TENDON_CHECK_FACTOR) -> list[int]:
    """The tendons whose step stiffness is more than ``factor`` times off the median of the others measured."""
    known = each_N_per_m[np.isfinite(each_N_per_m)]
    if known.size < 3:
        return []
    median = float(np.median(known))
    return [int(j) for j in np.flatnonzero(np.isfinite(each_N_per_m))
            if not median / factor <= each_N_per_m[j] <= median * factor]


def fit(geometry: ArmGeometry, estimator: Estimator, samples: list[Sample], model: ArmModel,
        gravity_at_zero: np.ndarray, tensions_at_zero: np.ndarray,
        cocontraction: tuple[Sample, Sample] | None = None, swings: list | None = None
        ) -> tuple[ArmModel, Estimator, dict]:
    """Fit the model to the postures' ``samples`` (see the module docstring). ``estimator`` (zeroed, with its
    readings kept) is copied; ``cocontraction`` is the straight posture before and after the pretension step
    (None: ``k_t`` is fitted from the postures); ``swings`` the compass swings' readings (topside/compass.py:
    with one or more, the IMUs' heading errors are theirs, held in the statics fit). Returns the fitted model,
    the re-zeroed estimator and the report."""
    est = Estimator(geometry)
    est.restore(estimator.calibration())
    n = geometry.n_segments
    prior = sag(_geometry_with(geometry, model.proximal_routing_radius_m), model, gravity_at_zero,
                tensions_at_zero).k
    scales = {"gravity_at_zero": gravity_at_zero}
    compass = None
    if swings:
        tips_ab, base_ab, compass = fit_swings(swings)
        est.heading_error, est.base_heading_error = tips_ab, base_ab
        est.rezero(est.k_zero)
        scales.update(heading_center=tips_ab.reshape(-1), heading_prior_rad=HELD_HEADING_RAD)
    x, report = _statics_fit(_geometry_with(geometry, model.proximal_routing_radius_m), est, samples, model, prior,
                             **scales)
    if report["twist_rms_after_deg"] > TWIST_LIMIT_DEG:
        # The arm twists by itself (a bead chain under load does): the twist no longer tells a zero or heading
        # error apart, so it is weighted by what is left of it and the heading errors are held near zero (or
        # where the compass swing put them).
        scales.update(twist_scale_rad=ARM_TWIST_SCALE * math.radians(report["twist_rms_after_deg"]))
        if compass is None:
            est.heading_error[:] = 0.0
            scales.update(heading_prior_rad=math.radians(0.3))
        x, report = _statics_fit(_geometry_with(geometry, model.proximal_routing_radius_m), est, samples, model,
                                 prior, **scales)
    k_zero = x[:2 * n].reshape(n, 2)
    ks = [est.estimate_kappa(s.tips, base_imu_wxyz=s.base) for s in samples]
    k_t_step, each = None, np.full(geometry.n_tendons, np.nan)
    if cocontraction is not None:
        k_before, k_after = (est.estimate_kappa(s.tips, base_imu_wxyz=s.base) for s in cocontraction)
        k_t_step = cocontraction_stiffness(geometry, k_before, k_after, *cocontraction)
        each = cocontraction_each(geometry, k_before, k_after, *cocontraction)
    r_p, k_t, tendon_rms = _tendon_fit(geometry, ks, k_zero, samples, k_t=k_t_step)
    if math.isfinite(k_t):
        routed = _geometry_with(geometry, r_p)
        x, report = _statics_fit(routed, est, samples, model, k_zero, **scales)
        k_zero = x[:2 * n].reshape(n, 2)
    else:
        r_p, k_t = model.proximal_routing_radius_m, model.tendon_stiffness_N_per_m
    fitted = ArmModel(tuple(np.exp(x[2 * n:3 * n]).round(4).tolist()), (round(math.exp(x[3 * n]), 4),) * n,
                      round(float(k_t), 1), round(float(r_p), 5), model.friction_moment_Nm)
    report.update({"postures": len(samples), "tendon_rms_N": tendon_rms, "arm_twists": "twist_scale_rad" in scales,
                   "tendon_stiffness_from": "co-contraction step" if k_t_step is not None else "postures",
                   "compass": compass,
                   "base_heading_error_deg": np.degrees(est.base_heading_error).round(3).tolist(),
                   "tendon_stiffness_each_N_per_m": [round(float(v), 1) if math.isfinite(v) else None for v in each],
                   "odd_tendons": odd_tendons(each),
                   "before": _model_dict(model), "after": _model_dict(fitted),
                   "k_zero_deg": np.degrees(k_zero).round(3).tolist(),
                   "k_zero_change_deg": np.degrees(k_zero - estimator.k_zero).round(3).tolist(),
                   "heading_error_deg": np.degrees(est.heading_error).round(3).tolist(),
                   "heading_offset_deg": round(math.degrees(est.heading_offset_rad), 3)})
    return fitted, est, report


def _model_dict(model: ArmModel) -> dict:
    return {"bending_stiffness_Nm_per_rad": list(model.bending_stiffness_Nm_per_rad),
            "wet_weight_N": list(model.wet_weight_N), "tendon_stiffness_N_per_m": model.tendon_stiffness_N_per_m,
            "proximal_routing_radius_m": model.proximal_routing_radius_m}


class ArmModelTracker:
    """See the module docstring. ``tick(now_s, node)`` once per node cycle."""

    def __init__(self, config: TopsideConfig, reporter) -> None:
        self.reporter = reporter
        self.result: dict | None = None
        """The last calibration's report."""
        self.running = False
        self._set(config, ArmModel.from_config(config))
        self._samples: dict[int, Sample] = {}
        self._swings: list[list[tuple]] = []
        self._swing: list[tuple] | None = None
        self._swing_heading = self._swing_turned = 0.0
        self.swing_wanted = False
        """Set when a compass swing is asked for (the twin's harness turns the vehicle and clears it)."""
        self.motors_held = False
        """During a compass swing the servos hold their positions and the law is not run: under the loop the
        compass's error would move the arm until the estimate stood still, and hide itself."""
        self._window: list[tuple] = []
        self._stiffness_before: np.ndarray | None = None
        self._index = 0
        self._t0 = 0.0
        self._goal_before = None

    def _set(self, config: TopsideConfig, model: ArmModel) -> None:
        self.config, self.model = config, model
        s = config.shape
        self.shape = ShapeEstimator(config.geometry, model, rod=s.model == "rod", imu_noise_deg=s.imu_noise_deg,
                                    prior_uncertainty=s.prior_uncertainty, imu_from_end_m=s.imu_from_end_m)
        self.gravity = np.array([0.0, 0.0, -1.0])

    def request(self, now_s: float, controller: str = "improved") -> None:
        """Start the calibration postures (only while ACTIVE, under the improved law: the paper's law does not
        settle within ``HOLD_S``; a fit saved under the improved law serves it too)."""
        why = ("calibration needs the arm ACTIVE (zeroed, run)" if not self.reporter.safety.active else
               "calibration drives its postures under the improved law (the paper's does not settle in time)"
               if controller != "improved" else "")
        if why:
            self.result = {"failed": why}
            self.reporter.event("warning", "calibrate_refused", why, now_s=now_s)
            return
        self.running, self._samples, self._window, self._index, self._t0 = True, {}, [], 0, now_s
        self._swings, self._swing, self.swing_wanted = [], None, False
        self.result = None
        self._goal_before = None
        self._stiffness_before = None

    # -- every cycle --------------------------------------------------------------------------------------
    def tick(self, now_s: float, node) -> None:
        if node.q_valid and node.estimator.zeroed:
            try:
                self.gravity = node.estimator.gravity_in_base(getattr(node, "_base_quat", None))
            except EstimationError:
                pass
            load = getattr(node, "load", None)
            present = getattr(getattr(load, "estimate", None), "present", False)
            self.shape.payload_N = (load.estimate.payload_kg * G_M_S2 * getattr(load, "_buoyancy", 1.0)
                                    if present else 0.0)
            self.shape.update(to_kappa(node.q), self.gravity)
        else:
            self.shape.valid = False
        if self.running:
            self._step(now_s, node)

    def _step(self, now_s: float, node) -> None:
        goal = node.commands.goal
        if not self.reporter.safety.active:
            self.running = self.motors_held = False
            self._restore_stiffness(node)
            self.reporter.event("warning", "calibrate_aborted", "calibration aborted: the arm left ACTIVE", now_s=now_s)
            return
        if self._goal_before is None:
            self._goal_before = (goal.q.copy(), goal.tip)
            self._stiffness_before = node.controller.extra_pretension_N.copy()
        rows, extra_N, kind = STEPS[self._index]  # a longer arm repeats the three segments' pattern
        node.controller.set_stiffness(self._stiffness_before + extra_N)
        q_d = canonical(np.radians(np.asarray([rows[i % len(rows)] for i in range(len(goal.q))], dtype=float)))
        goal.q, goal.tip = q_d, None
        elapsed = now_s - self._t0
        if kind == "swing":
            if self._swing_step(now_s, elapsed, node):
                self._window, self._index, self._t0 = [], self._index + 1, now_s
            return
        if elapsed >= HOLD_S - AVERAGE_S and node._last_quats is not None:
            hw = node.hardware
            self._window.append((node._last_quats.copy(), None if node._base_quat is None else node._base_quat.copy(),
                                 np.nan_to_num(hw.tensions.copy()), hw.l_cmd.copy(), now_s))
        if elapsed < HOLD_S:
            return
        steady = bool(self._window) and self._steady(node)
        if not steady and elapsed < HOLD_MAX_S:  # still settling: slide the window on
            self._window = [w for w in self._window if w[-1] > now_s - AVERAGE_S]
            return
        if steady:
            tips, bases, tau, l_cmd, _ = zip(*self._window, strict=True)
            self._samples[self._index] = Sample(mean_quaternions(np.stack(tips)),
                                                None if bases[0] is None else mean_quaternions(np.stack(bases)),
                                                np.mean(tau, axis=0), np.mean(l_cmd, axis=0))
        self._window, self._index, self._t0 = [], self._index + 1, now_s
        if self._index < len(STEPS):
            return
        self.running = False
        goal.q, goal.tip = self._goal_before
        self._restore_stiffness(node)
        settled = len(self._posture_samples())
        if settled < MIN_POSTURES:
            text = (f"the arm settled in {settled} of {len(POSTURES)} postures (fewer than "
                    f"{MIN_POSTURES}): nothing fitted")
            self.result = {"failed": text}
            self.reporter.event("warning", "calibrate_failed", text, now_s=now_s)
            return
        self._finish(now_s, node)

    def _swing_step(self, now_s: float, elapsed: float, node) -> bool:
        """A compass swing (True once it is over): ask for the vehicle's turn once the arm has held its posture
        ``SWING_SETTLE_S``, record every reading until the base IMU's heading has gone ``SWING_TURN_DEG`` round,
        or give up after ``SWING_MAX_S``. Without a base IMU there is nothing to turn against: skipped."""
        if node._base_quat is None or node._last_quats is None or not node.config.safety.compass_swing:
            if self._swing is None:
                why = ("safety.compass_swing is off" if not node.config.safety.compass_swing else
                       "no base IMU reading")
                self.reporter.event("warning", "calibrate_swing_skipped", f"{why}: no compass swing (the heading "
                                    "errors are fitted from the postures)", now_s=now_s)
                self._swing = []
            if elapsed >= SWING_SETTLE_S:
                self._swing = None
                return True
            return False
        if elapsed < SWING_SETTLE_S:
            return False
        if self._swing is None:
            self._swing, self._swing_heading, self._swing_turned = [], heading_of(tuple(node._base_quat)), 0.0
            self.swing_wanted = self.motors_held = True
            self.reporter.event("info", "calibrate_swing", "compass swing: turn the vehicle one full circle about the "
                                f"vertical now, slowly (up to 15 deg/s), either way; the arm is held (within "
                                f"{SWING_MAX_S:.0f} s)", now_s=now_s)
        self._swing.append((node._last_quats.copy(), node._base_quat.copy()))
        heading = heading_of(tuple(node._base_quat))
        self._swing_turned += math.remainder(heading - self._swing_heading, math.tau)
        self._swing_heading = heading
        if abs(math.degrees(self._swing_turned)) >= SWING_TURN_DEG:
            self._swings.append(self._swing)
            self._swing, self.motors_held = None, False
            return True
        if elapsed >= SWING_SETTLE_S + SWING_MAX_S:
            self.motors_held = False
            self.reporter.event("warning", "calibrate_swing_skipped", "the vehicle turned "
                                f"{abs(math.degrees(self._swing_turned)):.0f} deg in {SWING_MAX_S:.0f} s, not a full "
                                "circle: no compass fit from this swing", now_s=now_s)
            self._swing = None
            return True
        return False

    def _posture_samples(self) -> list[Sample]:
        """The postures' samples, in order, without the co-contraction step's (it measures ``k_t``; in the statics
        fit it would weigh the straight posture twice). Swings take no sample."""
        return [sample for step, sample in self._samples.items() if STEPS[step][1] == 0.0]

    def _restore_stiffness(self, node) -> None:
        if self._stiffness_before is not None:
            node.controller.set_stiffness(self._stiffness_before)

    def _steady(self, node) -> bool:
        """The arm held still while a posture was averaged (its two halves within ``STEADY_DEG``)."""
        try:
            ks = np.array([node.estimator.estimate_kappa(w[0], base_imu_wxyz=w[1]) for w in self._window])
        except EstimationError:
            return False
        half = len(ks) // 2
        if half < 1:
            return False
        drift = ks[half:].mean(axis=0) - ks[:half].mean(axis=0)  # IMU noise averages out, motion does not
        return bool(np.degrees(np.abs(drift)).max() <= STEADY_DEG)

    def _finish(self, now_s: float, node) -> None:
        zero = node.zeroing.report
        gravity0 = np.asarray(zero.get("gravity_base", self.gravity), dtype=float)
        tensions0 = np.asarray(zero.get("tensions_N", np.zeros(node.geometry.n_tendons)), dtype=float)
        try:
            pair = (tuple(self._samples[step] for step in COCONTRACTION_PAIR)
                    if all(step in self._samples for step in COCONTRACTION_PAIR) else None)
            model, estimator, report = fit(node.geometry, node.estimator, self._posture_samples(), self.model,
                                           gravity0, tensions0,
                                           cocontraction=pair, swings=self._swings)
        except (EstimationError, np.linalg.LinAlgError, ValueError) as exc:
            self.result = {"failed": f"calibration fit failed: {exc}"}
            self.reporter.event("warning", "calibrate_failed", self.result["failed"], now_s=now_s)
            return
        config = config_with_model(node.config, model)
        self.apply(node, config, model, estimator)
        path = model_path(config)
        report["saved"] = str(path) if path else None
        self.result = report
        if path is not None:
            path.write_text(json.dumps({"model": _model_dict(model), "report": report}, indent=1))
            node.zeroing.save(now_s, estimator)
        each = report["tendon_stiffness_each_N_per_m"]
        for j in report["odd_tendons"]:
            others = [v for i, v in enumerate(each) if v is not None and i != j]
            self.reporter.event("warning", "calibrate_tendon", f"tendon {j} measures {each[j]:.0f} N/m in the "
                                f"co-contraction step, the others {min(others):.0f}-{max(others):.0f} N/m: check it "
                                "for fraying, a slipping anchor or its routing", now_s=now_s)
        self.reporter.event("info", "calibrated", f"statics residual {report['statics_rms_before_Nm']:.3f} -> "
                            f"{report['statics_rms_after_Nm']:.3f} N m over {report['postures']} postures; "
                            f"fit {report['after']}; zero moved {report['k_zero_change_deg']} deg", now_s=now_s)

    @staticmethod
    def apply(node, config: TopsideConfig, model: ArmModel, estimator: Estimator) -> None:
        """Put a fit in force in a running node: estimator, law, load observer, zero model, IK."""
        from topside.controllers import make_controller

        node.config, node.geometry, node.estimator = config, config.geometry, estimator
        if node._last_quats is not None:
            node.q = estimator.estimate(node._last_quats, base_imu_wxyz=node._base_quat)
        node.controller = make_controller(config.control.controller, config.geometry, config.control, config.model,
                                          config.limits)
        node.controller.resume(node.q.copy(), node.hardware.l_cmd.copy())
        node.commands.controller, node.commands.config = node.controller, config
        node.zeroing.config, node.zeroing.model = config, model
        if hasattr(node, "load"):
            node.load = type(node.load)(config.geometry, config.model, config.load, node.reporter,
                                        imu_from_end_m=config.shape.imu_from_end_m)
        node.commands.model._set(config, model)

    # -- task space ---------------------------------------------------------------------------------------
    def solve_ik(self, target: np.ndarray, start: np.ndarray, theta_max: float):
        """PCC inverse kinematics aimed off by the shape estimate's tip correction until its tip is on target
        (``IK_CORRECTIONS`` passes); plain PCC IK where the estimate is the PCC arcs (PCC shape model, IMUs at
        the segment ends)."""
        geometry = self.config.geometry
        result = solve_ik(geometry, target, start, theta_max=theta_max)
        if not self.shape.shaped or not result.success:
            return result
        aim = np.asarray(target, dtype=float)
        for _ in range(IK_CORRECTIONS):
            miss = self.shape.correction_m(to_kappa(result.q), self.gravity)
            aim = np.asarray(target, dtype=float) - miss
            trial = solve_ik(geometry, aim, result.q, theta_max=theta_max)
            if not trial.success:
                break
            result = trial
        return result


__all__ = ["CALIBRATE_DONE", "POSTURES", "STEPS", "SWING_RATE_DEG_S", "ArmModelTracker", "Sample",
           "apply_saved_model", "cocontraction_each", "cocontraction_stiffness", "config_with_model", "fit",
           "model_path", "odd_tendons"]
