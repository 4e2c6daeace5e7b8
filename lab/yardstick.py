"""The machine's speed, measured beside every figure: these machines are shared, and their speed varies
by about 3x from day to day, so a wall time or a latency means little without it.

The yardstick is the best of 3 bare Python loops of ``YARDSTICK_STEPS`` (10^6) additions.
Example: ``yardstick_s()`` -> about 0.04 on a quiet 2-core Xeon VM, 0.16 on a busy day.
"""

from __future__ import annotations

import math
import time

YARDSTICK_STEPS = 1_000_000
YARDSTICK_TARGET_MS = 40.0
"""The yardstick at which the speed targets hold; on a slower machine they scale with it (``slowdown``)."""


def yardstick_s() -> float:
    """Seconds for a bare Python loop of ``YARDSTICK_STEPS`` additions, best of 3."""
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        total = 0
        for i in range(YARDSTICK_STEPS):
            total += i
        best = min(best, time.perf_counter() - t0)
    return best


def slowdown(yardstick_ms: float) -> float:
    """How much slower than the targets' machine a yardstick says this one is: ``max(1, yardstick_ms / 40)``.
    Example: ``slowdown(80.0)`` -> 2.0; ``slowdown(30.0)`` -> 1.0."""
    return max(1.0, yardstick_ms / YARDSTICK_TARGET_MS)
