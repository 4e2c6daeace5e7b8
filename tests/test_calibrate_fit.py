"""``topside calibrate``'s fit (topside/calibrate.py) on synthetic postures of a known, perturbed arm."""

from __future__ import annotations

import math

import numpy as np

from pcc.geometry import ArmGeometry, to_kappa
from pcc.rotations import rotation_from_rpy_deg, rotation_to_quaternion
from topside import calibrate as cal
from topside.calibrate import POSTURES, Sample, _geometry_with, fit
from topside.config import TopsideConfig
from topside.estimation import Estimator
from topside.shape import ArmModel, gravity_forces, sag

TILT = math.radians(37.0)
MOUNTS = [rotation_from_rpy_deg(7.0, -5.0, 80.0), rotation_from_rpy_deg(-8.0, 6.0, 101.0),
          rotation_from_rpy_deg(9.0, 7.0, 73.0)]
BASE_WORLD = rotation_from_rpy_deg(0.0, -37.0, 40.0)


HEADING_ERROR_DEG = ((3.0, 40.0), (2.0, -100.0), (3.0, 170.0))
"""Each IMU's one-cycle compass error: amplitude and phase (deg)."""


def _readings(geometry: ArmGeometry, k: np.ndarray) -> np.ndarray:
    frames = geometry.frames_kappa(k)
    out = []
    for i in range(3):
        rot = BASE_WORLD @ frames[i + 1, :3, :3] @ MOUNTS[i]
        amplitude, phase = np.radians(HEADING_ERROR_DEG[i])
        error = amplitude * math.sin(math.atan2(rot[1, 0], rot[0, 0]) + phase)
        out.append(rotation_to_quaternion(rotation_from_rpy_deg(0.0, 0.0, math.degrees(error)) @ rot))
    return np.array(out)


def test_calibration_recovers_stiffness_routing_tendon_stiffness_heading_errors_and_the_zero():
    rng = np.random.default_rng(7)
    config = TopsideConfig()
    nominal = ArmModel.from_config(config)
    true = ArmModel((0.63, 0.42, 0.315), (0.525,) * 3, 2400.0, 0.0075, (0.0, 0.0, 0.0))
    geometry = _geometry_with(config.geometry, true.proximal_routing_radius_m)
    gravity = BASE_WORLD.T @ [0.0, 0.0, -1.0]
    k_zero = sag(geometry, true, gravity, np.zeros(12)).k  # the arm sagged, friction-free, when zeroed
    a = geometry.tendon_jacobian_kappa()
    samples = []
    for posture in POSTURES[1:7]:
        k = to_kappa(np.radians(np.asarray(posture, dtype=float)))
        moment = (np.repeat(true.bending_stiffness_Nm_per_rad, 2) * k.reshape(-1)
                  - gravity_forces(geometry, k, gravity, true.wet_weight_N).reshape(-1))
        tau = np.linalg.pinv(-a.T) @ moment  # K k - Q_g = -A^T tau, then the pretension (null space) on top
        tau = (tau.reshape(3, 4) - tau.reshape(3, 4).min(axis=1, keepdims=True) + 5.0).reshape(-1)
        l_cmd = a @ (k - k_zero).reshape(-1) - tau / true.tendon_stiffness_N_per_m
        tau_read = tau + rng.normal(0.0, 0.05, tau.shape)
        samples.append(Sample(_readings(geometry, k), None, tau_read, l_cmd))
    estimator = Estimator(config.geometry, base_quat_wxyz=rotation_to_quaternion(BASE_WORLD))
    estimator.zero(_readings(geometry, k_zero))  # zeroed as if straight: wrong by the sag
    fitted, zeroed, report = fit(config.geometry, estimator, samples, nominal, gravity, np.zeros(12))
    np.testing.assert_allclose(fitted.bending_stiffness_Nm_per_rad, true.bending_stiffness_Nm_per_rad, rtol=0.05)
    assert abs(fitted.wet_weight_N[0] - 0.525) < 0.05
    assert abs(fitted.proximal_routing_radius_m - 0.0075) < 1e-3
    assert abs(fitted.tendon_stiffness_N_per_m - 2400.0) < 100.0
    assert np.degrees(np.abs(zeroed.k_zero - k_zero)).max() < 0.2
    assert report["statics_rms_after_Nm"] < report["statics_rms_before_Nm"]
    for (a_rad, b_rad), (amplitude, _) in zip(zeroed.heading_error, HEADING_ERROR_DEG, strict=True):
        assert abs(math.degrees(math.hypot(a_rad, b_rad)) - amplitude) < 1.0
    k_check = to_kappa(np.radians([[60.0, 30.0], [-120.0, 20.0], [10.0, 35.0]]))
    assert np.degrees(np.abs(zeroed.estimate_kappa(_readings(geometry, k_check)) - k_check)).max() < 0.2


CHAIN_TWIST = -0.09
"""A bead chain's own twist per segment, ``c kx ky`` (rad): alternating hinges do not commute."""


def _twisting_readings(k: np.ndarray) -> np.ndarray:
    """What the IMUs read (with their compass errors) on an arm whose segments twist by ``CHAIN_TWIST kx ky``
    about their tips' axes."""
    from scipy.spatial.transform import Rotation

    rot = np.eye(3)
    out = []
    for i, (kx, ky) in enumerate(k):
        bend = Rotation.from_rotvec([-ky, kx, 0.0]).as_matrix()
        rot = rot @ bend @ rotation_from_rpy_deg(0.0, 0.0, math.degrees(CHAIN_TWIST * kx * ky))
        reading = BASE_WORLD @ rot @ MOUNTS[i]
        amplitude, phase = np.radians(HEADING_ERROR_DEG[i])
        error = amplitude * math.sin(math.atan2(reading[1, 0], reading[0, 0]) + phase)
        out.append(rotation_to_quaternion(rotation_from_rpy_deg(0.0, 0.0, math.degrees(error)) @ reading))
    return np.array(out)


def test_on_an_arm_that_twists_by_itself_the_zero_stays_in_the_plane_gravity_sags_it_in(monkeypatch):
    # The twist left after the first fit is mostly the chain's own and the compass errors', which the fit holds
    # near zero on such an arm; weighted at its own size it pulled the zero across the sag's plane (3 deg here,
    # 3.5 on the pitched bead twin). Gravity bends a slack arm in that plane only.
    import topside.calibrate as calibrate

    config = TopsideConfig()
    nominal = ArmModel.from_config(config)
    true = ArmModel((0.63, 0.42, 0.315), (0.525,) * 3, 2400.0, 0.0, (0.0, 0.0, 0.0))
    geometry = config.geometry
    gravity = BASE_WORLD.T @ [0.0, 0.0, -1.0]
    k_zero = sag(geometry, true, gravity, np.zeros(12)).k
    a = geometry.tendon_jacobian_kappa()
    rng = np.random.default_rng(3)
    samples = []
    for posture in POSTURES[1:]:
        k = to_kappa(np.radians(np.asarray(posture, dtype=float)))
        moment = (np.repeat(true.bending_stiffness_Nm_per_rad, 2) * k.reshape(-1)
                  - gravity_forces(geometry, k, gravity, true.wet_weight_N).reshape(-1))
        tau = np.linalg.pinv(-a.T) @ moment
        tau = (tau.reshape(3, 4) - tau.reshape(3, 4).min(axis=1, keepdims=True) + 5.0).reshape(-1)
        friction = rng.normal(0.0, 1.5, tau.shape)  # the beads' friction: what the statics cannot tell apart
        samples.append(Sample(_twisting_readings(k), None, tau + friction,
                              a @ (k - k_zero).reshape(-1) - tau / 2400.0))

    def fitted_zero() -> np.ndarray:
        estimator = Estimator(geometry, base_quat_wxyz=rotation_to_quaternion(BASE_WORLD))
        estimator.zero(_twisting_readings(k_zero))
        _, zeroed, report = fit(geometry, estimator, samples, nominal, gravity, np.zeros(12))
        assert report["arm_twists"]
        return zeroed.k_zero

    across = np.array([-gravity[1], gravity[0]]) / math.hypot(gravity[0], gravity[1])
    now = fitted_zero()
    assert np.degrees(np.abs(now @ across)).max() < 0.5
    monkeypatch.setattr(calibrate, "ZERO_ACROSS_RAD", calibrate.K_ZERO_PRIOR_RAD)
    monkeypatch.setattr(calibrate, "ARM_TWIST_SCALE", 1.0)
    before = fitted_zero()  # what the fit did before
    assert np.degrees(np.abs(before @ across)).max() > 2.0


def test_the_cocontraction_step_measures_the_tendon_stiffness_with_the_bend_that_moved_taken_out():
    geometry = TopsideConfig().geometry
    a = geometry.tendon_jacobian_kappa()
    k_t = 4200.0
    before = Sample(np.zeros((3, 4)), None, np.full(12, 1.5), np.zeros(12))
    # The drives reel in 1.2 mm, and segment 2 bends by 0.05 deg on the way (the step was not quite symmetric).
    k_after = np.zeros((3, 2))
    k_after[1, 0] = math.radians(0.05)
    d_l = np.full(12, -1.2e-3)
    after = Sample(np.zeros((3, 4)), None, 1.5 + k_t * (a @ k_after.reshape(-1) - d_l), d_l)
    assert math.isclose(cal.cocontraction_stiffness(geometry, np.zeros((3, 2)), k_after, before, after), k_t,
                        rel_tol=1e-9)
    # No step to speak of (the drives barely moved) and slack tendons measure nothing.
    still = Sample(np.zeros((3, 4)), None, np.full(12, 1.6), np.full(12, -1e-5))
    assert cal.cocontraction_stiffness(geometry, np.zeros((3, 2)), np.zeros((3, 2)), before, still) is None
    slack = Sample(np.zeros((3, 4)), None, np.full(12, 0.2), np.zeros(12))
    assert cal.cocontraction_stiffness(geometry, np.zeros((3, 2)), np.zeros((3, 2)), slack, after) is None
    # Each tendon's own: the same 4200 N/m for all, and a frayed one that measures a third of it is named.
    each = cal.cocontraction_each(geometry, np.zeros((3, 2)), k_after, before, after)
    np.testing.assert_allclose(each, k_t, rtol=1e-9)
    assert cal.odd_tendons(each) == []
    each[7] = k_t / 3.0
    assert cal.odd_tendons(each) == [7]
    each[:6] = np.nan  # slack or unmoved tendons are neither counted nor named
    assert cal.odd_tendons(each) == [7]


def test_topside_calibrate_on_the_bead_twin_finds_its_tendon_stiffness_and_compass():
    """The whole routine, lockstep, on a bead twin whose tendon paths are 2400 N/m (the topside's nominal model
    says 3000; the default plant's are 6000)."""
    from lab.experiments.runner_lockstep import LockstepDriver
    from sim.plant import Plant

    plant = Plant.from_dict({"mechanics": {"tendon_stiffness_N_per_m": 2400.0}})
    with LockstepDriver("improved", plant, calibrate=True) as driver:
        report = driver.calibration
        node = driver.system.topside
        assert "failed" not in report, report
        assert report["tendon_stiffness_from"] == "co-contraction step"
        k_t = report["after"]["tendon_stiffness_N_per_m"]
        assert abs(k_t - 2400.0) < 0.05 * 2400.0, k_t
        assert report["odd_tendons"] == [], report["tendon_stiffness_each_N_per_m"]
        # The compass swings (the harness turns the twin's vehicle when asked): every IMU reads the plant's
        # 3 deg sin(heading), a = 3 deg, b = 0, the base IMU too; the law holds the arm again afterwards.
        assert report["compass"]["swings"] == 2
        np.testing.assert_allclose(report["heading_error_deg"], [[3.0, 0.0]] * 3, atol=0.3)
        np.testing.assert_allclose(report["base_heading_error_deg"], [3.0, 0.0], atol=0.3)
        np.testing.assert_allclose(node.estimator.base_heading_error, np.radians(report["base_heading_error_deg"]),
                                   atol=1e-5)
        assert not node.commands.model.motors_held
        # In force at once, and the arm's pretension is back where the operator had it.
        assert node.config.model.tendon_stiffness_N_per_m == k_t
        np.testing.assert_array_equal(node.controller.extra_pretension_N, np.zeros(3))


def test_with_the_compass_swing_off_calibration_fits_the_headings_from_the_postures_and_says_so(monkeypatch):
    from conftest import pcc_plant

    from lab.experiments.runner_lockstep import LockstepDriver
    from topside.config import TopsideConfig
    from topside.events import Reporter

    said = []
    publish = Reporter.event
    monkeypatch.setattr(Reporter, "event", lambda self, level, code, text, **kw: (
        said.append((code, text)), publish(self, level, code, text, **kw))[-1])
    config = TopsideConfig().replace(safety={"compass_swing": False})
    with LockstepDriver("improved", pcc_plant(), config, calibrate=True) as driver:
        report = driver.calibration
        assert "failed" not in report, report
        assert report["compass"] is None
    skipped = [text for code, text in said if code == "calibrate_swing_skipped"]
    assert len(skipped) == 2 and all(t.startswith("safety.compass_swing is off") for t in skipped)
    assert not any(code == "calibrate_swing" for code, _ in said)


def test_a_zero_taken_with_the_vehicle_level_holds_when_it_pitches():
    """`--zero-level` (lab/experiments/vehicle.py): a soft bead arm on a vehicle pitched 37 deg, its compass
    undistorted. Zeroed there, uncalibrated, the sag-aware zero takes the nominal model's sag, and the
    estimate is degrees off; zeroed with the vehicle level (gravity along the arm, which stands straight) and
    then pitched, the estimate holds to the IMU noise."""
    from lab.experiments.runner_lockstep import LockstepDriver
    from sim.plant import Plant

    plant = Plant.from_dict({
        "model": "beads",
        "mechanics": {"gravity_dir_base": [0.6018150232, 0.0, -0.7986355100], "segment_wet_weight_N": [0.525] * 3,
                      "bending_stiffness_Nm_per_rad": [0.63, 0.42, 0.315]},
        "beads": {"backbone_youngs_modulus_Pa": 52.5e9, "hinge_stiffness_Nm_per_rad": 2.8, "bead_mass_kg": 0.01097},
        "imu": {"heading_distortion_deg": 0.0}})

    def estimate_error_deg(zero_level: bool) -> tuple[np.ndarray, np.ndarray]:
        with LockstepDriver("improved", plant, zero_level=zero_level) as driver:
            system, node = driver.system, driver.system.topside
            errors = []
            for _ in range(50):  # 1 s: the IMU noise averaged
                system.run_for(0.02)
                errors.append(to_kappa(node.q) - to_kappa(np.asarray(system.twin.q)))
            gravity_at_zero = np.asarray(node.zeroing.report["gravity_base"])
            np.testing.assert_allclose(system.twin.gravity_dir_base, plant.mechanics.gravity_dir_base, atol=1e-9)
            return np.degrees(np.linalg.norm(np.mean(errors, axis=0), axis=1)), gravity_at_zero

    level, gravity_level = estimate_error_deg(True)
    pitched, gravity_pitched = estimate_error_deg(False)
    np.testing.assert_allclose(gravity_level, (0.0, 0.0, -1.0), atol=0.01)  # zeroed level
    assert gravity_pitched[0] > 0.5  # zeroed pitched
    assert np.all(level < 0.6), level
    assert pitched.max() > max(1.0, 2.0 * level.max()), (pitched, level)  # (1.21 / 0.76 / 0.49 deg here)
