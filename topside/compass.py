"""The compass swing: each IMU's heading error from a turn of the vehicle with the arm held still.

A BNO055 fuses its magnetometer into the heading, and what is left of a hard-iron distortion reads as a
one-cycle heading error ``e(h) = a sin h + b cos h`` of the sensor's own heading ``h`` (Caruso, IEEE PLANS 2000).
On a bent arm it cannot be told apart from the zero by the arm's postures alone: their headings span a few tens
of degrees, and the error's constant part goes into the mountings (docs/EXPERIMENTS.md). When the vehicle turns a
full circle about the vertical with the arm held, the arm's shape, and so every IMU's orientation against the
base IMU, stays the same, while every heading goes round: whatever the relative orientations do is the
compass. The fit finds the ``(a, b)`` of the base IMU and of each tip IMU that hold each relative orientation
still over the turn (Gauss-Newton, the readings' scatter about their mean as the residual).

One swing fixes each tip's error only against the base's (a common error, turned by each tip's heading offset
from the base, looks the same); a second swing at a posture whose tip headings sit elsewhere against the base
separates them. Weak priors (``PRIOR_RAD``) keep what the swings leave open near zero.

Example: ``fit_swings([swing_straight, swing_bent])`` with each swing a list of ``(tips (n, 4), base (4,))``
readings -> ``(tips_ab (n, 2), base_ab (2,), report)``; a twin whose IMUs read 3 deg at phase 40 deg gives
``a = 3 cos 40``, ``b = 3 sin 40`` deg for each (tests/test_compass.py).
"""

from __future__ import annotations

import math

import numpy as np

from topside.least_squares import levenberg_marquardt

PRIOR_RAD = math.radians(3.0)
"""Prior scale of each ``a`` and ``b``: what a BNO055 leaves of a hard-iron distortion."""
NOISE_RAD = math.radians(0.5)
"""Scale of a relative orientation's scatter over the turn (the IMUs' noise)."""
SAMPLES_PER_SWING = 200
"""Readings of a swing used in the fit (evenly spaced over it)."""
ITERATIONS = 10


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def _conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _headings(q: np.ndarray) -> np.ndarray:
    """The heading (rad) of each sensor's x axis, quaternions ``q`` (..., 4) (``estimation.heading_of``)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def corrected(q: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """Quaternions ``q`` (..., 4) with the heading error ``ab`` (..., 2) taken out (``heading_corrected``)."""
    h = _headings(q)
    e = ab[..., 0] * np.sin(h) + ab[..., 1] * np.cos(h)
    turn = np.stack([np.cos(-0.5 * e), np.zeros_like(e), np.zeros_like(e), np.sin(-0.5 * e)], axis=-1)
    return _qmul(turn, q)


def _swing_arrays(swing) -> tuple[np.ndarray, np.ndarray]:
    tips = np.array([np.asarray(t, dtype=float) for t, _ in swing])
    base = np.array([np.asarray(b, dtype=float) for _, b in swing])
    pick = np.unique(np.linspace(0, len(swing) - 1, min(SAMPLES_PER_SWING, len(swing))).round().astype(int))
    return tips[pick], base[pick]


def _scatter(tips: np.ndarray, base: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Each tip's orientation against the base over the swing, less its mean: rotation vectors (T, n, 3)."""
    n = tips.shape[1]
    rel = _qmul(_conj(corrected(base, theta[:2]))[:, None, :], corrected(tips, theta[2:].reshape(n, 2)[None]))
    rel *= np.where(rel[..., :1] < 0.0, -1.0, 1.0)
    mean = rel.sum(axis=0)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    d = _qmul(rel, _conj(mean)[None])
    d *= np.where(d[..., :1] < 0.0, -1.0, 1.0)
    return 2.0 * d[..., 1:]


def heading_spread_deg(swing) -> float:
    """How far the base IMU's heading went round over a swing (deg, unwrapped)."""
    _, base = _swing_arrays(swing)
    h = np.unwrap(_headings(base))
    return float(np.degrees(h.max() - h.min()))


def fit_swings(swings: list) -> tuple[np.ndarray, np.ndarray, dict]:
    """The heading errors ``(a, b)`` (rad) of the tip IMUs (n, 2) and the base IMU (2,) that hold the relative
    orientations of every swing still (see the module docstring), and a report: the scatter RMS before and
    after (deg), the swings used."""
    data = [_swing_arrays(s) for s in swings]
    n = data[0][0].shape[1]

    def residuals(theta: np.ndarray) -> np.ndarray:
        parts = [_scatter(tips, base, theta).reshape(-1) / NOISE_RAD for tips, base in data]
        return np.concatenate([*parts, theta / PRIOR_RAD])

    def scatter_deg(theta: np.ndarray) -> float:
        return float(np.degrees(np.sqrt(np.mean(np.concatenate(
            [_scatter(tips, base, theta).reshape(-1) for tips, base in data]) ** 2))))

    theta = np.zeros(2 + 2 * n)
    before = scatter_deg(theta)
    theta, _ = levenberg_marquardt(residuals, theta, ITERATIONS, step=1e-6)
    report = {"swings": len(data), "scatter_before_deg": round(before, 3),
              "scatter_after_deg": round(scatter_deg(theta), 3),
              "base_heading_error_deg": np.degrees(theta[:2]).round(3).tolist(),
              "heading_error_deg": np.degrees(theta[2:].reshape(n, 2)).round(3).tolist()}
    return theta[2:].reshape(n, 2), theta[:2], report


__all__ = ["corrected", "fit_swings", "heading_spread_deg"]
