"""Piecewise-constant-curvature kinematics of the tendon-driven arm (paper Section II-C, docs/DESIGN.md).

A configuration ``q`` has shape ``(n, 2)`` with rows ``(phi, theta)``. Internally every map works in
the curvature-vector coordinates ``k = (theta cos phi, theta sin phi)`` (Della Santina, Bicchi, Rus 2020),
where the segment transform is an entire function of ``k``: the rotation is ``exp([(-k_y, k_x, 0)]x)`` and

    R = [[1 - b kx^2, -b kx ky, a kx],        t = L [b kx, b ky, a],
         [-b kx ky, 1 - b ky^2, a ky],        a = sin(theta)/theta, b = (1 - cos(theta))/theta^2,
         [-a kx,    -a ky,      1 - b s]],    s = theta^2 = kx^2 + ky^2.

``a`` and ``b`` and their derivatives in ``s`` come from :mod:`pcc.arcs` (Taylor series near the straight
arm), so nothing divides by theta and every map is exact at ``k = 0``.

Example: ``ArmGeometry.paper().tip(np.zeros((3, 2)))[:3, 3]`` -> ``[0, 0, 1]`` (the straight 1 m arm).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from pcc.arcs import arc_coefficients, arc_coefficients_scalar

__all__ = [
    "ArmGeometry",
    "GeometryError",
    "canonical",
    "from_kappa",
    "tendon_lengths_kappa",
    "tip_kappa",
    "to_kappa",
]


class GeometryError(ValueError):
    """An arm geometry (from code, a dict or a TOML file) is invalid; the message names the key."""


# ----------------------------------------------------------------------------------------------------
# Scalar building blocks (vectorised over segments)
# ----------------------------------------------------------------------------------------------------


def segment_rotations(kx: np.ndarray, ky: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations ``R(k_i)`` of every segment, shape ``(n, 3, 3)`` (the vectorised form of ``bend_rotation``)."""
    n = kx.shape[0]
    rot = np.empty((n, 3, 3))
    bxy = -b * kx * ky
    rot[:, 0, 0] = 1.0 - b * kx * kx
    rot[:, 0, 1] = bxy
    rot[:, 0, 2] = a * kx
    rot[:, 1, 0] = bxy
    rot[:, 1, 1] = 1.0 - b * ky * ky
    rot[:, 1, 2] = a * ky
    rot[:, 2, 0] = -a * kx
    rot[:, 2, 1] = -a * ky
    rot[:, 2, 2] = 1.0 - b * (kx * kx + ky * ky)
    return rot


def chain(rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compose segment transforms: return base-frame rotations ``(n+1, 3, 3)`` and origins ``(n+1, 3)``."""
    n = rot.shape[0]
    rot_0 = np.empty((n + 1, 3, 3))
    pos_0 = np.empty((n + 1, 3))
    rot_0[0] = np.eye(3)
    pos_0[0] = 0.0
    for i in range(n):
        pos_0[i + 1] = pos_0[i] + rot_0[i] @ trans[i]
        rot_0[i + 1] = rot_0[i] @ rot[i]
    return rot_0, pos_0


# The plain-float paths below are compiled (numba, cached next to this file after the first call): for a few
# segments the numpy path's cost is its per-call overhead, these take microseconds. Both are tested equal.


@njit(cache=True)
def bend_rotation(r: tuple, kx: float, ky: float, a: float, b: float) -> tuple:
    """``R @ R_seg`` in plain floats: the row-major rotation ``r`` (9 floats) followed by the bend of one
    segment with curvature vector ``(kx, ky)`` and arc coefficients ``a = sin(t)/t``, ``b = (1 - cos t)/t^2``
    (``t = |k|``). ``R_seg = [[1 - b kx^2, -b kx ky, a kx], [-b kx ky, 1 - b ky^2, a ky], [-a kx, -a ky,
    1 - b t^2]]`` is ``Rz(phi) Ry(theta) Rz(-phi)`` (docs/DESIGN.md) written in ``k``: exact at ``k = 0``.

    Example: ``bend_rotation((1, 0, 0, 0, 1, 0, 0, 0, 1), 0.0, 0.0, 1.0, 0.5)`` -> the identity.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    m00, m01, m02 = 1.0 - b * kx * kx, -b * kx * ky, a * kx
    m11, m12, m22 = 1.0 - b * ky * ky, a * ky, 1.0 - b * (kx * kx + ky * ky)
    return (
        r00 * m00 + r01 * m01 - r02 * m02, r00 * m01 + r01 * m11 - r02 * m12, r00 * m02 + r01 * m12 + r02 * m22,
        r10 * m00 + r11 * m01 - r12 * m02, r10 * m01 + r11 * m11 - r12 * m12, r10 * m02 + r11 * m12 + r12 * m22,
        r20 * m00 + r21 * m01 - r22 * m02, r20 * m01 + r21 * m11 - r22 * m12, r20 * m02 + r21 * m12 + r22 * m22,
    )


_IDENTITY9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@njit(cache=True)
def _segment_partials(kx: float, ky: float, length: float, s: float, a: float, b: float, a_s: float, b_s: float,
                      rx: float, ry: float, rz: float) -> tuple[float, float, float, float, float, float]:
    """``dt/dk + (dR/dk) r`` of one segment in its base frame, columns ``k_x`` then ``k_y`` (6 floats:
    ``v0x, v1x, v2x, v0y, v1y, v2y``): how a point fixed at ``r`` in the segment's tip frame moves with its
    curvature vector. ``s = |k|^2``; ``a, b, a_s, b_s`` its arc coefficients and their ``s``-derivatives.
    Linear in ``(length, r)``: ``w`` times it is the same call with ``w length, w r``.

    Example: a straight segment of 0.5 m and ``r = 0`` -> ``(0.25, 0, 0, 0, 0.25, 0)`` (its tip moves by
    ``L/2`` per unit of bend).
    """
    da_x, db_x, da_y, db_y = 2.0 * a_s * kx, 2.0 * b_s * kx, 2.0 * a_s * ky, 2.0 * b_s * ky
    cross_x = -db_x * kx * ky - b * ky
    cross_y = -db_y * kx * ky - b * kx
    return (
        length * (db_x * kx + b) + (-db_x * kx * kx - 2.0 * b * kx) * rx + cross_x * ry + (da_x * kx + a) * rz,
        length * db_x * ky + cross_x * rx - db_x * ky * ky * ry + da_x * ky * rz,
        length * da_x - (da_x * kx + a) * rx - da_x * ky * ry - (db_x * s + 2.0 * b * kx) * rz,
        length * db_y * kx - db_y * kx * kx * rx + cross_y * ry + da_y * kx * rz,
        length * (db_y * ky + b) + cross_y * rx + (-db_y * ky * ky - 2.0 * b * ky) * ry + (da_y * ky + a) * rz,
        length * da_y - da_y * kx * rx - (da_y * ky + a) * ry - (db_y * s + 2.0 * b * ky) * rz,
    )


@njit(cache=True)
def _chain_compiled(k: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The chain of curvature vectors ``k`` (n, 2), per segment: ``(kx, ky, L, s, a, b, a_s, b_s)`` (n, 8)
    (``s = |k|^2`` and its arc coefficients), the base-frame rotation before it (n, 9, row-major, ``R_0^{i}``),
    and the origin and rotation after it (n, 12: ``p_0^{i+1}`` then ``R_0^{i+1}``)."""
    n = k.shape[0]
    coeffs = np.empty((n, 8))
    rots = np.empty((n, 9))
    ends = np.empty((n, 12))
    rot = _IDENTITY9
    px = py = pz = 0.0
    for i in range(n):
        kx, ky, length = k[i, 0], k[i, 1], lengths[i]
        s = kx * kx + ky * ky
        a, b, a_s, b_s, _ = arc_coefficients_scalar(s)
        coeffs[i, 0], coeffs[i, 1], coeffs[i, 2], coeffs[i, 3] = kx, ky, length, s
        coeffs[i, 4], coeffs[i, 5], coeffs[i, 6], coeffs[i, 7] = a, b, a_s, b_s
        for j in range(9):
            rots[i, j] = rot[j]
        # the origin moves by R L (b kx, b ky, a), the rotation bends by bend_rotation
        tx, ty, tz = length * b * kx, length * b * ky, length * a
        px += rot[0] * tx + rot[1] * ty + rot[2] * tz
        py += rot[3] * tx + rot[4] * ty + rot[5] * tz
        pz += rot[6] * tx + rot[7] * ty + rot[8] * tz
        rot = bend_rotation(rot, kx, ky, a, b)
        ends[i, 0], ends[i, 1], ends[i, 2] = px, py, pz
        for j in range(9):
            ends[i, 3 + j] = rot[j]
    return coeffs, rots, ends


@njit(cache=True)
def _weight_forces_compiled(k: np.ndarray, lengths: np.ndarray, gx: float, gy: float, gz: float,
                            weights: np.ndarray, points: int, payload: float) -> np.ndarray:
    """Generalised force (2n,) of dead weights along the unit gravity ``(gx, gy, gz)``: ``weights[i] / points``
    at fractions ``(j + 1/2) / points`` of segment i's arc and ``payload`` at the tip, by virtual work
    ``Q_i = sum_p w_p (dp_p/dk_i)^T g``. The weights beyond segment i act through the segment as their total
    at their centroid (``dp/dk_i`` is linear in the point's place in the tip frame); those on it through the
    part of its arc below them (``d/dk [t(f k, f L)] = f t'(f k, f L)``)."""
    n = k.shape[0]
    coeffs, rots, ends = _chain_compiled(k, lengths)
    sums = np.empty((n, 3))
    along = np.empty((n, points, 5))  # per point: f, a, b, a_s, b_s of the arc below it
    for i in range(n):
        kx, ky, length, s = coeffs[i, 0], coeffs[i, 1], coeffs[i, 2], coeffs[i, 3]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = (rots[i, 0], rots[i, 1], rots[i, 2], rots[i, 3],
                                                       rots[i, 4], rots[i, 5], rots[i, 6], rots[i, 7], rots[i, 8])
        if i:
            px, py, pz = ends[i - 1, 0], ends[i - 1, 1], ends[i - 1, 2]
        else:
            px = py = pz = 0.0
        w = weights[i] / points
        sx = sy = sz = 0.0  # weight times position of the points on this segment, base frame
        for j in range(points):
            f = (j + 0.5) / points
            af, bf, af_s, bf_s, _ = arc_coefficients_scalar(f * f * s)
            along[i, j, 0], along[i, j, 1], along[i, j, 2], along[i, j, 3], along[i, j, 4] = f, af, bf, af_s, bf_s
            tx, ty, tz = f * length * bf * f * kx, f * length * bf * f * ky, f * length * af
            sx += w * (px + r00 * tx + r01 * ty + r02 * tz)
            sy += w * (py + r10 * tx + r11 * ty + r12 * tz)
            sz += w * (pz + r20 * tx + r21 * ty + r22 * tz)
        sums[i, 0], sums[i, 1], sums[i, 2] = sx, sy, sz
    out = np.zeros(2 * n)
    total = payload
    # weight times position of what lies beyond
    mx, my, mz = payload * ends[n - 1, 0], payload * ends[n - 1, 1], payload * ends[n - 1, 2]
    for i in range(n - 1, -1, -1):
        kx, ky, length, s, a, b, a_s, b_s = (coeffs[i, 0], coeffs[i, 1], coeffs[i, 2], coeffs[i, 3], coeffs[i, 4],
                                             coeffs[i, 5], coeffs[i, 6], coeffs[i, 7])
        lx = rots[i, 0] * gx + rots[i, 3] * gy + rots[i, 6] * gz  # gravity in the segment's base frame
        ly = rots[i, 1] * gx + rots[i, 4] * gy + rots[i, 7] * gz
        lz = rots[i, 2] * gx + rots[i, 5] * gy + rots[i, 8] * gz
        ox, oy, oz = ends[i, 0], ends[i, 1], ends[i, 2]
        q00, q01, q02, q10, q11, q12, q20, q21, q22 = (ends[i, 3], ends[i, 4], ends[i, 5], ends[i, 6], ends[i, 7],
                                                       ends[i, 8], ends[i, 9], ends[i, 10], ends[i, 11])
        dx, dy, dz = mx - total * ox, my - total * oy, mz - total * oz
        v = _segment_partials(kx, ky, total * length, s, a, b, a_s, b_s, q00 * dx + q10 * dy + q20 * dz,
                              q01 * dx + q11 * dy + q21 * dz, q02 * dx + q12 * dy + q22 * dz)
        qx = lx * v[0] + ly * v[1] + lz * v[2]
        qy = lx * v[3] + ly * v[4] + lz * v[5]
        w = weights[i] / points
        for j in range(points):
            f, af, bf, af_s, bf_s = along[i, j, 0], along[i, j, 1], along[i, j, 2], along[i, j, 3], along[i, j, 4]
            u = _segment_partials(f * kx, f * ky, w * f * f * length, f * f * s, af, bf, af_s, bf_s, 0.0, 0.0, 0.0)
            qx += lx * u[0] + ly * u[1] + lz * u[2]
            qy += lx * u[3] + ly * u[4] + lz * u[5]
        out[2 * i], out[2 * i + 1] = qx, qy
        total += weights[i]
        mx, my, mz = mx + sums[i, 0], my + sums[i, 1], mz + sums[i, 2]
    return out


@njit(cache=True)
def _tip_and_jacobian_compiled(k: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip position (3,) and ``dp/dk`` (3, 2n) of curvature vectors ``k`` (n, 2); same maths as the numpy path."""
    n = k.shape[0]
    coeffs, rots, origins = _chain_compiled(k, lengths)
    px, py, pz = origins[n - 1, 0], origins[n - 1, 1], origins[n - 1, 2]
    tip = np.array([px, py, pz])
    jac = np.empty((3, 2 * n))
    for i in range(n):
        kx, ky, length, s, a, b, a_s, b_s = (coeffs[i, 0], coeffs[i, 1], coeffs[i, 2], coeffs[i, 3], coeffs[i, 4],
                                             coeffs[i, 5], coeffs[i, 6], coeffs[i, 7])
        dx, dy, dz = px - origins[i, 0], py - origins[i, 1], pz - origins[i, 2]
        rx = origins[i, 3] * dx + origins[i, 6] * dy + origins[i, 9] * dz
        ry = origins[i, 4] * dx + origins[i, 7] * dy + origins[i, 10] * dz
        rz = origins[i, 5] * dx + origins[i, 8] * dy + origins[i, 11] * dz
        v0x, v1x, v2x, v0y, v1y, v2y = _segment_partials(kx, ky, length, s, a, b, a_s, b_s, rx, ry, rz)
        for row in range(3):
            p0, p1, p2 = rots[i, 3 * row], rots[i, 3 * row + 1], rots[i, 3 * row + 2]
            jac[row, 2 * i] = p0 * v0x + p1 * v1x + p2 * v2x
            jac[row, 2 * i + 1] = p0 * v0y + p1 * v1y + p2 * v2y
    return tip, jac


@njit(cache=True)
def _point_jacobians_compiled(k: np.ndarray, lengths: np.ndarray, points: int) -> np.ndarray:
    """``dp/dk`` (n points, 3, 2n) of the points at fractions ``f = (j + 1/2) / points`` of each segment's arc: the
    point at ``f L_i`` on segment i is the tip of the arm cut there, its last arc ``f L_i`` long and bent by
    ``f k_i`` (the coordinates are bend angles), so its column for ``k_i`` is ``f`` times the cut tip's."""
    n = k.shape[0]
    out = np.zeros((n * points, 3, 2 * n))
    for i in range(n):
        cut = lengths[: i + 1].copy()
        head = k[: i + 1].copy()
        for j in range(points):
            f = (j + 0.5) / points
            cut[i] = f * lengths[i]
            head[i, 0], head[i, 1] = f * k[i, 0], f * k[i, 1]
            _, jac = _tip_and_jacobian_compiled(head, cut)
            out[i * points + j, :, : 2 * (i + 1)] = jac
            out[i * points + j, :, 2 * i: 2 * i + 2] *= f
    return out


@njit(cache=True)
def _frames_compiled(k: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Compiled ``frames_kappa``: the chain ``T_0^i`` as an ``(n+1, 4, 4)`` array."""
    n = k.shape[0]
    ends = _chain_compiled(k, lengths)[2]
    out = np.zeros((n + 1, 4, 4))
    for i in range(n + 1):
        out[i, 3, 3] = 1.0
    out[0, 0, 0] = out[0, 1, 1] = out[0, 2, 2] = 1.0
    for i in range(n):
        for row in range(3):
            out[i + 1, row, 0], out[i + 1, row, 1] = ends[i, 3 + 3 * row], ends[i, 4 + 3 * row]
            out[i + 1, row, 2], out[i + 1, row, 3] = ends[i, 5 + 3 * row], ends[i, row]
    return out


# ----------------------------------------------------------------------------------------------------
# Module functions on configurations and rotations
# ----------------------------------------------------------------------------------------------------


def _as_config(q: Any, name: str = "q") -> np.ndarray:
    arr = np.asarray(q, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n_segments, 2), got {arr.shape}")
    return arr


def canonical(q: Any) -> np.ndarray:
    """Canonical form of a configuration: ``theta >= 0`` and ``phi`` in ``(-pi, pi]``.

    Example: ``canonical([[-pi/2, -40 deg]])`` -> ``[[pi/2, 40 deg]]`` (Table I, posture 4, segment 3).
    """
    arr = _as_config(q).copy()
    negative = arr[:, 1] < 0.0
    arr[negative, 1] = -arr[negative, 1]
    arr[negative, 0] += math.pi
    arr[:, 0] = math.pi - np.mod(math.pi - arr[:, 0], 2.0 * math.pi)
    return arr


def to_kappa(q: Any) -> np.ndarray:
    """Curvature vectors ``(theta cos phi, theta sin phi)``, shape ``(n, 2)``.

    Example: ``to_kappa([[pi/2, 0.3]])`` -> ``[[0.0, 0.3]]`` (to rounding).
    """
    return _to_kappa_compiled(np.ascontiguousarray(_as_config(q)))


@njit(cache=True)
def _to_kappa_compiled(q: np.ndarray) -> np.ndarray:
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        out[i, 0] = q[i, 1] * math.cos(q[i, 0])
        out[i, 1] = q[i, 1] * math.sin(q[i, 0])
    return out


def from_kappa(k: Any) -> np.ndarray:
    """Canonical ``(phi, theta)`` from curvature vectors; ``phi = 0`` where ``k = 0``.

    Example: ``from_kappa([[0.0, -0.3]])`` -> ``[[-pi/2, 0.3]]``.
    """
    return _from_kappa_compiled(np.ascontiguousarray(_as_config(k, "k")))


@njit(cache=True)
def _from_kappa_compiled(k: np.ndarray) -> np.ndarray:
    out = np.empty_like(k)
    for i in range(k.shape[0]):
        out[i, 1] = math.hypot(k[i, 0], k[i, 1])
        phi = math.atan2(k[i, 1], k[i, 0])
        out[i, 0] = phi + 2.0 * math.pi if phi <= -math.pi else phi
    return out


# ----------------------------------------------------------------------------------------------------
# The arm
# ----------------------------------------------------------------------------------------------------

_DICT_KEYS = {
    "n_segments",
    "segment_lengths_m",
    "segment_length_m",
    "tendons_per_segment",
    "tendon_angles_deg",
    "tendon_radius_m",
    "proximal_routing_radius_m",
}


def _readonly(values: Any, name: str) -> np.ndarray:
    arr = np.array(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite, got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class ArmGeometry:
    """Nominal geometry of an n-segment tendon-driven PCC arm.

    ``tendon_angles_rad`` are the angles ``sigma_j`` of the tendons about the backbone (the same for every
    segment). ``proximal_routing_radius_m`` is the radius at which a distal segment's tendons cross the
    proximal segments: 0 is the paper's internal routing (no coupling); ``r_p > 0`` adds
    ``-r_p theta_k cos(sigma_j - phi_k)`` for every proximal segment ``k`` it crosses (general routing,
    Rucker and Webster 2011).

    Example: ``ArmGeometry.paper().n_tendons`` -> ``12``.
    """

    n_segments: int
    segment_lengths_m: np.ndarray
    tendons_per_segment: int
    tendon_angles_rad: np.ndarray
    tendon_radius_m: float
    proximal_routing_radius_m: float = 0.0
    _kappa_to_length: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.n_segments, int | np.integer) or self.n_segments < 1:
            raise GeometryError(f"n_segments must be a positive integer, got {self.n_segments!r}")
        lengths = _readonly(self.segment_lengths_m, "segment_lengths_m")
        if lengths.shape != (self.n_segments,):
            raise GeometryError(
                f"segment_lengths_m must have {self.n_segments} entries (n_segments), got {lengths.size}"
            )
        if np.any(lengths <= 0.0):
            raise GeometryError(f"segment_lengths_m must be positive, got {lengths.tolist()}")
        if not isinstance(self.tendons_per_segment, int | np.integer) or self.tendons_per_segment < 1:
            raise GeometryError(f"tendons_per_segment must be a positive integer, got {self.tendons_per_segment!r}")
        angles = _readonly(self.tendon_angles_rad, "tendon_angles_rad")
        if angles.shape != (self.tendons_per_segment,):
            raise GeometryError(
                f"tendon_angles_rad must have {self.tendons_per_segment} entries (tendons_per_segment), "
                f"got {angles.size}"
            )
        for name in ("tendon_radius_m", "proximal_routing_radius_m"):
            value = getattr(self, name)
            if not isinstance(value, int | float | np.floating) or not math.isfinite(value) or value < 0:
                raise GeometryError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.tendon_radius_m <= 0.0:
            raise GeometryError(f"tendon_radius_m must be > 0, got {self.tendon_radius_m!r}")
        object.__setattr__(self, "n_segments", int(self.n_segments))
        object.__setattr__(self, "tendons_per_segment", int(self.tendons_per_segment))
        object.__setattr__(self, "segment_lengths_m", lengths)
        object.__setattr__(self, "tendon_angles_rad", angles)
        object.__setattr__(self, "tendon_radius_m", float(self.tendon_radius_m))
        object.__setattr__(self, "proximal_routing_radius_m", float(self.proximal_routing_radius_m))
        # The tendon-length map is affine in k: l = rest + A k (flattened). A is built once.
        n, n_t = self.n_segments, self.tendons_per_segment
        a_mat = np.zeros((n * n_t, 2 * n))
        cos_s, sin_s = np.cos(angles), np.sin(angles)
        for i in range(n):
            rows = slice(i * n_t, (i + 1) * n_t)
            a_mat[rows, 2 * i] = -self.tendon_radius_m * cos_s
            a_mat[rows, 2 * i + 1] = -self.tendon_radius_m * sin_s
            for k in range(i):
                a_mat[rows, 2 * k] = -self.proximal_routing_radius_m * cos_s
                a_mat[rows, 2 * k + 1] = -self.proximal_routing_radius_m * sin_s
        a_mat.flags.writeable = False
        object.__setattr__(self, "_kappa_to_length", a_mat)

    # -- equality on values (numpy fields) -------------------------------------------------------------
    def _key(self) -> tuple:
        return (
            self.n_segments,
            tuple(self.segment_lengths_m.tolist()),
            self.tendons_per_segment,
            tuple(self.tendon_angles_rad.tolist()),
            self.tendon_radius_m,
            self.proximal_routing_radius_m,
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ArmGeometry) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    # -- construction ---------------------------------------------------------------------------------
    @classmethod
    def paper(cls) -> ArmGeometry:
        """The arm of Walker et al.: 3 segments of 1/3 m, 4 tendons each at (2j-1) pi/4, r_t = 25 mm.

        Example: ``ArmGeometry.paper().segment_lengths_m.sum()`` -> ``1.0``.
        """
        return cls(
            # Section II: "a manipulator 1m in length with three independently controllable segments".
            n_segments=3,
            segment_lengths_m=np.full(3, 1.0 / 3.0),
            # Section II: "Each section of the manipulator is controlled by 4 tendons".
            tendons_per_segment=4,
            # Eq. (tendon lengths): sigma_j = (2j - 1) pi / n_t, j = 1..n_t.
            tendon_angles_rad=(2.0 * np.arange(1, 5) - 1.0) * math.pi / 4.0,
            # The paper gives no r_t. Beads are "62mm wide" (Section II), so the tendons lie inside a 31 mm
            # radius; 25 mm leaves 6 mm of wall around the eyelets. An assumption, not a measurement.
            tendon_radius_m=0.025,
            # Internal routing (title of ref. [walker2024modular]): distal tendons cross proximal segments
            # near the backbone, so the paper's tendon-length equation has no coupling terms.
            proximal_routing_radius_m=0.0,
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ArmGeometry:
        """Geometry from a dict (a parsed TOML table); angles at this edge are in degrees.

        Keys: ``segment_lengths_m`` (list) or ``n_segments`` + ``segment_length_m``; ``tendons_per_segment``
        (default 4); ``tendon_angles_deg`` (default (2j-1) 180/n_t); ``tendon_radius_m``;
        ``proximal_routing_radius_m`` (default 0). Unknown keys are an error.

        Example: ``from_dict({"segment_lengths_m": [0.5, 0.5], "tendon_radius_m": 0.02}).n_segments``
        -> ``2``.
        """
        if not isinstance(d, dict):
            raise GeometryError(f"arm geometry must be a table/dict, got {type(d).__name__}")
        unknown = sorted(set(d) - _DICT_KEYS)
        if unknown:
            raise GeometryError(f"unknown arm geometry key(s) {unknown}; allowed: {sorted(_DICT_KEYS)}")
        if "segment_lengths_m" in d:
            lengths = d["segment_lengths_m"]
            if "segment_length_m" in d:
                raise GeometryError("give either 'segment_lengths_m' or 'segment_length_m', not both")
            if not isinstance(lengths, list | tuple | np.ndarray):
                raise GeometryError(f"'segment_lengths_m' must be a list, got {lengths!r}")
            n = d.get("n_segments", len(lengths))
            if n != len(lengths):
                raise GeometryError(f"'n_segments' = {n} disagrees with 'segment_lengths_m' of length {len(lengths)}")
        elif "segment_length_m" in d:
            if "n_segments" not in d:
                raise GeometryError("'segment_length_m' needs 'n_segments'")
            n = d["n_segments"]
            if not isinstance(n, int) or n < 1:
                raise GeometryError(f"'n_segments' must be a positive integer, got {n!r}")
            lengths = [d["segment_length_m"]] * n
        else:
            raise GeometryError("missing key 'segment_lengths_m' (or 'n_segments' + 'segment_length_m')")
        if "tendon_radius_m" not in d:
            raise GeometryError("missing key 'tendon_radius_m'")
        n_t = d.get("tendons_per_segment", 4)
        if not isinstance(n_t, int) or n_t < 1:
            raise GeometryError(f"'tendons_per_segment' must be a positive integer, got {n_t!r}")
        if "tendon_angles_deg" in d:
            try:
                angles = np.radians(np.asarray(d["tendon_angles_deg"], dtype=float))
            except (TypeError, ValueError) as exc:
                raise GeometryError(f"'tendon_angles_deg' must be a list of numbers: {exc}") from None
        else:
            angles = (2.0 * np.arange(1, n_t + 1) - 1.0) * math.pi / n_t
        try:
            lengths_arr = np.asarray(lengths, dtype=float)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"'segment_lengths_m' must be numbers: {exc}") from None
        return cls(
            n_segments=int(n),
            segment_lengths_m=lengths_arr,
            tendons_per_segment=n_t,
            tendon_angles_rad=angles,
            tendon_radius_m=d["tendon_radius_m"],
            proximal_routing_radius_m=d.get("proximal_routing_radius_m", 0.0),
        )

    @classmethod
    def from_toml(cls, path: str | Path, table: str | None = None) -> ArmGeometry:
        """Geometry from a TOML file: the whole file, or the table named ``table`` (e.g. ``"arm"``)."""
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        if table is not None:
            if table not in data:
                raise GeometryError(f"{path}: no table [{table}]")
            data = data[table]
        try:
            return cls.from_dict(data)
        except GeometryError as exc:
            raise GeometryError(f"{path}: {exc}") from None

    @property
    def n_tendons(self) -> int:
        """Total tendon count ``n * n_t``; tendon index ``k = i * n_t + j``."""
        return self.n_segments * self.tendons_per_segment

    @property
    def total_length_m(self) -> float:
        """Backbone length of the whole arm."""
        return float(self.segment_lengths_m.sum())

    def _check_q(self, q: Any, name: str = "q") -> np.ndarray:
        arr = _as_config(q, name)
        if arr.shape[0] != self.n_segments:
            raise ValueError(f"{name} must have shape ({self.n_segments}, 2), got {arr.shape}")
        return arr

    # -- forward kinematics -----------------------------------------------------------------------------
    def _local(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kx, ky = k[:, 0], k[:, 1]
        a, b, _, _, _ = arc_coefficients(kx * kx + ky * ky)
        rot = segment_rotations(kx, ky, a, b)
        length = self.segment_lengths_m
        trans = np.empty((self.n_segments, 3))
        trans[:, 0] = length * b * kx
        trans[:, 1] = length * b * ky
        trans[:, 2] = length * a
        return rot, trans

    def frames_kappa(self, k: Any) -> np.ndarray:
        """Frames ``T_0^i`` (i = 0..n) from curvature vectors, shape ``(n+1, 4, 4)``."""
        return _frames_compiled(np.ascontiguousarray(self._check_q(k, "k")), self.segment_lengths_m)

    def frames(self, q: Any) -> np.ndarray:
        """Frames ``T_0^i`` of the base (i = 0) and every segment tip, shape ``(n+1, 4, 4)``.

        Example (paper arm): ``frames(zeros((3, 2)))[3, :3, 3]`` -> ``[0, 0, 1]``; one segment bent by
        ``theta = pi/2`` in ``phi = 0`` puts its tip at ``L/theta (1 - cos theta, 0, sin theta)``
        ``= (0.2122, 0, 0.2122)`` for L = 1/3.
        """
        return self.frames_kappa(to_kappa(self._check_q(q)))

    def tip(self, q: Any) -> np.ndarray:
        """Tip frame ``T_0^n``, shape ``(4, 4)``. Example: ``tip(zeros((3, 2)))[:3, 3]`` -> ``[0, 0, 1]``."""
        return self.frames(q)[-1]

    def tip_kappa(self, k: Any) -> np.ndarray:
        """Tip frame ``T_0^n`` from curvature vectors ``k`` (shape ``(n, 2)``)."""
        return self.frames_kappa(k)[-1]

    def backbone(self, q: Any, samples: int = 10) -> np.ndarray:
        """Points along the backbone, ``samples`` per segment plus the base: shape ``(n*samples + 1, 3)``.

        A point a fraction ``f`` along segment i is the tip of an arc with curvature vector ``f k_i`` and
        length ``f L_i``. Example: ``backbone(zeros((3, 2)), 2)[:, 2]`` -> ``[0, 1/6, 1/3, ..., 1]``.
        """
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        k = to_kappa(self._check_q(q))
        rot, trans = self._local(k)
        rot_0, pos_0 = chain(rot, trans)
        frac = np.arange(1, samples + 1) / samples
        pts = np.empty((self.n_segments * samples + 1, 3))
        pts[0] = 0.0
        for i in range(self.n_segments):
            kx, ky = frac * k[i, 0], frac * k[i, 1]
            a, b, _, _, _ = arc_coefficients(kx * kx + ky * ky)
            seg_len = frac * self.segment_lengths_m[i]
            local = np.stack([seg_len * b * kx, seg_len * b * ky, seg_len * a], axis=1)
            pts[1 + i * samples : 1 + (i + 1) * samples] = pos_0[i] + local @ rot_0[i].T
        return pts

    def frames_along(self, q: Any, fractions: Any) -> np.ndarray:
        """Frames ``(n, F, 4, 4)`` in the base frame at each fraction ``f`` of each segment: the segment's
        base frame, then an arc of curvature vector ``f k_i`` and length ``f L_i`` (``f = 1``: its tip).

        Example (the paper's arm, straight): ``frames_along(zeros((3, 2)), [0.5])[1, 0, :3, 3]`` ->
        ``[0, 0, 0.5]``.
        """
        q = self._check_q(q)
        frac = np.asarray(fractions, dtype=float).reshape(-1)
        k = to_kappa(q)
        base = self.frames(q)
        out = np.empty((self.n_segments, frac.size, 4, 4))
        for i in range(self.n_segments):
            kx, ky = frac * k[i, 0], frac * k[i, 1]
            a, b, _, _, _ = arc_coefficients(kx * kx + ky * ky)
            length = frac * self.segment_lengths_m[i]
            local = np.stack([length * b * kx, length * b * ky, length * a], axis=1)
            out[i, :, :3, :3] = base[i, :3, :3] @ segment_rotations(kx, ky, a, b)
            out[i, :, :3, 3] = base[i, :3, 3] + local @ base[i, :3, :3].T
            out[i, :, 3, :] = (0.0, 0.0, 0.0, 1.0)
        return out

    def backbone_frames(self, q: Any, samples: int = 10) -> np.ndarray:
        """The base frame and ``samples`` frames along each segment, ``(n samples + 1, 4, 4)``; their
        positions are ``backbone(q, samples)``. Example: ``backbone_frames(zeros((3, 2)), 2).shape`` ->
        ``(7, 4, 4)``."""
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        along = self.frames_along(q, np.arange(1, samples + 1) / samples)
        return np.concatenate([np.eye(4)[None], along.reshape(-1, 4, 4)])

    def tendon_paths(self, q: Any, samples: int = 10) -> list[np.ndarray]:
        """The path of every tendon ``k = i n_t + j`` in the base frame, points ``(m, 3)``: at the proximal
        routing radius across the segments before ``i``, at ``r_t`` along segment ``i``, where it ends.

        Example (the paper's arm): ``[len(p) for p in tendon_paths(zeros((3, 2)), 10)][::4]`` -> ``[11, 22, 32]``.
        """
        frames = self.backbone_frames(q, samples)
        sigma = self.tendon_angles_rad
        direction = np.stack([np.cos(sigma), np.sin(sigma), np.zeros_like(sigma)], axis=1)
        paths = []
        for i in range(self.n_segments):
            crossed, own = frames[: i * samples + 1], frames[i * samples: (i + 1) * samples + 1]
            for j in range(self.tendons_per_segment):
                outer = own[:, :3, 3] + own[:, :3, :3] @ (self.tendon_radius_m * direction[j])
                if i:
                    inner = crossed[:, :3, 3] + crossed[:, :3, :3] @ (self.proximal_routing_radius_m * direction[j])
                    outer = np.concatenate([inner, outer])
                paths.append(outer)
        return paths

    # -- tendons ----------------------------------------------------------------------------------------
    def tendon_lengths_kappa(self, k: Any) -> np.ndarray:
        """Tendon lengths ``l_ij`` from curvature vectors, shape ``(n, n_t)`` (affine in ``k``)."""
        kk = self._check_q(k, "k")
        rest = np.cumsum(self.segment_lengths_m)
        delta = self._kappa_to_length @ kk.reshape(-1)
        return rest[:, None] + delta.reshape(self.n_segments, self.tendons_per_segment)

    def tendon_lengths(self, q: Any) -> np.ndarray:
        """Tendon lengths ``l_ij = sum_{k<=i} L_k - r_t theta_i cos(sigma_j - phi_i)`` (+ coupling), (n, n_t).

        Example (paper arm): segment 1 bent ``theta = 0.4`` toward ``phi = pi/4`` shortens tendon (1, 1)
        (sigma = pi/4) by ``r_t theta = 0.01`` m: ``tendon_lengths([[pi/4, .4], [0, 0], [0, 0]])[0, 0]``
        -> ``1/3 - 0.01``.
        """
        return self.tendon_lengths_kappa(to_kappa(self._check_q(q)))

    def tendon_jacobian_kappa(self) -> np.ndarray:
        """``dl/dk``, shape ``(n*n_t, 2n)``: constant, columns ``kx_1, ky_1, kx_2, ...`` (read-only)."""
        return self._kappa_to_length

    def tendon_jacobian(self, q: Any) -> np.ndarray:
        """``J_l = dl/dq``, shape ``(n*n_t, 2n)``, columns ``phi_1, theta_1, phi_2, theta_2, ...``.

        With ``k = theta (cos phi, sin phi)``: ``dl/dphi = A_x (-theta sin phi) + A_y theta cos phi`` and
        ``dl/dtheta = A_x cos phi + A_y sin phi``. Example (paper arm, q = 0): the entry for tendon (1, 1)
        and theta_1 is ``-r_t cos(pi/4 - 0) = -0.01768``; the phi columns are 0.
        """
        arr = self._check_q(q)
        phi, theta = arr[:, 0], arr[:, 1]
        c, s = np.cos(phi), np.sin(phi)
        a_mat = self._kappa_to_length
        ax, ay = a_mat[:, 0::2], a_mat[:, 1::2]
        out = np.empty_like(a_mat)
        out[:, 0::2] = (ay * c - ax * s) * theta
        out[:, 1::2] = ax * c + ay * s
        return out

    # -- position Jacobian ------------------------------------------------------------------------------
    def tip_position_and_jacobian_kappa(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position ``(3,)`` and ``dp/dk`` ``(3, 2n)`` from curvature vectors ``k`` ``(n, 2)``.

        ``dp/dk_i = R_0^{i-1} (dt_i/dk_i + dR_i/dk_i r_i)`` with ``r_i`` the tip seen from frame i.
        """
        return _tip_and_jacobian_compiled(np.ascontiguousarray(k, dtype=float), self.segment_lengths_m)

    def _tip_position_and_jacobian_kappa_numpy(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kx, ky = k[:, 0], k[:, 1]
        s = kx * kx + ky * ky
        a, b, a_s, b_s, _ = arc_coefficients(s)
        rot = segment_rotations(kx, ky, a, b)
        length = self.segment_lengths_m
        n = self.n_segments
        trans = np.empty((n, 3))
        trans[:, 0] = length * b * kx
        trans[:, 1] = length * b * ky
        trans[:, 2] = length * a
        rot_0, pos_0 = chain(rot, trans)
        tip = pos_0[n]
        # r_i = (R_0^i)^T (p_tip - p_i): the tip in frame i, shape (n, 3).
        rel = np.einsum("nji,nj->ni", rot_0[1:], tip - pos_0[1:])
        rx, ry, rz = rel[:, 0], rel[:, 1], rel[:, 2]
        # v_c = dt/dk_c + dR/dk_c r for c = x, y; entries written out from R and t above.
        da_x, db_x = 2.0 * a_s * kx, 2.0 * b_s * kx
        da_y, db_y = 2.0 * a_s * ky, 2.0 * b_s * ky
        v = np.empty((n, 3, 2))
        v[:, 0, 0] = (
            length * (db_x * kx + b)
            + (-db_x * kx * kx - 2.0 * b * kx) * rx
            + (-db_x * kx * ky - b * ky) * ry
            + (da_x * kx + a) * rz
        )
        v[:, 1, 0] = length * db_x * ky + (-db_x * kx * ky - b * ky) * rx - db_x * ky * ky * ry + da_x * ky * rz
        v[:, 2, 0] = length * da_x - (da_x * kx + a) * rx - da_x * ky * ry - (db_x * s + 2.0 * b * kx) * rz
        v[:, 0, 1] = length * db_y * kx - db_y * kx * kx * rx + (-db_y * kx * ky - b * kx) * ry + da_y * kx * rz
        v[:, 1, 1] = (
            length * (db_y * ky + b)
            + (-db_y * kx * ky - b * kx) * rx
            + (-db_y * ky * ky - 2.0 * b * ky) * ry
            + (da_y * ky + a) * rz
        )
        v[:, 2, 1] = length * da_y - da_y * kx * rx - (da_y * ky + a) * ry - (db_y * s + 2.0 * b * ky) * rz
        jac = np.matmul(rot_0[:-1], v)  # (n, 3, 2)
        return tip.copy(), jac.transpose(1, 0, 2).reshape(3, 2 * n)

    def weight_forces_kappa(self, k: Any, gravity: Any, weights_N: Any, points: int = 4,
                            payload_N: float = 0.0) -> np.ndarray:
        """Generalised force ``(n, 2)`` (N m per unit of curvature) of each segment's weight ``weights_N[i]``
        lumped on ``points`` points at ``(j + 1/2) / points`` of its arc, and ``payload_N`` at the tip, all
        along the unit ``gravity`` (base frame): ``-dV/dk``, ``V = -sum w g . p(k)``, by virtual work.

        Example (paper arm, straight, gravity ``(1, 0, 0)``, 1 N per segment, 4 points): a point at fraction
        ``f`` of a straight segment moves by ``f^2 L / 2`` per unit of its ``k_x``, so segment 3 feels
        ``(1/4) (L_3/2) (1 + 9 + 25 + 49) / 64 = 0.0547`` N m; segment 1 its own 0.0547 plus the 2 N beyond it,
        whose centroid is ``L`` above its tip: ``2 (L_1 / 2 + L) = 1.0``, in all ``1.0547`` N m.
        """
        kk = self._check_q(k, "k")
        g = np.asarray(gravity, dtype=float).reshape(3)
        w = np.asarray(weights_N, dtype=float).reshape(-1)
        if w.shape != (self.n_segments,):
            raise ValueError(f"weights_N must have {self.n_segments} entries, got {w.shape[0]}")
        out = _weight_forces_compiled(np.ascontiguousarray(kk), self.segment_lengths_m, float(g[0]), float(g[1]),
                                      float(g[2]), np.ascontiguousarray(w), int(points), float(payload_N))
        return out.reshape(self.n_segments, 2)

    def point_jacobians_kappa(self, k: Any, points: int = 4) -> np.ndarray:
        """``dp/dk`` ``(n points, 3, 2n)`` of the points ``weight_forces_kappa`` lumps the weights on, at
        ``(j + 1/2) / points`` of each segment's arc, segment by segment (a point moves with the curvatures up to
        its own segment only).

        Example (paper arm, straight, 1 point): segment 1's point, half way along it, moves by ``f^2 L_1 / 2``
        ``= 0.0417`` m per unit of ``k_x1``, along x (as in ``weight_forces_kappa``'s example).
        """
        kk = self._check_q(k, "k")
        if int(points) < 1:
            raise ValueError(f"points must be >= 1, got {points!r}")
        return _point_jacobians_compiled(np.ascontiguousarray(kk), self.segment_lengths_m, int(points))

    def position_jacobian(self, q: Any, coords: str = "phitheta") -> np.ndarray:
        """Analytic Jacobian of the tip position, shape ``(3, 2n)``.

        ``coords="phitheta"``: columns ``d/dphi_1, d/dtheta_1, ...`` (zero phi columns at theta = 0);
        ``coords="kappa"``: columns ``d/dkx_1, d/dky_1, ...``, full rank 2 per segment even when straight.
        Example (paper arm, q = 0, kappa): the ``kx_1`` column is ``(L_1/2 + L_2 + L_3, 0, 0)``
        ``= (0.8333, 0, 0)``.
        """
        arr = self._check_q(q)
        _, jac_k = self.tip_position_and_jacobian_kappa(to_kappa(arr))
        if coords == "kappa":
            return jac_k
        if coords != "phitheta":
            raise ValueError(f"coords must be 'phitheta' or 'kappa', got {coords!r}")
        phi, theta = arr[:, 0], arr[:, 1]
        c, s = np.cos(phi), np.sin(phi)
        jx, jy = jac_k[:, 0::2], jac_k[:, 1::2]
        out = np.empty_like(jac_k)
        out[:, 0::2] = (jy * c - jx * s) * theta
        out[:, 1::2] = jx * c + jy * s
        return out


def tip_kappa(geometry: ArmGeometry, k: Any) -> np.ndarray:
    """Tip frame ``T_0^n`` (4, 4) of ``geometry`` at curvature vectors ``k`` (n, 2)."""
    return geometry.tip_kappa(k)


def tendon_lengths_kappa(geometry: ArmGeometry, k: Any) -> np.ndarray:
    """Tendon lengths (n, n_t) of ``geometry`` at curvature vectors ``k`` (n, 2)."""
    return geometry.tendon_lengths_kappa(k)
