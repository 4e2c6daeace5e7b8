"""The shape estimate beyond PCC (topside/shape.py) and the sag-aware zero, on synthetic IMU data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcc.geometry import ArmGeometry
from pcc.rotations import quaternion_to_rotation, rotation_from_rpy_deg, rotation_to_quaternion
from protocol import ArmState, decode, encode
from topside.config import TopsideConfig
from topside.estimation import Estimator
from topside.shape import ArmModel, ShapeEstimator, gravity_forces, sag

TILT = math.radians(37.0)
GRAVITY = np.array([math.sin(TILT), 0.0, -math.cos(TILT)])
MOUNTS = [rotation_from_rpy_deg(7.0, -5.0, 80.0), rotation_from_rpy_deg(-8.0, 6.0, 101.0),
          rotation_from_rpy_deg(9.0, 7.0, 73.0)]


def _fine_rod(geometry: ArmGeometry, arcs_m, k: np.ndarray, delta: np.ndarray, straight_m: float = 0.0,
              pieces: int = 200):
    """Frames of every piece end of a fine PCC chain standing for a rod whose segment ``i`` bends along an arc
    of length ``arcs_m[i]`` with the curvature vector ``k_i + (f - 1/2) Delta_i`` (fraction ``f`` of it), and
    runs straight for ``straight_m`` after the last."""
    ks = [(k[i] + ((j + 0.5) / pieces - 0.5) * delta[i]) / pieces for i in range(geometry.n_segments)
          for j in range(pieces)]
    lengths = list(np.repeat(np.asarray(arcs_m, dtype=float) / pieces, pieces))
    if straight_m > 0.0:
        lengths.append(straight_m)
        ks.append((0.0, 0.0))
    fine = ArmGeometry(len(lengths), np.array(lengths), geometry.tendons_per_segment, geometry.tendon_angles_rad,
                       geometry.tendon_radius_m)
    return fine.frames_kappa(np.array(ks))


def _readings(base_world: np.ndarray, tip_rotations) -> np.ndarray:
    return np.array([rotation_to_quaternion(base_world @ r @ m) for r, m in zip(tip_rotations, MOUNTS, strict=True)])


def test_rod_estimate_recovers_a_sagging_non_pcc_arm_from_imu_data():
    config = TopsideConfig()
    geometry = config.geometry
    model = ArmModel.from_config(config)
    rod = ShapeEstimator(geometry, model)
    k = np.radians([[25.0, 5.0], [-10.0, 20.0], [15.0, -5.0]])
    delta = rod.gradients(k, GRAVITY, geometry.frames_kappa(k))
    assert np.max(np.abs(delta)) > math.radians(8.0)  # a clearly non-PCC shape
    frames = _fine_rod(geometry, geometry.segment_lengths_m, k, delta)
    truth_tip = frames[-1, :3, 3]
    tips = [frames[200 * (i + 1), :3, :3] for i in range(3)]
    base_world = rotation_from_rpy_deg(0.0, 0.0, 30.0)
    est = Estimator(geometry, base_quat_wxyz=rotation_to_quaternion(base_world))
    est.zero(_readings(base_world, [np.eye(3)] * 3))
    k_est = est.estimate_kappa(_readings(base_world, tips))
    rod.update(k_est, GRAVITY)
    pcc_error = np.linalg.norm(geometry.tip_kappa(k_est)[:3, 3] - truth_tip)
    rod_error = np.linalg.norm(rod.tip_xyz_m - truth_tip)
    assert pcc_error > 0.008
    assert rod_error < 0.25 * pcc_error and rod_error < 0.003
    sigma = np.sqrt(np.linalg.eigvalsh(rod.tip_cov_m2))
    assert np.all(sigma > 0.0) and sigma.max() < 0.02
    assert rod.backbone_xyz_m.shape == (7, 3)
    np.testing.assert_allclose(rod.backbone_xyz_m[-1], rod.tip_xyz_m)
    # Every backbone point, each segment's middle as well as its end, is the rod's (the middles once took the
    # x of the shift of the segments below them for all three axes: 10 and 21 mm off here).
    truth = frames[::100, :3, 3]
    assert np.max(np.linalg.norm(rod.backbone_xyz_m - truth, axis=1)) < 0.003


@pytest.mark.parametrize("rod_prior", [True, False])
def test_imus_short_of_the_segment_ends_shift_each_segments_bend_and_add_the_tip_bead(rod_prior):
    # Each tip IMU sits on a bead 25 mm short of its segment's end: segment i bends between IMU i-1 and IMU i,
    # and the arm beyond the last IMU is its bead, straight. The IMUs' relative rotations are each segment's
    # bend; the arcs they bend along are shifted back from the nominal ones.
    config = TopsideConfig()
    geometry = config.geometry
    model = ArmModel.from_config(config)
    length, offset = float(geometry.segment_lengths_m[0]), 0.025
    arcs = np.array([length - offset, length, length])
    k = np.radians([[0.0, -40.0], [-25.0, -20.0], [10.0, -8.0]])
    prior = ShapeEstimator(ArmGeometry(3, arcs, geometry.tendons_per_segment, geometry.tendon_angles_rad,
                                       geometry.tendon_radius_m), model, rod=rod_prior)
    delta = prior.gradients(k, GRAVITY, prior.geometry.frames_kappa(k))
    pieces = 200
    frames = _fine_rod(geometry, arcs, k, delta, offset, pieces)
    truth_tip = frames[-1, :3, 3]
    base_world = rotation_from_rpy_deg(0.0, 0.0, 30.0)
    est = Estimator(geometry, base_quat_wxyz=rotation_to_quaternion(base_world))
    est.zero(_readings(base_world, [np.eye(3)] * 3))
    k_imu = est.estimate_kappa(_readings(base_world, [frames[pieces * (i + 1), :3, :3] for i in range(3)]))
    # the relative rotations are the segments' own bends (to second order in Delta where it turns the bend)
    np.testing.assert_allclose(k_imu, k, atol=math.radians(0.3) if rod_prior else 1e-9)
    at_ends = ShapeEstimator(geometry, model, rod=rod_prior)
    at_stations = ShapeEstimator(geometry, model, rod=rod_prior, imu_from_end_m=offset)
    assert at_stations.shaped and at_ends.shaped == rod_prior
    at_ends.update(k_imu, GRAVITY)
    at_stations.update(k_imu, GRAVITY)
    miss_ends = np.linalg.norm(at_ends.tip_xyz_m - truth_tip)
    miss_stations = np.linalg.norm(at_stations.tip_xyz_m - truth_tip)
    assert miss_ends > 0.015  # 20 mm: the arcs where the IMUs do not bend them
    # Exact for arcs; the rod prior's first-order shape leaves 2.2 mm, as with the IMUs at the ends.
    assert miss_stations < (0.003 if rod_prior else 1e-9)
    np.testing.assert_allclose(at_stations.backbone_xyz_m[-1], at_stations.tip_xyz_m)
    # task-space IK aims the PCC arcs off by this correction
    np.testing.assert_allclose(at_stations.correction_m(k_imu, GRAVITY),
                               at_stations.tip_xyz_m - geometry.tip_kappa(k_imu)[:3, 3], atol=1e-12)
    with pytest.raises(ValueError, match="imu_from_end_m"):
        ShapeEstimator(geometry, model, imu_from_end_m=0.2)


def test_pcc_shape_model_and_vertical_gravity_on_a_straight_arm_leave_the_pcc_tip():
    config = TopsideConfig()
    k = np.radians([[20.0, 0.0], [0.0, 10.0], [-5.0, 5.0]])
    flat = ShapeEstimator(config.geometry, ArmModel.from_config(config), rod=False)
    flat.update(k, GRAVITY)
    np.testing.assert_allclose(flat.tip_xyz_m, config.geometry.tip_kappa(k)[:3, 3], atol=1e-12)
    rod = ShapeEstimator(config.geometry, ArmModel.from_config(config))
    rod.update(np.zeros((3, 2)), np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(rod.tip_xyz_m, [0.0, 0.0, 1.0], atol=1e-12)


def test_sag_aware_zero_under_tilted_gravity_has_a_small_residual_where_a_straight_zero_does_not():
    config = TopsideConfig()
    geometry = config.geometry
    model = ArmModel((0.63, 0.42, 0.315), (0.525,) * 3, 2400.0, 0.0, (0.0, 0.0, 0.0))
    tensions = np.zeros(12)
    sagged = sag(geometry, model, GRAVITY, tensions)
    a = geometry.tendon_jacobian_kappa()
    tau = model.tendon_stiffness_N_per_m * np.clip(a @ sagged.k.reshape(-1), 0.0, None)  # stretched by the sag
    residual = (np.array(model.bending_stiffness_Nm_per_rad)[:, None] * sagged.k
                - gravity_forces(geometry, sagged.k, GRAVITY, model.wet_weight_N) + (a.T @ tau).reshape(3, 2))
    assert np.max(np.abs(residual)) < 1e-5  # statics hold at the predicted sag (N m)
    assert math.degrees(np.linalg.norm(sagged.k[0])) > 3.0
    base_world = rotation_from_rpy_deg(0.0, 37.0, 0.0)  # gravity in the base frame is then GRAVITY
    base_q = rotation_to_quaternion(base_world)
    frames_at_zero = geometry.frames_kappa(sagged.k)
    zero_readings = _readings(base_world, [frames_at_zero[i + 1, :3, :3] for i in range(3)])
    aware, naive = Estimator(geometry, base_quat_wxyz=base_q), Estimator(geometry, base_quat_wxyz=base_q)
    g = aware.gravity_in_base()
    np.testing.assert_allclose(g, quaternion_to_rotation(base_q).T @ [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(g, GRAVITY, atol=1e-12)
    aware.zero(zero_readings, k_at_zero=sag(geometry, model, g, tensions).k)
    naive.zero(zero_readings)
    k_new = np.radians([[-30.0, 10.0], [20.0, 20.0], [0.0, -25.0]])
    frames = geometry.frames_kappa(k_new)
    readings = _readings(base_world, [frames[i + 1, :3, :3] for i in range(3)])
    aware_deg = np.degrees(np.abs(aware.estimate_kappa(readings) - k_new)).max()
    naive_deg = np.degrees(np.abs(naive.estimate_kappa(readings) - k_new)).max()
    assert aware_deg < 0.01
    assert naive_deg > 5.0
    assert np.max(np.abs(aware.twist_rad(readings))) < 1e-9


def test_arm_state_carries_the_shape_estimate_and_old_states_still_decode():
    state = ArmState(mode="ACTIVE", tip_est_xyz_m=[0.1, 0.0, 0.9], tip_cov_m2=[1e-6] * 9,
                     backbone_xyz_m=[0.0] * 21)
    back = decode(encode(state), ArmState)
    assert back.tip_est_xyz_m == [0.1, 0.0, 0.9] and len(back.backbone_xyz_m) == 21
    assert decode(encode(ArmState(mode="INIT")), ArmState).tip_est_xyz_m == []


@pytest.mark.parametrize("shape_model", ["rod", "pcc"])
def test_config_takes_the_shape_model(shape_model):
    config = TopsideConfig().replace(shape={"model": shape_model}).validate()
    assert config.shape.model == shape_model
