"""numpy's row norm and clip for the control cycle's small arrays (a few to a dozen floats), without the
dispatch overhead of ``np.linalg.norm`` and ``np.clip``, which on such arrays costs more than the arithmetic.
The same bits as those functions, so a law that uses them commands exactly what it did with them."""

from __future__ import annotations

import numpy as np

__all__ = ["clip", "row_norms"]


def row_norms(x: np.ndarray) -> np.ndarray:
    """Row norms of an (n, 2) array: ``np.linalg.norm(x, axis=1)``, the same bits.
    Example: ``row_norms(np.array([[3.0, 4.0]]))`` -> ``[5.0]``."""
    return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1])


def clip(x: np.ndarray, lo: float, hi: float, out: np.ndarray | None = None) -> np.ndarray:
    """``np.clip(x, lo, hi, out=out)`` on floats, the same bits (NaN passes through).
    Example: ``clip(np.array([-2.0, 0.5, 3.0]), -1.0, 1.0)`` -> ``[-1.0, 0.5, 1.0]``."""
    return np.minimum(np.maximum(x, lo, out=out), hi, out=out)
