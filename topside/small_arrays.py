"""numpy's row norm and clip for the control cycle's small arrays (a few to a dozen floats), without the
dispatch overhead of ``np.linalg.norm`` and ``np.clip``, which on such arrays costs more than the arithmetic;
and numpy's ``minimum``, ``maximum`` and ``clip`` of single floats for the compiled kernels (numba), NaN passing
through as in numpy. The same bits as those functions, so a law that uses them commands exactly what it did
with them."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["at_least", "clip", "clip_float", "finite", "maximum", "minimum", "row_norms"]


def row_norms(x: np.ndarray) -> np.ndarray:
    """Row norms of an (n, 2) array: ``np.linalg.norm(x, axis=1)``, the same bits.
    Example: ``row_norms(np.array([[3.0, 4.0]]))`` -> ``[5.0]``."""
    return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1])


def clip(x: np.ndarray, lo: float, hi: float, out: np.ndarray | None = None) -> np.ndarray:
    """``np.clip(x, lo, hi, out=out)`` on floats, the same bits (NaN passes through).
    Example: ``clip(np.array([-2.0, 0.5, 3.0]), -1.0, 1.0)`` -> ``[-1.0, 0.5, 1.0]``."""
    return np.minimum(np.maximum(x, lo, out=out), hi, out=out)


def finite(values: np.ndarray) -> np.ndarray:
    """``values`` with NaN as 0 and an infinity as the largest float (``np.nan_to_num``), quick when all are finite
    (what a message that carries finite numbers only is sent).
    Example: ``finite(np.array([1.0, np.nan]))`` -> ``[1.0, 0.0]``."""
    return values if np.isfinite(values).all() else np.nan_to_num(values)


@njit(cache=True)
def minimum(a: float, b: float) -> float:
    """``np.minimum`` (and ``min`` along an axis) of two floats: NaN if either is. Example: ``minimum(1.0, 2.0)``
    -> ``1.0``."""
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


@njit(cache=True)
def maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats: NaN if either is. Example: ``maximum(1.0, 2.0)`` -> ``2.0``."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True)
def at_least(x: float, lo: float) -> float:
    """``np.maximum(x, lo)`` of one float against a bound that is never NaN (``x`` NaN passes through)."""
    return lo if x < lo else x


@njit(cache=True)
def clip_float(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float (NaN passes through). Example: ``clip_float(3.0, -1.0, 1.0)`` -> ``1.0``."""
    return lo if x < lo else (hi if x > hi else x)
