"""Benchmark: lockstep simulated seconds per wall second at a 100 Hz control rate (``python -m lab.bench.twin``),
for the PCC twin and the MuJoCo bead-chain twin (``model = "beads"``, its plant defaults) in the same run.

Each step the arm is driven like a controller would (a new goal every step, a sinusoidal bend of every
segment) and every sensor is read as the twin node reads it (``imu_readings``: the tip IMUs and the base IMU,
then ``load_cell_voltages``), so motion, friction and sensors are all exercised. The machine's yardstick
(``lab.yardstick``) is measured before and after: the bead twin's target, 50x real time for 3 segments, holds
when the yardstick takes at most 40 ms, and on a slower day scaled by it (``scaled_to_yardstick``).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from lab.yardstick import slowdown, yardstick_s
from sim.plant import Plant
from sim.twin import Twin

RATE_HZ = 100.0
SEGMENTS = (3, 6, 12)


def _plant(segments: int, model: str = "pcc") -> Plant:
    return Plant.from_dict({"model": model,
                            "geometry": {"segments": segments, "segment_length_m": [1.0 / segments] * segments}})


def realtime_factor(segments: int, sim_seconds: float, model: str = "pcc") -> float:
    """Simulated seconds per wall second for ``segments`` segments of the ``model`` twin over ``sim_seconds``
    of lockstep."""
    twin = Twin(_plant(segments, model))
    n_t = twin.geometry.tendons_per_segment
    angles = np.tile(twin.geometry.tendon_angles_rad, segments)
    radius = twin.geometry.tendon_radius_m
    dt = 1.0 / RATE_HZ
    steps = int(sim_seconds * RATE_HZ)
    start = time.perf_counter()
    for i in range(steps):
        t = i * dt
        bend = 0.5 * math.sin(2.0 * math.pi * 0.1 * t)
        twin.set_tendon_payout_m(-radius * bend * np.cos(angles - 0.3 * (np.arange(segments * n_t) // n_t)))
        twin.step(dt)
        twin.imu_readings()
        twin.load_cell_voltages()
    return sim_seconds / (time.perf_counter() - start)


def scaled_to_yardstick(factor: float, yardstick_ms: float) -> float:
    """A real-time factor measured at ``yardstick_ms`` as it would be at the targets' 40 ms yardstick or faster:
    ``factor * slowdown(yardstick_ms)`` (lab.yardstick). Example: 30x at a 80 ms yardstick -> 60x."""
    return factor * slowdown(yardstick_ms)


def run(quick: bool = False, sim_seconds: float | None = None) -> dict:
    """``sim_seconds`` per twin (default 30, ``quick`` 5). Return ``{"realtime_factor": {"3": x, "6": y,
    "12": z}, "realtime_factor_beads": {...}, "realtime_factor_beads_scaled": {...}, "yardstick_ms": ms,
    "rate_hz": 100, "sim_seconds": s}``."""
    if sim_seconds is None:
        sim_seconds = 5.0 if quick else 30.0
    for model in ("pcc", "beads"):  # warm-up: numba's kernels load from their cache at first use (about 0.3 s)
        realtime_factor(3, 0.2, model)
    before_ms = yardstick_s() * 1e3
    factors = {str(n): round(realtime_factor(n, sim_seconds), 1) for n in SEGMENTS}
    beads = {str(n): round(realtime_factor(n, sim_seconds, "beads"), 1) for n in SEGMENTS}
    after_ms = yardstick_s() * 1e3
    yardstick_ms = min(before_ms, after_ms)
    return {"realtime_factor": factors, "realtime_factor_beads": beads,
            "realtime_factor_beads_scaled": {n: round(scaled_to_yardstick(v, yardstick_ms), 1)
                                             for n, v in beads.items()},
            "yardstick_ms": round(yardstick_ms, 1), "yardstick_ms_before": round(before_ms, 1),
            "yardstick_ms_after": round(after_ms, 1), "rate_hz": RATE_HZ, "sim_seconds": sim_seconds}


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    result = run(quick=parser.parse_args().quick)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
