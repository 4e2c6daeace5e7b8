"""The load observer: the external load on the arm from the load cells, the IMUs and the nominal statics.

A statics-residual disturbance observer in curvature coordinates. The arm's statics (docs/DESIGN.md
section 4.7) are ``Q_ext = K k + A^T tau``; the observer takes out what the nominal model knows, the
segments' own weight in water ``Q_w(k)``, and low-passes the rest:

    d = lowpass(K_nom k + A^T tau_meas - Q_w(k) + Q_motion)       (2n,), N m per unit of curvature

``Q_motion`` is what the tendons spend on the arm's own motion, its inertia with the water it carries and the
water's drag (topside/motion.py, ``load.motion``; 0 at rest), so that ``d`` is the load while the arm moves too.
``tau_meas`` are the twelve load cells, ``k`` the IMU estimate, gravity in the base frame comes from the base
IMU (``Estimator.gravity_in_base``). ``d`` is split into a tip payload and what is left:

    d = J_tip(k)^T F + r,    F = w g_hat,    w = (s . W d) / (s . W s),  s = J_tip^T g_hat

``W`` weighs each coordinate by how sure it is: ``1 / (fit_floor^2 + f_c^2)`` (mean 1), ``f_c`` how far the eyelet
friction can move coordinate ``c`` (each line's capstan band, ``CapstanCompensation.band_N``, through ``A^T``), so
the fit leans on the segments whose lines carry less friction; the identity without a band (weighted least
squares; faded to 0 where the arm, near straight along gravity, cannot weigh: ``UNWEIGHABLE_M``).

``w`` is the payload's weight in water (N), ``mass = w / (g (1 - rho_water / rho_payload))`` with the nominal
payload density; the direction is that of a ridge least-squares fit of the whole tip force ``F`` (3
unknowns from 2n equations); ``r`` is the generalised disturbance of pushes elsewhere, friction and model
error. A payload "lands" when the published estimate stays above ``load.detect_kg`` for ``load.confirm_s``
once it has also settled (moved by less than ``SETTLED_FRACTION`` over that time), and "leaves" when it stays
below half of it as long; both are Events.

Tare. The nominal statics are wrong by some weight at every posture of a real arm (0.05-0.07 kg at held
postures of the bead twin, more on a calibrated, mis-modelled one), and that error changes with the posture.
For ``load.tare_s`` after the goal changes, the published weight stays what was carried into the move (0 with
no payload) and what ``w`` reads beyond it becomes the tare, taken out of ``w`` afterwards. So a payload is what
changed at a held goal; one that lands within ``tare_s`` of a new goal is taken for model error.

Assumptions, and where they fail: the arm's motion is that of the nominal PCC arm in still water (its mass,
added mass and drag nominal, topside/motion.py; hinge damping left out); bead friction adds up to its band
(0.03-0.5 N m on segment 1 of the twin) in any direction; a tendon's measured tension acts at the nominal
radius; the payload hangs at the tip, and its lever on the IMU curvature is taken on the arcs between the IMU
stations (``shape.imu_from_end_m``, topside/shape.py), the last IMU's straight bead beyond them left out. The
load cells measure the tension the servos' own motion makes at once, so a filter much faster than the arm's
modes would feed the feed-forward's own pull back into it: the time constants are measured in
docs/EXPERIMENTS.md. On the bead twin 300 g reads 3.6 % off at worst 2 s after it lands (17 % over with the plain
fit, most of it the capstan model's error while the law reels in), and 0.25-0.29 kg from 3 s on (docs/EXPERIMENTS.md,
*The payload fit weighted by the eyelet friction*).

Example: a straight, weightless arm whose tendons all read 10 N has ``d = 0`` and no payload; tendon 0
(sigma = 45 deg) reading 20 N more gives ``A^T tau`` on segment 1 of ``-0.025 * 20 * (cos 45, sin 45)``
``= (-0.354, -0.354)`` N m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from pcc.geometry import ArmGeometry, to_kappa
from topside.config import LoadConfig, NominalModelConfig
from topside.motion import ArmMotion
from topside.shape import MASS_POINTS, station_arcs
from topside.small_arrays import finite

G_M_S2 = 9.80665
WATER_DENSITY_KG_M3 = 1000.0
SETTLED_FRACTION = 0.05
"""A landing is announced once the estimate moved by less than this fraction over ``load.confirm_s``."""
RIDGE_N = 0.05
"""Ridge weight of the tip-force fit, relative to the largest squared singular value of ``J_tip``."""
UNWEIGHABLE_M = 0.03
"""``|J_tip^T g|`` (m) around which a tip weight stops bending the arm (its bends within about 1 deg of straight
along gravity): the weight is fitted as ``w = (s . W d) ss / (ss^2 + UNWEIGHABLE_M^4)`` with ``s = J_tip^T g`` and
``ss = s . W s`` (``W`` the fit's weights, mean 1), the least-squares ``(s . W d) / ss`` wherever the arm is bent
(within 1e-5 of it at the disturbance goal) and fading to 0 as ``s`` does, instead of dividing the residual's noise
by nothing (a straight arm cannot weigh)."""
PAYLOAD_MAX_KG = 1e6
"""The largest payload an ArmState carries (its schema's bound): a larger estimate is published as this."""


def buoyancy_factor(density_kg_m3: float) -> float:
    """A payload's weight in water over its weight in air, ``1 - rho_water / rho``: 0.873 for steel."""
    return 1.0 - WATER_DENSITY_KG_M3 / density_kg_m3


@dataclass
class LoadEstimate:
    """What the observer says: the payload mass (kg) and its unit force direction in the base frame, the
    generalised disturbance ``r`` left after the payload (N m, flattened like ``k``), and whether a payload is
    held (after the landing event, until the leaving one)."""

    payload_kg: float = 0.0
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    disturbance_Nm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    present: bool = False


class LoadObserver:
    """See the module docstring. ``update`` once per control cycle; ``feedforward_weight_N`` is the payload's
    weight in water the improved law's feed-forward holds (0 when the feed-forward is off)."""

    def __init__(self, geometry: ArmGeometry, model: NominalModelConfig, load: LoadConfig, reporter=None, *,
                 imu_from_end_m=0.0) -> None:
        self.geometry = geometry
        self.config = load
        self.reporter = reporter
        n = geometry.n_segments
        # The curvature coordinates are the IMUs': the payload's lever on them is measured on their arcs.
        self._arcs, _ = station_arcs(geometry, imu_from_end_m)
        self._motion = ArmMotion(self._arcs, model, load.velocity_filter_s) if load.motion else None
        self._n = n
        self._a_t = np.array(geometry.tendon_jacobian_kappa()).T  # (2n, n n_t)
        self._a_t_sq = self._a_t**2  # each line's share of each coordinate's friction variance (fit_weights)
        self._stiffness = np.repeat(np.asarray(model.bending_stiffness_Nm_per_rad, dtype=float), 2)
        self._buoyancy = buoyancy_factor(model.payload_density_kg_m3)
        self._weights = np.asarray(model.segment_wet_weight_N, dtype=float)
        self.gravity = np.array([0.0, 0.0, -1.0])
        self.estimate = LoadEstimate(disturbance_Nm=np.zeros(2 * n))
        self.feedforward_weight_N = 0.0
        self._fast: np.ndarray | None = None
        self._slow: np.ndarray | None = None
        self._since_s: float | None = None
        self._since_kg = 0.0
        self._tare_N = 0.0
        self._carried_N = 0.0
        self._goal_q: np.ndarray | None = None
        self._goal_s = -np.inf

    def reset(self) -> None:
        """Forget the filters (after a zero or a restart); the payload state is kept."""
        self._fast = self._slow = None
        if self._motion is not None:
            self._motion.reset()

    def weight_forces(self, k: np.ndarray) -> np.ndarray:
        """The nominal generalised force of the segments' wet weight at ``k`` (n, 2), flattened (2n,)."""
        return self.geometry.weight_forces_kappa(k, self.gravity, self._weights, MASS_POINTS).reshape(-1)

    def residual(self, k: np.ndarray, tensions_N: np.ndarray) -> np.ndarray:
        """The unfiltered statics residual ``K_nom k + A^T tau - Q_w(k)`` (2n,)."""
        return self._stiffness * k.reshape(-1) + self._a_t @ np.asarray(tensions_N, dtype=float) - self.weight_forces(k)

    def fit_weights(self, friction_band_N: np.ndarray | None) -> np.ndarray:
        """The weight fit's weight of each curvature coordinate (2n,), their mean 1: ``1 / (floor^2 + sum_j (A_cj
        b_j)^2)`` with ``b_j`` each tendon's friction band (N, ``CapstanCompensation.band_N``) and the floor
        ``load.fit_floor_Nm``. All 1 without a band: the plain least squares."""
        if friction_band_N is None:
            return np.ones(2 * self._n)
        band = np.asarray(friction_band_N, dtype=float)
        if band.shape != (self._a_t.shape[1],) or not np.all(np.isfinite(band)):
            return np.ones(2 * self._n)
        weights = 1.0 / (self.config.fit_floor_Nm**2 + self._a_t_sq @ (band**2))
        return weights / float(np.mean(weights))

    def update(self, now_s: float, q: np.ndarray, tensions_N: np.ndarray, estimator, base_imu_wxyz,
               dt_s: float, goal_q: np.ndarray | None = None,
               friction_band_N: np.ndarray | None = None) -> np.ndarray:
        """One control cycle: filter the residual, split it, announce a payload landing or leaving. Gravity in
        the base frame comes from ``estimator.gravity_in_base(base_imu_wxyz)``. ``goal_q`` (the goal in force)
        starts the tare window when it changes (see the module docstring; None: no tare). ``friction_band_N``
        (n*n_t,), how far the eyelet friction can take each tendon's tension inside the arm from its estimate,
        weighs the payload fit (``fit_weights``; None: plain least squares). Returns the tip force (base frame,
        N) the feed-forward is to hold (zeros with ``load.estimate`` or ``load.feedforward`` off)."""
        if not self.config.estimate:
            return np.zeros(3)
        self.gravity = estimator.gravity_in_base(base_imu_wxyz)
        k = to_kappa(q)
        raw = self.residual(k, tensions_N)
        _, jac = self._arcs.tip_position_and_jacobian_kappa(k)
        if self._motion is not None:
            raw = raw + self._motion.motion_force(k, dt_s, self.estimate.payload_kg, tip_jacobian=jac)
        self._fast = _lowpass(self._fast, raw, dt_s, self.config.filter_s)
        self._slow = _lowpass(self._slow, raw, dt_s, self.config.report_filter_s)
        s = jac.T @ self.gravity
        s_w = s * self.fit_weights(friction_band_N)
        ss = float(s @ s_w)
        fit = ss / (ss * ss + UNWEIGHABLE_M**4)
        w_fast = float(s_w @ self._fast) * fit
        w_slow = float(s_w @ self._slow) * fit
        e = self.estimate
        settling = self._tare(now_s, w_slow, goal_q)
        w_slow -= self._tare_N
        w_fast -= self._tare_N
        held = self.config.feedforward and e.present
        self.feedforward_weight_N = max(w_fast, 0.0) * self.config.feedforward_gain if held else 0.0
        e.payload_kg = max(w_slow, 0.0) / (G_M_S2 * self._buoyancy)
        e.disturbance_Nm = self._slow - w_slow * s
        e.direction = _tip_force_direction(jac, self.gravity, w_slow, e.disturbance_Nm)
        if not settling:
            self._events(now_s)
        return self.feedforward_weight_N * self.gravity

    def _tare(self, now_s: float, w_N: float, goal_q: np.ndarray | None) -> bool:
        """Follow the tare through ``load.tare_s`` after the goal changes (True while it does): what the statics
        read there beyond the payload carried into the move is the nominal model's error at that posture."""
        if goal_q is None or self.config.tare_s <= 0.0:
            return False
        if self._goal_q is None or self._goal_q.shape != goal_q.shape or not np.array_equal(self._goal_q, goal_q):
            self._goal_q, self._goal_s = np.array(goal_q, dtype=float), now_s
            self._carried_N = max(w_N - self._tare_N, 0.0) if self.estimate.present else 0.0
        if now_s - self._goal_s >= self.config.tare_s:
            return False
        self._tare_N = w_N - self._carried_N
        self._since_s = None
        return True

    def _events(self, now_s: float) -> None:
        e, c = self.estimate, self.config
        crossing = e.payload_kg < 0.5 * c.detect_kg if e.present else e.payload_kg > c.detect_kg
        if not crossing:
            self._since_s = None
            return
        if self._since_s is None:
            self._since_s, self._since_kg = now_s, e.payload_kg
        if now_s - self._since_s < c.confirm_s - 1e-9:
            return
        # Landed once the estimate has settled: it moved by less than SETTLED_FRACTION over confirm_s.
        if e.present is False and abs(e.payload_kg - self._since_kg) > SETTLED_FRACTION * e.payload_kg:
            self._since_s, self._since_kg = now_s, e.payload_kg
            return
        self._since_s = None
        e.present = not e.present
        if self.reporter is not None:
            if e.present:
                d = e.direction
                self.reporter.event("info", "payload_landed", f"{e.payload_kg:.2f} kg at the tip (force along "
                                    f"{d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f} in the base frame)", now_s=now_s)
            else:
                self.reporter.event("info", "payload_left", f"payload gone: {e.payload_kg:.2f} kg at the tip",
                                    now_s=now_s)

    def state_fields(self) -> dict:
        """The ArmState fields of the estimate."""
        e = self.estimate
        payload = 0.0 if math.isnan(e.payload_kg) else min(max(float(e.payload_kg), 0.0), PAYLOAD_MAX_KG)
        return {"payload_kg": payload, "payload_dir": finite(e.direction).tolist(),
                "load_Nm": finite(e.disturbance_Nm).tolist()}


@njit(cache=True)
def _tip_force_direction(jac: np.ndarray, gravity: np.ndarray, weight_N: float, rest_Nm: np.ndarray) -> np.ndarray:
    """The unit direction of the tip force (zeros if there is none): the weight along gravity plus a ridge fit
    of what is left, so that friction in the directions the tip Jacobian barely sees does not swing it
    (compiled: numba, cached next to this file)."""
    normal = jac @ jac.T
    ridge = RIDGE_N * np.linalg.eigvalsh(normal)[-1]  # the largest squared singular value of J_tip
    force = weight_N * gravity + np.linalg.solve(normal + ridge * np.eye(3), jac @ rest_Nm)
    norm = np.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
    return force / norm if norm > 1e-9 else np.zeros(3)


def _lowpass(state: np.ndarray | None, x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    if state is None or tau_s <= 0.0:
        return x.copy()
    return state + (dt_s / (tau_s + dt_s)) * (x - state)


def tip_force_generalised(geometry: ArmGeometry, k: np.ndarray, force_N: np.ndarray) -> np.ndarray:
    """``J_tip(k)^T F``: the generalised force (2n,) of a tip force ``F`` (base frame, N) at ``k`` (n, 2)."""
    _, jac = geometry.tip_position_and_jacobian_kappa(k)
    return jac.T @ np.asarray(force_N, dtype=float)


__all__ = ["LoadEstimate", "LoadObserver", "buoyancy_factor", "tip_force_generalised"]
