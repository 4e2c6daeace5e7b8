"""The compass swing's fit (topside/compass.py) on the twin's own IMU model turned a full circle."""

from __future__ import annotations

import math

import numpy as np
from conftest import pcc_plant

from pcc.geometry import ArmGeometry
from sim.twin import Twin
from topside.compass import fit_swings, heading_spread_deg

TRUE_DEG = (3.0, 40.0)
"""The plant's distortion: amplitude and phase, every IMU (the pitched bead plant's)."""


def _swing(twin: Twin, k: np.ndarray, t0: float) -> list:
    """Readings (tips, base) at 50 Hz while the vehicle turns 360 deg at 12 deg/s, the arm held at ``k``."""
    rows = ArmGeometry.paper().frames_kappa(k)[1:, :3, :3].reshape(-1, 9).tolist()
    twin.imu.yaw_vehicle(2.0 * math.pi, math.radians(12.0), t0)
    out = []
    for t in np.arange(t0, t0 + 30.0, 0.02):
        q = twin.imu.quaternions_from_rows(rows, float(t), with_base=True)
        out.append((q[:-1], q[-1]))
    return out


def test_two_swings_find_every_imus_heading_error_and_the_base_ones_too():
    plant = pcc_plant({"seed": 4, "mechanics": {"gravity_dir_base": [0.6018, 0.0, -0.7986]},
                       "imu": {"noise_deg": 0.6, "heading_drift_deg_per_min": 0.0, "base_imu": True,
                               "heading_distortion_deg": TRUE_DEG[0],
                               "heading_distortion_phase_deg": TRUE_DEG[1]}})
    twin = Twin(plant)
    straight = _swing(twin, np.zeros((3, 2)), 0.0)
    bent = _swing(twin, np.radians([[28.0, 28.0], [25.0, 25.0], [28.0, 28.0]]), 40.0)
    assert heading_spread_deg(straight) > 350.0
    tips, base, report = fit_swings([straight, bent])
    a, b = TRUE_DEG[0] * math.cos(math.radians(TRUE_DEG[1])), TRUE_DEG[0] * math.sin(math.radians(TRUE_DEG[1]))
    np.testing.assert_allclose(np.degrees(tips), [[a, b]] * 3, atol=0.3)
    np.testing.assert_allclose(np.degrees(base), [a, b], atol=0.3)
    assert report["scatter_after_deg"] < 0.5 * report["scatter_before_deg"]
    # With no distortion there is nothing to find.
    clean = Twin(pcc_plant({"seed": 4, "imu": {"noise_deg": 0.6, "heading_drift_deg_per_min": 0.0,
                                                 "base_imu": True, "heading_distortion_deg": 0.0}}))
    tips0, base0, _ = fit_swings([_swing(clean, np.zeros((3, 2)), 0.0),
                                  _swing(clean, np.radians([[28.0, 28.0], [25.0, 25.0], [28.0, 28.0]]), 40.0)])
    assert np.degrees(np.abs(np.concatenate([tips0.reshape(-1), base0]))).max() < 0.2
