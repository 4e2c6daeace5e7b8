"""Shape models against the bead twin's true tip, fed perfect IMUs: what the IMU stations and the rod prior buy.

The lockstep system (default plant, the topside's defaults) holds each task target for ``HOLD_S``; there, each
shape model in ``MODELS`` takes the twin's true configuration (the holsters' relative rotations: what perfect,
perfectly zeroed IMUs would give) under gravity along the base axis, and its tip is compared with the twin's
true tip. No IMU noise, zero or mounting error enters: what is left is each model's own kinematic error.

    python -m lab.experiments.stations        # prints the RMS error per axis and the worst miss, mm

Stations ``(h, h, 0)`` are the bead twin's (``lab.harness.twin_operator_config``: half a link for the first two
segments, 0 for the last), ``(h, h, h)`` that half link for all three, ``paper`` the paper's arm's half bead
pitch (10.4 mm, ``shape.imu_from_end_m``'s default) for all three.
"""

from __future__ import annotations

import numpy as np

from lab.experiments.postures import task_targets_m
from pcc.geometry import to_kappa

HOLD_S = 20.0


def models(config, plant) -> dict[str, dict]:
    """Name -> ShapeEstimator keyword arguments."""
    half_link = 0.5 * float(config.geometry.segment_lengths_m[0]) / plant.beads.links_per_segment
    paper = config.shape.imu_from_end_m
    return {
        "PCC arcs, IMUs at the ends": {"rod": False, "imu_from_end_m": 0.0},
        "rod prior, IMUs at the ends": {"rod": True, "imu_from_end_m": 0.0},
        "PCC arcs, stations (h, h, h)": {"rod": False, "imu_from_end_m": (half_link,) * 3},
        "rod prior, stations (h, h, h)": {"rod": True, "imu_from_end_m": (half_link,) * 3},
        "PCC arcs, stations (h, h, 0)": {"rod": False, "imu_from_end_m": (half_link, half_link, 0.0)},
        "rod prior, stations (h, h, 0)": {"rod": True, "imu_from_end_m": (half_link, half_link, 0.0)},
        "rod prior, stations paper": {"rod": True, "imu_from_end_m": paper},
    }


def measure(hold_s: float = HOLD_S) -> dict[str, dict]:
    """Per model: RMS tip error per axis (mm) and the largest miss (mm) over the task targets."""
    from lab.harness import LockstepSystem
    from sim.plant import Plant
    from topside.config import TopsideConfig
    from topside.shape import ArmModel, ShapeEstimator

    config, plant = TopsideConfig(), Plant()
    nominal = ArmModel.from_config(config)
    estimators = {name: ShapeEstimator(config.geometry, nominal, **kw) for name, kw in models(config, plant).items()}
    gravity = np.array([0.0, 0.0, -1.0])
    errors: dict[str, list[np.ndarray]] = {name: [] for name in estimators}
    with LockstepSystem(config, plant) as system:
        system.run_for(5.0)
        for target in task_targets_m(config.geometry):
            system.goto_task(target)
            system.run_for(hold_s)
            k, tip = to_kappa(system.twin.q), system.twin.tip_xyz()
            for name, estimator in estimators.items():
                estimator.update(k, gravity)
                errors[name].append(1e3 * (estimator.tip_xyz_m - tip))
    out = {}
    for name, rows in errors.items():
        e = np.array(rows)
        out[name] = {"rms_xyz_mm": np.sqrt((e**2).mean(axis=0)).round(1).tolist(),
                     "max_miss_mm": round(float(np.linalg.norm(e, axis=1).max()), 1)}
    return out


def main() -> int:
    for name, row in measure().items():
        x, y, z = row["rms_xyz_mm"]
        print(f"{name:32s} RMS x / y / z {x:5.1f} / {y:5.1f} / {z:5.1f} mm, worst miss {row['max_miss_mm']:5.1f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
