"""The twin's plain-float hot paths agree with the numpy reference formulations."""

import math

import numpy as np
import pytest
from conftest import pcc_plant

from pcc.rotations import rotation_from_rpy_deg, rotation_to_quaternion
from sim.mechanics import generalised_forces_scalar, tip_rotations_scalar
from sim.sensors import QUATERNION_LSB, rotation_from_vector
from sim.twin import Twin


def test_scalar_generalised_forces_match_the_numpy_path():
    rng = np.random.default_rng(11)
    for segments in (1, 3, 6):
        twin = Twin(pcc_plant({"geometry": {"segments": segments,
                                                  "segment_length_m": [1.0 / segments] * segments}}))
        mech = twin.mechanics
        for scale in (0.0, 1e-3, 0.5, 1.5):
            k = rng.normal(0.0, scale, (segments, 2))
            frac = np.concatenate([mech._pt_frac, rng.uniform(0.0, 1.0, (segments, 2))], axis=1)
            force = np.concatenate([mech._pt_force, rng.normal(0.0, 1.0, (segments, 2, 3))], axis=1)
            reference = mech.generalised_forces(k, frac, force)
            points = [[(frac[i, p], *force[i, p]) for p in range(frac.shape[1])] for i in range(segments)]
            got = generalised_forces_scalar(k.ravel().tolist(), mech.lengths_m.tolist(), points)
            assert np.allclose(np.reshape(got, (segments, 2)), reference, rtol=1e-12, atol=1e-14)


def _reference_quaternions(imu, tip_rotations, time_s, noise):
    drift = rotation_from_rpy_deg(0.0, 0.0, math.degrees(imu.drift_rad_s * time_s))
    rot = (drift @ imu.base_to_world) @ tip_rotations @ imu.mount
    # each sensor's heading error A sin(heading + phase), about world z, heading that of its x axis
    heading = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    n = rot.shape[0]
    error = np.array(imu.distortion_rad[:n]) * np.sin(heading + np.array(imu.distortion_phase_rad[:n]))
    rot = np.array([rotation_from_rpy_deg(0.0, 0.0, math.degrees(e)) for e in error]) @ rot
    rot = rotation_from_vector(noise) @ rot
    quat = rotation_to_quaternion(rot)
    return np.round(quat / QUATERNION_LSB) * QUATERNION_LSB


@pytest.mark.parametrize("amplitude_deg, phase_deg", [(3.0, 40.0), ([3.0, 1.0, 4.5], [40.0, -20.0, 100.0, 7.0])])
def test_scalar_imu_quaternions_match_the_numpy_formulation(amplitude_deg, phase_deg):
    # One distortion for every IMU, or each its own (the tip IMUs', the second list also the base IMU's).
    twin = Twin(pcc_plant({"seed": 5, "imu": {"noise_deg": 2.0, "heading_drift_deg_per_min": 30.0,
                                                    "heading_distortion_deg": amplitude_deg,
                                                    "heading_distortion_phase_deg": phase_deg}}))
    twin.mechanics.k[:] = [[0.3, -0.2], [0.0, 0.9], [-1.2, 0.4]]
    tips = twin.frames()[1:, :3, :3]
    mismatched = 0
    for step in range(200):
        time_s = 0.37 * step
        state = twin.rng.bit_generator.state
        got = twin.imu.quaternions(tips, time_s)
        twin.rng.bit_generator.state = state
        noise = twin.rng.normal(0.0, twin.imu.noise_rad / math.sqrt(3.0), size=(3, 3))
        expected = _reference_quaternions(twin.imu, tips, time_s, noise)
        # Equal to the last bit of the register, but for rounding ties that float order can flip.
        assert np.all(np.abs(got - expected) <= QUATERNION_LSB + 1e-15)
        mismatched += int(np.count_nonzero(got != expected))
    assert mismatched <= 3


def test_scalar_tip_rotations_match_the_geometry_frames():
    twin = Twin(pcc_plant())
    twin.mechanics.k[:] = [[0.3, -0.2], [0.0, 0.9], [-1.2, 1e-5]]
    rows = tip_rotations_scalar(twin.mechanics.k.ravel().tolist(), twin.mechanics.lengths_m.tolist())
    assert np.allclose(np.reshape(rows, (3, 3, 3)), twin.frames()[1:, :3, :3], atol=1e-14)


def test_weights_along_one_direction_match_explicit_point_forces():
    rng = np.random.default_rng(12)
    lengths = [0.3, 0.4, 0.25]
    direction = (0.6, 0.0, -0.8)
    for _ in range(5):
        k = rng.normal(0.0, 0.7, 6).tolist()
        weights = [[(f, w) for f, w in zip(rng.uniform(0, 1, 3), rng.uniform(0, 2, 3), strict=True)] for _ in lengths]
        explicit = [[(f, w * direction[0], w * direction[1], w * direction[2]) for f, w in row] for row in weights]
        got = generalised_forces_scalar(k, lengths, [[] for _ in lengths], weights, direction)
        assert np.allclose(got, generalised_forces_scalar(k, lengths, explicit), rtol=1e-12, atol=1e-14)
