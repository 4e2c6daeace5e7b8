"""Damped Gauss-Newton (Levenberg-Marquardt) on a residual function, with a forward-difference Jacobian: the
small fits of ``topside calibrate`` (tens of parameters, a few thousand residuals)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def levenberg_marquardt(residuals: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, iterations: int,
                        step: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """``x`` minimising ``|residuals(x)|^2`` from ``x0`` in ``iterations`` damped steps (a step that does not
    lower the cost is refused and the damping raised tenfold), and the residuals there. Example: residuals
    ``x - 3`` from 0 -> ``x`` about 3."""
    x = np.asarray(x0, dtype=float).copy()
    r = residuals(x)
    lam = 1e-3
    for _ in range(iterations):
        jac = np.empty((r.size, x.size))
        for j in range(x.size):
            dx = np.zeros_like(x)
            dx[j] = step
            jac[:, j] = (residuals(x + dx) - r) / step
        h = jac.T @ jac
        delta = -np.linalg.solve(h + lam * np.diag(np.diag(h) + 1e-9), jac.T @ r)
        r_new = residuals(x + delta)
        if r_new @ r_new < r @ r:
            x, r, lam = x + delta, r_new, lam * 0.3
        else:
            lam *= 10.0
    return x, r


__all__ = ["levenberg_marquardt"]
