"""The arm's shape beyond PCC: the topside's nominal statics model, the sag it predicts, and a rod estimate.

Statics (PCC, curvature vectors ``k`` (n, 2)): ``K_i k_i = Q_g,i(k) + Q_t,i``, with ``Q_t = -A^T tau`` the
tendons' generalised force (measured tensions, ``A = dl/dk`` with the proximal routing of the model) and
``Q_g = w G(k)`` the wet weight's, by virtual work on ``MASS_POINTS`` points per segment at ``(j + 1/2) / m``
of its arc (``G`` for a unit weight per segment along the measured gravity direction).
:func:`sag` solves it for the arm's own weight; :func:`gravity_forces` is ``G``.

Rod estimate (:class:`ShapeEstimator`). One IMU per segment tip measures the rotation of the segment, the
integral of its curvature, not how the curvature is spread along it. The statics prior gives that: along
a rod ``EI du/ds = -e3 x F`` (body frame), ``F`` the weight distal to ``s``; the tendons' moment is constant
along a segment. So in angle units ``k(s) = k_bar + (s / L - 1/2) Delta`` with ``Delta = -L F_xy / K``
(``F`` in the frame at the segment's middle, ``K = EI / L``), and ``k_bar`` the PCC estimate (the same
rotation, exactly when ``Delta`` is parallel to ``k_bar``). The backbone (middle and tip of every segment) is
the PCC one displaced to first order in ``Delta`` (closed form, two-point Gauss quadrature along each arc).
The tip's covariance adds the IMU noise through the PCC position Jacobian and the prior's uncertainty
(``shape.prior_uncertainty`` of ``Delta``, through ``d tip / d Delta_i = (L_i / 12) R_{i-1}``).

IMU stations (``imu_from_end_m``, ``delta_i``): an IMU on a bead reads the arm ``delta_i`` short of its segment's
end, where the last gap before it closes the segment's bend. Segment i then bends between IMU i-1 and IMU i: its
arc is ``L_i - delta_i + delta_{i-1}`` long (``delta_0 = 0``) with the IMUs' relative rotation, and the last IMU's
bead runs straight ``delta_n`` to the tip (docs/DESIGN.md section 4.3a).

Example: a straight arm under gravity along its axis has ``Delta = 0``: the rod estimate is the PCC one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from pcc.arcs import arc_coefficients_scalar
from pcc.geometry import ArmGeometry

MASS_POINTS = 4
"""Lumped weight points per segment, at (j + 1/2) / MASS_POINTS of its arc."""
BACKBONE_POINTS = 2
"""Backbone points per segment in the estimate (its middle and its tip), after the base."""
COVARIANCE_EVERY = 10
"""The tip covariance is recomputed every this many updates (it follows the slow posture, not the noise)."""


@dataclass(frozen=True)
class ArmModel:
    """The nominal parameters the statics use (SI units): what ``topside calibrate`` fits."""

    bending_stiffness_Nm_per_rad: tuple[float, ...]
    wet_weight_N: tuple[float, ...]
    tendon_stiffness_N_per_m: float
    proximal_routing_radius_m: float = 0.0
    friction_moment_Nm: tuple[float, ...] = ()
    """The band within which friction holds a segment short of its friction-free sag (zero only)."""

    @classmethod
    def from_config(cls, config) -> ArmModel:
        m, s = config.model, config.shape
        return cls(tuple(m.bending_stiffness_Nm_per_rad), tuple(m.segment_wet_weight_N), m.tendon_stiffness_N_per_m,
                   config.geometry.proximal_routing_radius_m, tuple(s.zero_friction_Nm))


def station_arcs(geometry: ArmGeometry, imu_from_end_m) -> tuple[ArmGeometry, np.ndarray]:
    """The arcs between the IMU stations (see the module docstring: segment i bends between IMU i-1 and IMU i,
    ``L_i - delta_i + delta_{i-1}`` long) as a geometry (``geometry`` itself when every offset is 0), and the
    offsets ``delta`` (n,). Raises ``ValueError`` for an offset outside [0, half its segment)."""
    offsets = np.broadcast_to(np.asarray(imu_from_end_m, dtype=float), (geometry.n_segments,))
    if np.any(offsets < 0.0) or np.any(offsets >= 0.5 * geometry.segment_lengths_m):
        raise ValueError(f"imu_from_end_m must lie in [0, half a segment), got {offsets.tolist()}")
    if not np.any(offsets):
        return geometry, offsets
    arcs = geometry.segment_lengths_m - offsets + np.concatenate([[0.0], offsets[:-1]])
    return dataclasses.replace(geometry, segment_lengths_m=arcs), offsets


def gravity_forces(geometry: ArmGeometry, k: np.ndarray, gravity_base: np.ndarray,
                   weights_N: np.ndarray, payload_N: float = 0.0) -> np.ndarray:
    """Generalised force (n, 2) of the weights (``weights_N`` per segment on ``MASS_POINTS`` points,
    ``payload_N`` at the tip) along the unit ``gravity_base``: ``-dV/dk`` by virtual work
    (``ArmGeometry.weight_forces_kappa``). Example: a straight arm under ``(0, 0, -1)`` -> zeros."""
    return geometry.weight_forces_kappa(k, gravity_base, weights_N, MASS_POINTS, payload_N)


def tendon_forces(geometry: ArmGeometry, tensions_N: np.ndarray) -> np.ndarray:
    """``Q_t = -A^T tau`` (n, 2) of measured tensions (negative readings count as 0)."""
    tau = np.clip(np.nan_to_num(np.asarray(tensions_N, dtype=float)), 0.0, None)
    return (-geometry.tendon_jacobian_kappa().T @ tau).reshape(-1, 2)


@dataclass(frozen=True)
class Sag:
    """The configuration (n, 2) the nominal model puts the arm in, and the friction band's share of it."""

    k: np.ndarray
    friction_free_k: np.ndarray
    uncertainty_rad: np.ndarray
    """Per segment: how far friction may hold the arm from ``friction_free_k`` (``D_i / K_i``)."""


def sag(geometry: ArmGeometry, model: ArmModel, gravity_base: np.ndarray, tensions_N: np.ndarray | None = None,
        *, iterations: int = 60, relax: float = 0.7, tol_rad: float = 1e-7) -> Sag:
    """Solve ``K k = Q_g(k) - A^T tau(k)`` by relaxed fixed-point iteration, the tendons stretched by the sag
    itself (``tau_j = k_t max(0, A_j k)``: at rest length when straight, the nominal tendon stiffness and
    routing), then shrink each segment's bend by its friction band (an arm that sagged from straight stops
    ``D`` short of equilibrium). The measured ``tensions_N`` are not used: through a routing the model does not
    know they read as a bend the wrong way (the bead twin under a tilted gravity: -8 deg for +8 deg), so the
    tendons' reaction is the model's own. Example: gravity along the straight arm -> ``k = 0``."""
    n = geometry.n_segments
    a = geometry.tendon_jacobian_kappa()
    stiffness = np.repeat(np.asarray(model.bending_stiffness_Nm_per_rad, dtype=float), 2)
    k = np.zeros(2 * n)
    for _ in range(iterations):
        taut = (a @ k) > 0.0
        m = np.diag(stiffness) + model.tendon_stiffness_N_per_m * (a[taut].T @ a[taut])
        q_g = gravity_forces(geometry, k.reshape(n, 2), gravity_base, model.wet_weight_N).reshape(-1)
        step = relax * (np.linalg.solve(m, q_g) - k)
        k = k + step
        if float(np.max(np.abs(step))) < tol_rad:
            break
    k = k.reshape(n, 2)
    band = np.asarray(model.friction_moment_Nm or (0.0,) * n, dtype=float)
    held = band / stiffness[0::2]
    norms = np.linalg.norm(k, axis=1)
    shrink = np.clip(1.0 - held / np.maximum(norms, 1e-12), 0.0, 1.0)
    return Sag(k * shrink[:, None] + 0.0, k + 0.0, held)  # + 0.0: no -0.0, whose phi would read pi


_GAUSS = (0.5 - 0.5 / math.sqrt(3.0), 0.5 + 0.5 / math.sqrt(3.0))


# The per-cycle path below is compiled (numba, cached next to this file after the first call).
@njit(cache=True)
def _arc(kx: float, ky: float, length: float) -> tuple:
    """Local rotation (9 floats) and tip (3 floats) of an arc of curvature vector ``(kx, ky)``, length ``length``."""
    a, b, _, _, _ = arc_coefficients_scalar(kx * kx + ky * ky)
    rot = (1.0 - b * kx * kx, -b * kx * ky, a * kx, -b * kx * ky, 1.0 - b * ky * ky, a * ky, -a * kx, -a * ky,
           1.0 - b * (kx * kx + ky * ky))
    return rot, (length * b * kx, length * b * ky, length * a)


@njit(cache=True)
def _shift(kx: float, ky: float, dx: float, dy: float, length: float, upto: float) -> tuple[float, float, float]:
    """First-order displacement (segment base frame) of the point at fraction ``upto`` of a PCC segment when its
    curvature vector becomes ``k + (f - 1/2) Delta`` along it: ``int_0^upto omega(f) x (p(upto) - p(f)) L df``,
    ``omega = R(f k) (-dk_y, dk_x, 0) / L``, by two-point Gauss quadrature."""
    _, end = _arc(upto * kx, upto * ky, upto * length)
    sx = sy = sz = 0.0
    for g in _GAUSS:
        f = g * upto
        rot, pos = _arc(f * kx, f * ky, f * length)
        ux, uy = -(f - 0.5) * dy, (f - 0.5) * dx
        wx, wy, wz = rot[0] * ux + rot[1] * uy, rot[3] * ux + rot[4] * uy, rot[6] * ux + rot[7] * uy
        rx, ry, rz = end[0] - pos[0], end[1] - pos[1], end[2] - pos[2]
        sx += 0.5 * upto * (wy * rz - wz * ry)
        sy += 0.5 * upto * (wz * rx - wx * rz)
        sz += 0.5 * upto * (wx * ry - wy * rx)
    return sx, sy, sz


@njit(cache=True)
def _gradients(k: np.ndarray, gravity: np.ndarray, frames: np.ndarray, lengths: np.ndarray, stiffness: np.ndarray,
               weights: np.ndarray, payload: float) -> np.ndarray:
    """``Delta`` (n, 2) of the rod prior (ShapeEstimator.gradients) at ``k`` (n, 2), its frames (n+1, 4, 4)."""
    n = k.shape[0]
    out = np.zeros((n, 2))
    gx, gy, gz = gravity[0], gravity[1], gravity[2]
    distal = payload
    for i in range(n - 1, -1, -1):
        load = distal + 0.5 * weights[i]
        distal += weights[i]
        r0 = frames[i]
        # gravity in the segment's base frame, then in the frame at its middle
        bx = r0[0, 0] * gx + r0[1, 0] * gy + r0[2, 0] * gz
        by = r0[0, 1] * gx + r0[1, 1] * gy + r0[2, 1] * gz
        bz = r0[0, 2] * gx + r0[1, 2] * gy + r0[2, 2] * gz
        m, _ = _arc(0.5 * k[i, 0], 0.5 * k[i, 1], 0.0)
        fx = load * (m[0] * bx + m[3] * by + m[6] * bz)
        fy = load * (m[1] * bx + m[4] * by + m[7] * bz)
        out[i, 0] = -lengths[i] * fx / stiffness[i]
        out[i, 1] = -lengths[i] * fy / stiffness[i]
    return out


@njit(cache=True)
def _backbone(k: np.ndarray, delta: np.ndarray, frames: np.ndarray, lengths: np.ndarray, rod: bool,
              tip_bead_m: float) -> np.ndarray:
    """The backbone (2 n + 1, 3): the PCC one of ``k`` (n, 2) and its frames (n+1, 4, 4) shifted to first order
    in ``delta`` (:func:`_shift`), the last IMU's bead (``tip_bead_m``) straight to the tip."""
    n = k.shape[0]
    pts = np.zeros((2 * n + 1, 3))
    cx = cy = cz = 0.0
    for i in range(n):
        r0 = frames[i]
        kx, ky, length = k[i, 0], k[i, 1], lengths[i]
        dx, dy = delta[i, 0], delta[i, 1]
        _, mid = _arc(0.5 * kx, 0.5 * ky, 0.5 * length)
        sm = se = (0.0, 0.0, 0.0)
        if rod and (dx != 0.0 or dy != 0.0):
            sm = _shift(kx, ky, dx, dy, length, 0.5)
            se = _shift(kx, ky, dx, dy, length, 1.0)
        px, py, pz = mid[0] + sm[0], mid[1] + sm[1], mid[2] + sm[2]
        for j in range(3):
            pts[2 * i + 1, j] = r0[j, 3] + (cx, cy, cz)[j] + r0[j, 0] * px + r0[j, 1] * py + r0[j, 2] * pz
        cx += r0[0, 0] * se[0] + r0[0, 1] * se[1] + r0[0, 2] * se[2]
        cy += r0[1, 0] * se[0] + r0[1, 1] * se[1] + r0[1, 2] * se[2]
        cz += r0[2, 0] * se[0] + r0[2, 1] * se[1] + r0[2, 2] * se[2]
        end = frames[i + 1]
        pts[2 * i + 2, 0], pts[2 * i + 2, 1], pts[2 * i + 2, 2] = end[0, 3] + cx, end[1, 3] + cy, end[2, 3] + cz
    if tip_bead_m:  # the last IMU's bead, straight along its axis
        for j in range(3):
            pts[2 * n, j] += tip_bead_m * frames[n, j, 2]
    return pts


@njit(cache=True)
def _tip_covariance(jac: np.ndarray, var_k: float, delta: np.ndarray, frames: np.ndarray, lengths: np.ndarray,
                    prior: float) -> np.ndarray:
    """The tip's covariance (3, 3): the IMU noise ``var_k`` through the tip Jacobian ``jac`` (3, 2n), plus the
    prior's uncertainty ``prior |Delta_i|`` through ``d tip / d Delta_i = (L_i / 12) R_{i-1}`` (its first two
    columns; ``frames`` (n+1, 4, 4) the chain's)."""
    cov = np.zeros((3, 3))
    for a in range(3):
        for c in range(3):
            total = 0.0
            for j in range(jac.shape[1]):
                total += jac[a, j] * jac[c, j]
            cov[a, c] = var_k * total
    if prior > 0.0:
        for i in range(delta.shape[0]):
            spread = (prior * math.hypot(delta[i, 0], delta[i, 1]) * lengths[i] / 12.0) ** 2
            for a in range(3):
                for c in range(3):
                    cov[a, c] += spread * (frames[i, a, 0] * frames[i, c, 0] + frames[i, a, 1] * frames[i, c, 1])
    return cov


class ShapeEstimator:
    """Backbone, tip and tip covariance from the PCC estimate, the measured gravity and the nominal model
    (see the module docstring). ``model = "pcc"`` keeps the arcs (``Delta = 0``): for a PCC arm.

    Example: ``ShapeEstimator(geometry, model).update(k, gravity)`` then ``tip_xyz_m``, ``backbone_xyz_m``
    ((2 n + 1, 3)), ``tip_cov_m2`` (3, 3).
    """

    def __init__(self, geometry: ArmGeometry, model: ArmModel, *, rod: bool = True, imu_noise_deg: float = 0.5,
                 prior_uncertainty: float = 0.3, imu_from_end_m=0.0) -> None:
        self.geometry, self.model, self.rod = geometry, model, rod
        self.payload_N = 0.0
        """Wet weight at the tip (N), from a load observer if one is fitted; 0 otherwise."""
        n = geometry.n_segments
        self._arcs, offsets = station_arcs(geometry, imu_from_end_m)
        self.shaped = rod or bool(np.any(offsets > 0.0))
        """Whether this estimate differs from the PCC arcs through the IMU configuration (rod prior or IMUs
        short of the segment ends): what task-space IK corrects for."""
        self._tip_bead_m = float(offsets[-1])  # the last IMU's bead, straight to the tip
        self._lengths = np.array(self._arcs.segment_lengths_m, dtype=float)
        self._k_seg = np.asarray(model.bending_stiffness_Nm_per_rad, dtype=float)
        self._w = np.asarray(model.wet_weight_N, dtype=float)
        # Relative rotation of two IMUs: twice one IMU's per-axis variance (isotropic noise / sqrt 3).
        self._var_k = 2.0 * (math.radians(imu_noise_deg) ** 2) / 3.0
        self._prior = prior_uncertainty
        self.tip_xyz_m = np.zeros(3)
        self.tip_cov_m2 = np.zeros((3, 3))
        self.backbone_xyz_m = np.zeros((n * BACKBONE_POINTS + 1, 3))
        self.delta = np.zeros((n, 2))
        self.valid = False
        self._updates = 0

    def gradients(self, k: np.ndarray, gravity_base: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """``Delta`` (n, 2): the change of each segment's curvature vector from its base to its tip, at ``k``
        (n, 2) whose frames are ``frames`` (``frames_kappa(k)``)."""
        if not self.rod:
            return np.zeros((self.geometry.n_segments, 2))
        return _gradients(np.ascontiguousarray(k, dtype=float), np.ascontiguousarray(gravity_base, dtype=float),
                          frames, self._lengths, self._k_seg, self._w, float(self.payload_N))

    def update(self, k: np.ndarray, gravity_base: np.ndarray) -> None:
        """Estimate from the IMU configuration's curvature vectors ``k`` (n, 2) and the unit gravity in the base
        frame: the PCC backbone of the IMUs' arcs shifted to first order in ``Delta`` (:func:`_shift`), and
        the last IMU's bead straight to the tip."""
        k = np.ascontiguousarray(k, dtype=float)
        frames = self._arcs.frames_kappa(k)
        delta = self.gradients(k, gravity_base, frames)
        self.backbone_xyz_m = _backbone(k, delta, frames, self._lengths, self.rod, self._tip_bead_m)
        self.tip_xyz_m = self.backbone_xyz_m[-1].copy()
        self.delta = delta
        self._updates += 1
        if self._updates % COVARIANCE_EVERY != 1 and self.valid:
            return  # the covariance changes slowly: refreshed every COVARIANCE_EVERY updates
        _, jac = self._arcs.tip_position_and_jacobian_kappa(k)
        self.tip_cov_m2 = _tip_covariance(jac, self._var_k, delta, frames, self._lengths,
                                          self._prior if self.rod else 0.0)
        self.valid = True

    def correction_m(self, k: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        """Rod tip less PCC tip (m) at ``k``: what PCC inverse kinematics aims off by."""
        self.update(k, gravity_base)
        return self.tip_xyz_m - self.geometry.tip_kappa(k)[:3, 3]

    def state_fields(self) -> dict:
        """The ArmState fields of this estimate (none while it is not valid)."""
        if not self.valid:
            return {}
        return {"tip_est_xyz_m": self.tip_xyz_m.tolist(), "tip_cov_m2": self.tip_cov_m2.reshape(-1).tolist(),
                "backbone_xyz_m": self.backbone_xyz_m.reshape(-1).tolist()}


__all__ = ["BACKBONE_POINTS", "MASS_POINTS", "ArmModel", "Sag", "ShapeEstimator", "gravity_forces",
           "sag", "station_arcs", "tendon_forces"]
