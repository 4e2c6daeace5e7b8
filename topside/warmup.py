"""The compiled kernels of the control cycle loaded before its first cycle.

The cycle's kinematics and statics (pcc.geometry, pcc.arcs), the IMU estimate (topside.estimation), the rod
estimate (topside.shape), the load observer's tip-force fit (topside.load), the landing detector's fit
(topside.landing), the improved law's feedback (topside.controllers) and the tension limits (topside.tension) are
compiled with numba and cached next to their modules (``__pycache__``). The first process after an install
compiles them (a few seconds); every later one loads each from the cache at its first call, 10-100 ms apiece.
Left to the first cycles after the zero, that load missed 15 control deadlines in a row (``topside bench``, end
to end over Zenoh), and the tension limits, left out at first, one more at the first cycle of control
(tests/test_warmup.py now checks that none is left). :func:`warm_up` calls each once, on a bent arm under a
tilted gravity, with objects of its own: nothing of the node's state is touched.

Example: ``warm_up(TopsideConfig())`` (about 0.3 s from the cache).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pcc.geometry import from_kappa, to_kappa
from topside.config import TopsideConfig
from topside.controllers import make_controller
from topside.estimation import Estimator
from topside.landing import BASELINE_SAMPLES, _best_fit, _record
from topside.load import LoadObserver
from topside.shape import MASS_POINTS, ArmModel, ShapeEstimator
from topside.tension import TensionSupervisor

__all__ = ["warm_up"]


def warm_up(config: TopsideConfig) -> None:
    """Call every compiled kernel of the control cycle once (see the module docstring)."""
    geometry = config.geometry
    n = geometry.n_segments
    q = np.column_stack([np.linspace(0.3, 1.2, n), np.full(n, 0.2)])  # (phi, theta): every segment bent
    k = to_kappa(q)
    from_kappa(k)
    gravity = np.array([0.3, 0.0, -1.0]) / np.hypot(0.3, 1.0)
    model = ArmModel.from_config(config)
    ShapeEstimator(geometry, model, imu_from_end_m=config.shape.imu_from_end_m).update(k, gravity)
    geometry.weight_forces_kappa(k, gravity, model.wet_weight_N, MASS_POINTS, 1.0)
    geometry.tip_position_and_jacobian_kappa(k)
    tensions = np.full(geometry.n_tendons, 5.0)
    for name in ("paper", "improved"):
        law = make_controller(name, geometry, config.control, config.model, config.limits)
        law.reset(tensions)
        l_cmd = np.zeros(geometry.n_tendons)
        for _ in range(2):  # the first cycle after a reset, then a running one
            l_cmd = law.update(q, q, l_cmd, tensions, 1.0 / config.control.rate_hz)
    TensionSupervisor(config.limits, geometry.n_tendons, alpha_m_per_N=1e-3).apply(
        l_cmd, l_cmd, tensions, expected_stretch_m=np.zeros(geometry.n_tendons))
    estimator = Estimator(geometry)
    upright = np.array([1.0, 0.0, 0.0, 0.0])
    estimator.zero(np.tile(upright, (n, 1)), base_imu_wxyz=upright)
    for error in (0.0, 0.01):  # uncalibrated, then with each IMU's heading error (topside calibrate) taken out
        estimator.heading_error = np.full((n, 2), error)
        estimator.base_heading_error = np.full(2, error)
        estimator.estimate_kappa(np.tile(upright, (n, 1)), base_imu_wxyz=upright)
    ring = np.zeros((BASELINE_SAMPLES + 1, 2 * n))
    _record(np.ascontiguousarray(q, dtype=float), k, ring[0], 0.02)
    _best_fit(ring, np.full(len(ring), 9, dtype=np.int64), 0, np.ones((1, 2 * n)), BASELINE_SAMPLES, 1, 1)
    load = dataclasses.replace(config.load, estimate=True)
    LoadObserver(geometry, config.model, load, imu_from_end_m=config.shape.imu_from_end_m).update(
        0.0, q, tensions, estimator, upright, 1.0 / config.control.rate_hz)
