"""The arm's own motion in water, as the load observer sees it: the tendons' work on its inertia and its drag.

The load observer (topside/load.py) reads the external load from the statics residual ``K k + A^T tau - Q_w``.
While the arm moves, part of what the tendons pull goes into accelerating the arm with the water it carries
along, and into the water's drag; a static residual reads both as load. The equation of motion in the curvature
coordinates (the bend-angle vectors ``k`` of the nominal PCC arm), the velocity-squared Coriolis terms left out,

    dp/dt = Q_ext + Q_w(k) + Q_drag - K k - A^T tau,      p = M(k) k_dot   (the generalised momentum)

gives the external load as the static residual plus what the motion takes:

    Q_ext = (K k + A^T tau - Q_w) + dp/dt - Q_drag

``motion_force`` returns ``dp/dt - Q_drag`` (2n,), N m per unit of curvature. The observer low-passes the sum,
so ``dp/dt`` is a plain difference of ``p`` over one control period (the low-pass of a derivative, as a
momentum observer does). ``k_dot`` is the difference of the curvature low-passed by ``load.velocity_filter_s``.

The nominal arm: each segment's mass in air ``model.segment_mass_kg`` plus the water it carries across,
``C_A rho pi D^2 / 4`` per metre of a cylinder of the beads' width ``D = model.arm_width_m`` (added mass
coefficient ``C_A = model.added_mass_coefficient``, 1.0 for a circular cylinder, DNV-RP-C205), lumped on
``MASS_POINTS`` points per segment (as the weights are, topside/shape.py), ``M = sum_j m_j J_j^T J_j``; the
payload at the tip with its own added mass (a sphere's, half its volume of water); the drag on each point's
stretch of arm ``l_j``, Morison's ``f_j = -1/2 rho C_D D l_j |v_j| v_j`` with ``v_j = J_j k_dot`` (``C_D =
model.drag_coefficient``, 1.2 for a circular cylinder at sub-critical Reynolds numbers, DNV-RP-C205).

Assumptions, and where they fail: the arm bends as PCC arcs between the IMU stations (a chain of beads moves
its middle a little differently); the added mass and the drag act on the whole velocity of each point (the
axial part, along the backbone, has neither, but the arm's bending moves it across); the water is still; the
velocity comes from the IMU estimate, so its noise enters ``dp/dt`` (the observer's low-pass takes it out), and
a jump of the estimate (a new zero) is not motion: a step of more than ``MAX_STEP_RAD`` in one period, or an
estimate that is not finite, starts the velocity again from rest.

Example: the paper's arm (0.18 kg a segment, beads 62 mm wide) carries 1.01 kg of water per segment across:
a segment-1 bend of 1 rad/s^2, the arm straight and still, takes 0.69 N m from the tendons beyond the statics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pcc.geometry import ArmGeometry
from topside.config import NominalModelConfig
from topside.shape import MASS_POINTS

WATER_DENSITY_KG_M3 = 1000.0
SPHERE_ADDED_MASS = 0.5
"""Added mass coefficient of a sphere (potential flow; DNV-RP-C205): a payload carries half its volume of water."""
MAX_STEP_RAD = 0.2
"""A curvature step larger than this in one control period is the estimate jumping (a zero), not the arm moving."""


class ArmMotion:
    """See the module docstring. ``motion_force(k, dt_s, payload_kg)`` once per control cycle; ``reset`` after a
    zero or a restart."""

    def __init__(self, geometry: ArmGeometry, model: NominalModelConfig, velocity_filter_s: float) -> None:
        n = geometry.n_segments
        self.geometry = geometry
        lengths = np.asarray(geometry.segment_lengths_m, dtype=float)
        width = float(model.arm_width_m)
        area = math.pi * width**2 / 4.0
        water = np.asarray(model.added_mass_coefficient, dtype=float) * WATER_DENSITY_KG_M3 * area * lengths
        self.segment_inertia_kg = np.asarray(model.segment_mass_kg, dtype=float) + water
        """Mass in air plus the added mass, per segment (kg)."""
        self._point_mass = np.repeat(self.segment_inertia_kg / MASS_POINTS, MASS_POINTS)
        self._point_drag = np.repeat(0.5 * WATER_DENSITY_KG_M3 * model.drag_coefficient * width * lengths
                                     / MASS_POINTS, MASS_POINTS)
        self._payload_inertia = 1.0 + SPHERE_ADDED_MASS * WATER_DENSITY_KG_M3 / model.payload_density_kg_m3
        self.velocity_filter_s = float(velocity_filter_s)
        self._n = n
        self._smooth: np.ndarray | None = None
        self._momentum: np.ndarray | None = None
        self.velocity = np.zeros(2 * n)
        """The last ``k_dot`` (2n,), rad/s."""

    def reset(self) -> None:
        """Start again from rest (after a zero or a restart)."""
        self._smooth = self._momentum = None
        self.velocity = np.zeros(2 * self._n)

    def momentum_and_drag(self, k: np.ndarray, k_dot: np.ndarray, payload_kg: float = 0.0,
                          tip_jacobian: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``p = M(k) k_dot`` and ``Q_drag`` (each (2n,)) at curvature ``k`` (n, 2) and rate ``k_dot`` (2n,),
        with ``payload_kg`` at the tip (``tip_jacobian``: the tip's ``(3, 2n)`` Jacobian at ``k`` if the caller
        has it, else computed here)."""
        jac = self.geometry.point_jacobians_kappa(k, MASS_POINTS)  # (points, 3, 2n)
        rate = np.ascontiguousarray(k_dot, dtype=float)
        momentum, drag = _momentum_and_drag(jac, rate, self._point_mass, self._point_drag)
        if payload_kg > 0.0:
            tip = self.geometry.tip_position_and_jacobian_kappa(k)[1] if tip_jacobian is None else tip_jacobian
            momentum = momentum + payload_kg * self._payload_inertia * tip.T @ (tip @ rate)
        return momentum, drag

    def motion_force(self, k: np.ndarray, dt_s: float, payload_kg: float = 0.0,
                     tip_jacobian: np.ndarray | None = None) -> np.ndarray:
        """``dp/dt - Q_drag`` (2n,): what the tendons spend on the arm's motion this period, beyond the statics
        (``tip_jacobian`` as in ``momentum_and_drag``)."""
        flat = np.asarray(k, dtype=float).reshape(-1)
        if not np.all(np.isfinite(flat)):  # no estimate: no motion, and nothing of it kept
            self.reset()
            return np.zeros_like(flat)
        if self._smooth is None or dt_s <= 0.0 or np.max(np.abs(flat - self._smooth)) > MAX_STEP_RAD:
            self.reset()
            self._smooth = flat.copy()
            self._momentum, _ = self.momentum_and_drag(k, self.velocity, payload_kg, tip_jacobian)
            return np.zeros_like(flat)
        previous = self._smooth
        self._smooth = previous + (dt_s / (self.velocity_filter_s + dt_s)) * (flat - previous)
        self.velocity = (self._smooth - previous) / dt_s
        momentum, drag = self.momentum_and_drag(k, self.velocity, payload_kg, tip_jacobian)
        rate = (momentum - self._momentum) / dt_s
        self._momentum = momentum
        return rate - drag


@njit(cache=True)
def _momentum_and_drag(jac: np.ndarray, k_dot: np.ndarray, mass: np.ndarray, drag: np.ndarray) -> tuple[np.ndarray,
                                                                                                        np.ndarray]:
    """``sum_j m_j J_j^T v_j`` and ``-sum_j c_j |v_j| J_j^T v_j`` with ``v_j = J_j k_dot``, over the points of
    ``jac`` (points, 3, 2n) (compiled: numba, cached next to this file)."""
    points, _, m = jac.shape
    momentum = np.zeros(m)
    force = np.zeros(m)
    for j in range(points):
        v0 = v1 = v2 = 0.0
        for c in range(m):
            v0 += jac[j, 0, c] * k_dot[c]
            v1 += jac[j, 1, c] * k_dot[c]
            v2 += jac[j, 2, c] * k_dot[c]
        speed = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        for c in range(m):
            along = jac[j, 0, c] * v0 + jac[j, 1, c] * v1 + jac[j, 2, c] * v2
            momentum[c] += mass[j] * along
            force[c] -= drag[j] * speed * along
    return momentum, force


__all__ = ["ArmMotion"]
