"""Benchmark of the kinematics core: ``python -m lab.bench.kinematics [--quick]``.

Prints median and p99 (microseconds) of frames, tendon Jacobian, estimation of one quaternion per
segment, estimation + tendon Jacobian, IK from cold (straight arm) and warm starts, and
``scipy.optimize.least_squares`` on the same targets (same analytic Jacobian, bounds |k| <= theta_max per
component, success counted only within the true limits), with success rates.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares

from pcc.geometry import ArmGeometry, to_kappa
from pcc.ik import solve_ik
from pcc.rotations import rotation_to_quaternion
from topside.config import TopsideConfig
from topside.estimation import Estimator
from topside.shape import ArmModel, ShapeEstimator

THETA_MAX_RAD = math.pi / 2
TOL_M = 1e-4
WARM_NOISE_RAD = 0.05


def _timed(fun: Callable[[], object], repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        fun()
        out[i] = time.perf_counter() - start
    return out * 1e6


def _stats(samples_us: np.ndarray) -> tuple[float, float]:
    return float(np.median(samples_us)), float(np.percentile(samples_us, 99))


def _random_configs(rng: np.random.Generator, count: int, n: int) -> np.ndarray:
    phi = rng.uniform(-math.pi, math.pi, (count, n))
    theta = rng.uniform(0.0, THETA_MAX_RAD, (count, n))
    return np.stack([phi, theta], axis=2)


def _scipy_ik(geom: ArmGeometry, target: np.ndarray, q0: np.ndarray) -> tuple[bool, float]:
    n = geom.n_segments

    def residual(x: np.ndarray) -> np.ndarray:
        tip, _ = geom.tip_position_and_jacobian_kappa(x.reshape(n, 2))
        return tip - target

    def jacobian(x: np.ndarray) -> np.ndarray:
        return geom.tip_position_and_jacobian_kappa(x.reshape(n, 2))[1]

    sol = least_squares(
        residual,
        to_kappa(q0).reshape(-1),
        jac=jacobian,
        bounds=(-THETA_MAX_RAD, THETA_MAX_RAD),
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
    )
    k = sol.x.reshape(n, 2)
    residual_m = float(np.linalg.norm(residual(sol.x)))
    within = bool(np.all(np.hypot(k[:, 0], k[:, 1]) <= THETA_MAX_RAD + 1e-9))
    return residual_m <= TOL_M and within, residual_m


def run(quick: bool = False) -> dict[str, float]:
    """Run every benchmark; return the figures (microseconds, success rates in [0, 1])."""
    rng = np.random.default_rng(2024)
    geom = ArmGeometry.paper()
    n = geom.n_segments
    repeats = 300 if quick else 3000
    n_targets = 100 if quick else 1000
    n_scipy = 30 if quick else 200

    q = _random_configs(rng, 1, n)[0]
    quats = rotation_to_quaternion(geom.frames(q)[1:, :3, :3])
    est = Estimator(geom)
    est.zero(np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))

    def est_and_jac() -> None:
        geom.tendon_jacobian(est.estimate(quats))

    # The rod (beyond-PCC) estimate: the PCC estimate, then the statics prior's backbone, tip and covariance.
    config = TopsideConfig()
    shape = ShapeEstimator(geom, ArmModel.from_config(config), imu_from_end_m=config.shape.imu_from_end_m)
    gravity = np.array([math.sin(math.radians(37.0)), 0.0, -math.cos(math.radians(37.0))])

    def est_and_shape() -> None:
        shape.update(est.estimate_kappa(quats), gravity)

    figures: dict[str, float] = {}
    for name, fun in [
        ("frames", lambda: geom.frames(q)),
        ("tendon_jacobian", lambda: geom.tendon_jacobian(q)),
        ("estimation", lambda: est.estimate(quats)),
        ("estimation_jacobian", est_and_jac),
        ("shape_estimation", est_and_shape),
    ]:
        p50, p99 = _stats(_timed(fun, repeats))
        figures[f"{name}_us_p50"], figures[f"{name}_us_p99"] = p50, p99

    configs = _random_configs(rng, n_targets, n)
    targets = np.array([geom.tip(c)[:3, 3] for c in configs])
    warm_starts = configs + rng.normal(0.0, WARM_NOISE_RAD, configs.shape)
    straight = np.zeros((n, 2))
    for label, starts in [("cold", [straight] * n_targets), ("warm", warm_starts)]:
        times = np.empty(n_targets)
        ok = 0
        for i in range(n_targets):
            start = time.perf_counter()
            res = solve_ik(geom, targets[i], starts[i], theta_max=THETA_MAX_RAD, tol_m=TOL_M)
            times[i] = (time.perf_counter() - start) * 1e6
            ok += res.success
        figures[f"ik_{label}_us_p50"], figures[f"ik_{label}_us_p99"] = _stats(times)
        figures[f"ik_{label}_success_rate"] = ok / n_targets
    figures["ik_success_rate"] = min(figures["ik_cold_success_rate"], figures["ik_warm_success_rate"])

    times = np.empty(n_scipy)
    ok = 0
    for i in range(n_scipy):
        start = time.perf_counter()
        success, _ = _scipy_ik(geom, targets[i], straight)
        times[i] = (time.perf_counter() - start) * 1e6
        ok += success
    figures["scipy_ik_us_p50"], figures["scipy_ik_us_p99"] = _stats(times)
    figures["scipy_success_rate"] = ok / n_scipy
    figures["scipy_targets"] = float(n_scipy)
    figures["ik_targets"] = float(n_targets)
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and targets")
    args = parser.parse_args(argv)
    fig = run(quick=args.quick)
    print(f"{'benchmark':<34}{'p50 us':>10}{'p99 us':>10}  success")
    rows = [
        ("frames (3 segments)", "frames", None),
        ("tendon Jacobian", "tendon_jacobian", None),
        ("estimation of 3 quaternions", "estimation", None),
        ("estimation + tendon Jacobian", "estimation_jacobian", None),
        ("rod shape estimate (PCC + statics)", "shape_estimation", None),
        (f"IK cold start ({int(fig['ik_targets'])} targets)", "ik_cold", "ik_cold_success_rate"),
        (f"IK warm start ({int(fig['ik_targets'])} targets)", "ik_warm", "ik_warm_success_rate"),
        (f"scipy least_squares ({int(fig['scipy_targets'])}, cold)", "scipy_ik", "scipy_success_rate"),
    ]
    for label, key, rate in rows:
        extra = f"  {100 * fig[rate]:.1f} %" if rate else ""
        print(f"{label:<34}{fig[key + '_us_p50']:>10.1f}{fig[key + '_us_p99']:>10.1f}{extra}")
    print(f"IK cold speed-up over scipy (median): {fig['scipy_ik_us_p50'] / fig['ik_cold_us_p50']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
