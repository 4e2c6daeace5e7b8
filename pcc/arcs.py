"""The arc coefficients of a constant-curvature segment, exact at the straight arm.

A segment bent by the curvature vector ``k = (kx, ky)``, ``theta = |k|``, ``s = theta^2``, has the rotation
``R = I + a [w]x + b [w]x^2`` with ``w = (-ky, kx, 0)`` and its tip at ``L (b kx, b ky, a)``, where

    a(s) = sin(theta) / theta,        b(s) = (1 - cos(theta)) / theta^2,        c(s) = (1 - a) / s,

and the Jacobians need ``da/ds`` and ``db/ds``. All five are entire functions of ``s``; below
``SERIES_BELOW_S`` they are evaluated from their Taylor series, so nothing divides by theta. The
vector path (numpy arrays, one entry per segment) and the scalar path (one plain float, compiled with numba
for the compiled kinematics of :mod:`pcc.geometry`) are the same formulas, side by side, and are tested equal.

Example (the straight arm): ``arc_coefficients_scalar(0.0)`` -> ``(1.0, 0.5, -1/6, -1/24, 1/6)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["SERIES_BELOW_S", "arc_coefficients", "arc_coefficients_scalar"]

SERIES_BELOW_S = 1e-4
"""Below this ``s = theta^2`` the series are used. Their first omitted term is of order s^5 / 10^7 < 1e-27,
and the closed forms lose at most ~eps / s ~ 1e-12 just above it."""


@njit(cache=True)
def _series(z):
    """``(a, b, da/ds, db/ds, c)`` from their Taylor series in ``z = s`` (floats or arrays)."""
    a = 1.0 + z * (-1.0 / 6 + z * (1.0 / 120 + z * (-1.0 / 5040 + z / 362880)))
    b = 0.5 + z * (-1.0 / 24 + z * (1.0 / 720 + z * (-1.0 / 40320 + z / 3628800)))
    a_s = -1.0 / 6 + z * (1.0 / 60 + z * (-1.0 / 1680 + z / 90720))
    b_s = -1.0 / 24 + z * (1.0 / 360 + z * (-1.0 / 13440 + z / 907200))
    c = 1.0 / 6 + z * (-1.0 / 120 + z * (1.0 / 5040 - z / 362880))
    return a, b, a_s, b_s, c


@njit(cache=True)
def arc_coefficients_scalar(s: float) -> tuple[float, float, float, float, float]:
    """``(a, b, da/ds, db/ds, c)`` of one segment with ``s = theta^2`` (plain floats).

    Example: ``arc_coefficients_scalar((math.pi / 2) ** 2)`` -> ``a = 2/pi = 0.6366``, ``b = 4/pi^2 = 0.4053``.
    """
    if s < SERIES_BELOW_S:
        return _series(s)
    t = math.sqrt(s)
    a = math.sin(t) / t
    half = math.sin(0.5 * t)
    b = 2.0 * half * half / s  # (1 - cos t)/t^2 without cancellation
    return a, b, (1.0 - b * s - a) / (2.0 * s), (a - 2.0 * b) / (2.0 * s), (1.0 - a) / s


def arc_coefficients(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(a, b, da/ds, db/ds, c)`` for an array of ``s = theta^2`` (arrays of the same shape).

    Example: ``arc_coefficients(np.array([0.0, math.pi ** 2]))[0]`` -> ``[1.0, 0.0]`` (sin(pi)/pi, to rounding).
    """
    small = s < SERIES_BELOW_S
    ss = np.where(small, 1.0, s)
    t = np.sqrt(ss)
    a = np.sin(t) / t
    half = np.sin(0.5 * t)
    b = 2.0 * half * half / ss
    a_s = (1.0 - b * ss - a) / (2.0 * ss)
    b_s = (a - 2.0 * b) / (2.0 * ss)
    c = (1.0 - a) / ss
    if small.any():
        series = _series.py_func(s)  # numpy arrays: the plain Python function
        a, b, a_s, b_s, c = (np.where(small, lo, hi) for lo, hi in zip(series, (a, b, a_s, b_s, c), strict=True))
    return a, b, a_s, b_s, c
