"""Estimation: quaternion round trips with random mounting rotations, drift, and rejected inputs."""

import math

import numpy as np
import pytest

from pcc.geometry import ArmGeometry, canonical, from_kappa, to_kappa
from pcc.rotations import quaternion_conjugate, quaternion_multiply, rotation_to_quaternion
from topside.estimation import EstimationError, Estimator

PAPER = ArmGeometry.paper()


def _random_unit_quats(rng, n):
    quats = rng.normal(size=(n, 4))
    return quats / np.linalg.norm(quats, axis=1, keepdims=True)


def _random_q(rng, n, theta_max=math.pi / 2):
    return np.stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(0, theta_max, n)], axis=1)


def _measured(geom, q, mounting, base=(1.0, 0.0, 0.0, 0.0), drift_rad=None):
    """What each IMU reports: R_meas_k = Rz(drift_k) R_wb R_0k(q) M_k, as quaternions (sign randomised)."""
    frames = geom.frames(q)
    orient = rotation_to_quaternion(frames[1:, :3, :3])
    quats = quaternion_multiply(quaternion_multiply(np.asarray(base)[None, :], orient), mounting)
    if drift_rad is not None:
        drift = np.stack([np.cos(drift_rad / 2), 0 * drift_rad, 0 * drift_rad, np.sin(drift_rad / 2)], axis=1)
        quats = quaternion_multiply(drift, quats)
    signs = np.where(np.arange(len(quats)) % 2 == 0, 1.0, -1.0)  # q and -q are the same rotation
    return quats * signs[:, None]


@pytest.mark.parametrize("n_segments", [3, 24])
def test_round_trip_with_random_mountings(n_segments):
    geom = (
        PAPER
        if n_segments == 3
        else ArmGeometry.from_dict({"n_segments": n_segments, "segment_length_m": 0.05, "tendon_radius_m": 0.02})
    )
    rng = np.random.default_rng(10 + n_segments)
    for trial in range(60):
        mounting = _random_unit_quats(rng, n_segments)
        base = _random_unit_quats(rng, 1)[0] if trial % 2 else np.array([1.0, 0, 0, 0])
        est = Estimator(geom, base_quat_wxyz=base)
        est.zero(_measured(geom, np.zeros((n_segments, 2)), mounting, base))
        q = _random_q(rng, n_segments)
        if trial % 3 == 1:
            q[rng.integers(n_segments), 1] = rng.uniform(0, 1e-8)  # nearly straight segment
        if trial % 3 == 2:
            q[rng.integers(n_segments), 0] = math.pi - rng.uniform(0, 1e-9)  # phi near +pi
        quats = _measured(geom, q, mounting, base)
        np.testing.assert_allclose(est.estimate_kappa(quats), to_kappa(q), atol=1e-9, rtol=0)
        got = est.estimate(quats)
        big = q[:, 1] > 1e-6
        wrapped = np.angle(np.exp(1j * (got[big, 0] - q[big, 0])))
        np.testing.assert_allclose(wrapped, 0.0, atol=1e-9)
        np.testing.assert_allclose(got[:, 1], q[:, 1], atol=1e-9)
        assert np.all(got[:, 1] >= 0) and np.all(got[:, 0] > -math.pi) and np.all(got[:, 0] <= math.pi)


def test_zero_then_same_quats_give_straight_arm_and_signed_table_posture():
    rng = np.random.default_rng(11)
    mounting = _random_unit_quats(rng, 3)
    est = Estimator(PAPER)
    assert not est.zeroed
    straight = _measured(PAPER, np.zeros((3, 2)), mounting)
    est.zero(straight)
    assert est.zeroed
    np.testing.assert_allclose(est.estimate_kappa(straight), 0.0, atol=1e-15)
    # Table I posture 4 with signed theta: the estimate is its canonical form
    q = np.radians([[-90, 40], [-90, 10], [-90, -40]])
    np.testing.assert_allclose(est.estimate(_measured(PAPER, q, mounting)), canonical(q), atol=1e-12)


def test_docstring_example_without_zeroing():
    est = Estimator(PAPER)
    np.testing.assert_allclose(est.estimate([[1, 0, 0, 0]] * 3), np.zeros((3, 2)), atol=0)
    turned = [math.cos(0.2), 0, math.sin(0.2), 0]
    np.testing.assert_allclose(est.estimate([turned] * 3), [[0, 0.4], [0, 0], [0, 0]], atol=1e-15)


def test_common_heading_drift_cancels_with_base_imu_not_with_fixed_base():
    rng = np.random.default_rng(12)
    mounting = _random_unit_quats(rng, 3)
    base_mount = _random_unit_quats(rng, 1)
    q = _random_q(rng, 3, theta_max=1.0)
    fixed = Estimator(PAPER)
    fixed.zero(_measured(PAPER, np.zeros((3, 2)), mounting))
    with_base = Estimator(PAPER)
    with_base.zero(_measured(PAPER, np.zeros((3, 2)), mounting), base_imu_wxyz=base_mount[0])
    drift = np.full(3, 0.3)
    quats = _measured(PAPER, q, mounting, drift_rad=drift)
    base_imu = quaternion_multiply([math.cos(0.15), 0, 0, math.sin(0.15)], base_mount)[0]
    np.testing.assert_allclose(with_base.estimate_kappa(quats, base_imu_wxyz=base_imu), to_kappa(q), atol=1e-12)
    k_fixed = fixed.estimate_kappa(quats)
    # segments 2 and 3 are measured IMU against IMU: the common drift cancels; segment 1 sees it
    np.testing.assert_allclose(k_fixed[1:], to_kappa(q)[1:], atol=1e-12)
    assert np.linalg.norm(k_fixed[0] - to_kappa(q)[0]) > 1e-3
    with pytest.raises(EstimationError, match="base_imu_wxyz is required"):
        with_base.estimate(quats)


@pytest.mark.parametrize(
    ("bad", "pattern"),
    [
        ([float("nan"), 0, 0, 1], "IMU 1 .*not finite"),
        ([0, 0, 0, 0], "IMU 1 .*all-zero"),
        ([0.9, 0, 0, 0], "IMU 1 .*norm 0.9000"),
        ([1, 0, float("inf"), 0], "IMU 1 .*not finite"),
    ],
)
def test_invalid_quaternions_are_rejected_with_sensor_and_reason(bad, pattern):
    est = Estimator(PAPER)
    quats = np.array([[1.0, 0, 0, 0], bad, [1.0, 0, 0, 0]])
    with pytest.raises(EstimationError, match=pattern):
        est.estimate(quats)
    with pytest.raises(EstimationError, match=pattern):
        est.zero(quats)
    assert issubclass(EstimationError, ValueError)


def test_quantised_quaternions_within_tolerance_are_accepted():
    rng = np.random.default_rng(13)
    q = _random_q(rng, 3, theta_max=1.0)
    quats = _measured(PAPER, q, np.tile([1.0, 0, 0, 0], (3, 1)))
    quantised = np.round(quats * 2**14) / 2**14  # the BNO055 register resolution
    got = Estimator(PAPER).estimate_kappa(quantised)
    np.testing.assert_allclose(got, to_kappa(q), atol=5e-4)
    with pytest.raises(EstimationError, match="shape"):
        Estimator(PAPER).estimate(quats[:2])
    tight = Estimator(PAPER, norm_tolerance=0.01)
    with pytest.raises(EstimationError, match="IMU 2"):
        tight.estimate(np.vstack([quats[:2], 0.98 * quats[2:]]))


def _yaw(angle_rad):
    return np.array([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def _distorted(q, ab):
    """The reading whose heading correction (error ``a sin h + b cos h``) is ``q``: ``heading_corrected``
    inverted by fixed point."""
    from topside.estimation import heading_corrected

    q = np.asarray(q, dtype=float)
    out = q
    for _ in range(30):
        w, x, y, z = out
        h = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
        out = quaternion_multiply(_yaw(ab[0] * math.sin(h) + ab[1] * math.cos(h)), q)
    np.testing.assert_allclose(heading_corrected(tuple(out), *ab), q, atol=1e-12)
    return out


def _heading_scene(rng, tip_offset_rad, k_zero=None, yaw_errors_rad=(0.0, 0.0, 0.0)):
    """A tilted base with a base IMU; the tip IMUs mounted at 90 deg yaw (as drawn) with small roll/pitch
    errors, reading heading ``tip_offset_rad`` away from the base IMU. Returns (estimator inputs, readings)."""
    tilt = np.array([math.cos(0.2), math.sin(0.2) * 0.6, math.sin(0.2) * 0.8, 0.0])
    base_world = quaternion_multiply(_yaw(0.5), tilt)  # the base frame in the base IMU's world
    base_mount = _random_unit_quats(rng, 1)[0]
    errors = np.array([[1.0, *(0.02 * rng.normal(size=2)), 0.0] for _ in range(3)])  # roll and pitch only
    errors /= np.linalg.norm(errors, axis=1, keepdims=True)
    mounting = quaternion_multiply(np.stack([_yaw(math.pi / 2 + e) for e in yaw_errors_rad]), errors)
    offset = np.stack([_yaw(tip_offset_rad)] * 3)

    def tips(q):
        return quaternion_multiply(offset, _measured(PAPER, q, mounting, base=base_world))

    base_imu = quaternion_multiply(base_world, base_mount)
    zero_q = np.zeros((3, 2)) if k_zero is None else from_kappa(k_zero)
    return base_world, base_imu, tips(zero_q), tips


@pytest.mark.parametrize("k_zero", [None, np.radians([[0.0, 4.0], [1.0, 2.5], [0.5, 1.0]])])
def test_zero_takes_the_tip_imus_heading_offset_as_heading_not_mounting(k_zero):
    """A heading offset of the tip IMUs against the base IMU, put into the mountings, turns with a bent tip
    and reads as a phi error; taken against the drawing's mounting yaw, it is exact, sag or not."""
    rng = np.random.default_rng(13)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, math.radians(2.0), k_zero)
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    drawn = Estimator(PAPER, base_quat_wxyz=base_world, mount_yaw_rad=math.pi / 2)
    drawn.zero(at_zero, base_imu_wxyz=base_imu, k_at_zero=k_zero)
    assert drawn.heading_offset_rad == pytest.approx(math.radians(2.0), abs=1e-3)
    assert drawn.zero_note == ""
    np.testing.assert_allclose(drawn.estimate_kappa(tips(q), base_imu_wxyz=base_imu), to_kappa(q), atol=1e-9)
    np.testing.assert_allclose(drawn.twist_rad(tips(q), base_imu_wxyz=base_imu), 0.0, atol=1e-9)
    blind = Estimator(PAPER, base_quat_wxyz=base_world)  # no drawing: the offset stays in the mountings
    blind.zero(at_zero, base_imu_wxyz=base_imu, k_at_zero=k_zero)
    phi_error = blind.estimate(tips(q), base_imu_wxyz=base_imu)[:, 0] - q[:, 0]
    assert np.all((np.degrees(phi_error) > 1.5) & (np.degrees(phi_error) < 2.5)), np.degrees(phi_error)


def test_a_drawing_far_from_the_zero_leaves_the_offset_in_the_mountings_and_says_so():
    rng = np.random.default_rng(14)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, math.radians(2.0))
    wrong = Estimator(PAPER, base_quat_wxyz=base_world, mount_yaw_rad=0.0)  # the IMUs are drawn 90 deg off
    wrong.zero(at_zero, base_imu_wxyz=base_imu)
    assert wrong.heading_offset_rad == 0.0
    assert "shape.imu_mount_yaw_deg" in wrong.zero_note and "(more than 10)" in wrong.zero_note
    blind = Estimator(PAPER, base_quat_wxyz=base_world)
    blind.zero(at_zero, base_imu_wxyz=base_imu)
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    np.testing.assert_allclose(wrong.estimate_kappa(tips(q), base_imu_wxyz=base_imu),
                               blind.estimate_kappa(tips(q), base_imu_wxyz=base_imu), atol=1e-12)


def test_a_saved_zero_keeps_its_heading_offset_and_drawing():
    rng = np.random.default_rng(15)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, math.radians(-3.0))
    est = Estimator(PAPER, base_quat_wxyz=base_world, mount_yaw_rad=math.pi / 2)
    est.zero(at_zero, base_imu_wxyz=base_imu)
    back = Estimator(PAPER)
    back.restore(est.calibration())
    assert back.heading_offset_rad == est.heading_offset_rad
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    np.testing.assert_allclose(back.estimate_kappa(tips(q), base_imu_wxyz=base_imu), to_kappa(q), atol=1e-9)
    sag = np.radians([[0.0, 3.0], [0.0, 2.0], [0.0, 1.0]])
    back.rezero(sag)  # a calibration's re-zero separates the offset again, from the kept readings
    assert back.heading_offset_rad == pytest.approx(math.radians(-3.0), abs=2e-3)


def test_the_base_imus_heading_error_is_taken_out_as_the_vehicle_turns_and_saved_with_the_zero():
    # A base IMU reading 3 deg sin(h) too far (a compass error), the vehicle turned by 60 deg after the zero: the
    # vertical turn moves every heading, and so the base's error, which reads as a turn of the whole arm
    # against the base. With the error known the estimate stays exact; a restored zero keeps it.
    rng = np.random.default_rng(17)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, 0.0)
    ab = (math.radians(3.0), 0.0)

    def distorted(q):
        return _distorted(q, ab)

    turn = _yaw(math.radians(60.0))
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    est = Estimator(PAPER, base_quat_wxyz=base_world)
    est.base_heading_error = np.array(ab)
    est.zero(at_zero, base_imu_wxyz=distorted(base_imu))
    turned_tips = quaternion_multiply(np.stack([turn] * 3), tips(q))
    turned_base = distorted(quaternion_multiply(turn, base_imu))
    np.testing.assert_allclose(est.estimate_kappa(turned_tips, base_imu_wxyz=turned_base), to_kappa(q), atol=1e-6)
    blind = Estimator(PAPER, base_quat_wxyz=base_world)
    blind.zero(at_zero, base_imu_wxyz=distorted(base_imu))
    assert np.abs(blind.estimate_kappa(turned_tips, base_imu_wxyz=turned_base) - to_kappa(q)).max() > 1e-3
    back = Estimator(PAPER)
    back.restore(est.calibration())
    np.testing.assert_allclose(back.estimate_kappa(turned_tips, base_imu_wxyz=turned_base), to_kappa(q), atol=1e-6)
    back.rezero(np.zeros((3, 2)))  # from the raw zero readings, corrected again
    np.testing.assert_allclose(back.estimate_kappa(turned_tips, base_imu_wxyz=turned_base), to_kappa(q), atol=1e-6)


def test_a_base_heading_error_found_after_the_zero_leaves_no_turn_in_the_bends_once_zeroed_again():
    # As on the arm: the zero takes the base frame from the base IMU's reading less its drawn mounting, compass
    # error and all (nothing is fitted yet); `topside calibrate` finds that error later and zeroes again from
    # the same readings. The base frame must then move to the corrected reading: left where the first zero put
    # it, it carries the error, and every bend reads turned by it (1.3 / 0.5 / 1.5 deg here, before the fix).
    rng = np.random.default_rng(23)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, 0.0)
    ab = (math.radians(2.3), math.radians(1.9))

    def distorted(q):
        return _distorted(q, ab)

    mount = quaternion_multiply(quaternion_conjugate(base_world), base_imu)  # as drawn
    read_at_zero = distorted(base_imu)
    est = Estimator(PAPER, base_quat_wxyz=quaternion_multiply(read_at_zero, quaternion_conjugate(mount)))
    est.zero(at_zero, base_imu_wxyz=read_at_zero)
    est.base_heading_error = np.array(ab)
    est.rezero(np.zeros((3, 2)))
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    for turn_deg in (0.0, 60.0):  # the vehicle where it was zeroed, and turned
        turn = _yaw(math.radians(turn_deg))
        turned_tips = quaternion_multiply(np.stack([turn] * 3), tips(q))
        turned_base = distorted(quaternion_multiply(turn, base_imu))
        np.testing.assert_allclose(est.estimate_kappa(turned_tips, base_imu_wxyz=turned_base), to_kappa(q),
                                   atol=1e-6)
    back = Estimator(PAPER)  # and so does the zero saved and taken back
    back.restore(est.calibration())
    back.rezero(np.zeros((3, 2)))
    np.testing.assert_allclose(back.estimate_kappa(turned_tips, base_imu_wxyz=turned_base), to_kappa(q), atol=1e-6)


def test_the_base_reading_kept_from_the_last_call_follows_a_new_compass_fit():
    # The base IMU's reading is worked out once per cycle and kept (the estimate, the law's gravity, the load
    # observer and the shape estimate all ask for it). A heading error fitted in between, changed in place or
    # replaced, must be taken out of the next answer, as a fresh estimator would.
    rng = np.random.default_rng(24)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, 0.0)
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    est = Estimator(PAPER, base_quat_wxyz=base_world)
    est.zero(at_zero, base_imu_wxyz=base_imu)
    before = est.estimate_kappa(tips(q), base_imu_wxyz=base_imu)
    np.testing.assert_allclose(est.estimate_kappa(tips(q), base_imu_wxyz=base_imu), before, atol=0.0)
    est.base_heading_error[:] = np.radians([2.3, 1.9])  # in place
    fresh = Estimator(PAPER, base_quat_wxyz=base_world)
    fresh.zero(at_zero, base_imu_wxyz=base_imu)
    fresh.base_heading_error = np.radians([2.3, 1.9])
    after = est.estimate_kappa(tips(q), base_imu_wxyz=base_imu)
    assert np.max(np.abs(after - before)) > math.radians(0.5)
    np.testing.assert_allclose(after, fresh.estimate_kappa(tips(q), base_imu_wxyz=base_imu), atol=1e-15)
    np.testing.assert_allclose(est.gravity_in_base(base_imu), fresh.gravity_in_base(base_imu), atol=1e-15)


def test_the_compiled_estimate_is_the_plain_paths_to_the_bit(monkeypatch):
    import topside.estimation as estimation

    rng = np.random.default_rng(25)
    est = Estimator(PAPER, base_quat_wxyz=_random_unit_quats(rng, 1)[0])
    est.zero(_random_unit_quats(rng, 3), base_imu_wxyz=_random_unit_quats(rng, 1)[0])
    est.heading_error = np.radians(rng.normal(0.0, 2.0, (3, 2)))
    est.base_heading_error = np.radians([1.1, -0.7])
    cases = [(_random_unit_quats(rng, 3) * rng.uniform(0.995, 1.005), _random_unit_quats(rng, 1)[0])
             for _ in range(200)]
    compiled = [est.estimate_kappa(q, base_imu_wxyz=b) for q, b in cases]
    monkeypatch.setattr(estimation, "_estimate_compiled", lambda raw, *args: (np.zeros((len(raw), 2)), 0))
    plain = [est.estimate_kappa(q, base_imu_wxyz=b) for q, b in cases]
    np.testing.assert_array_equal(np.array(compiled), np.array(plain))
    with pytest.raises(EstimationError, match="norm"):  # what the compiled path refuses, the plain one names
        est.estimate_kappa(cases[0][0] * 1.2, base_imu_wxyz=cases[0][1])


def test_mounts_far_apart_in_yaw_fix_no_common_offset():
    """Holsters 3, 5 and 6 deg off the drawing (the hard plant's): their mean would read as heading, so the
    zero keeps everything in the mountings, as without a drawing, and says why."""
    rng = np.random.default_rng(16)
    base_world, base_imu, at_zero, tips = _heading_scene(rng, math.radians(2.0),
                                                         yaw_errors_rad=np.radians([-3.0, 5.0, -6.0]))
    est = Estimator(PAPER, base_quat_wxyz=base_world, mount_yaw_rad=math.pi / 2)
    est.zero(at_zero, base_imu_wxyz=base_imu)
    assert est.heading_offset_rad == 0.0 and "spread by up to" in est.zero_note
    blind = Estimator(PAPER, base_quat_wxyz=base_world)
    blind.zero(at_zero, base_imu_wxyz=base_imu)
    q = np.radians([[-90.0, 40.0], [30.0, 25.0], [150.0, 35.0]])
    np.testing.assert_allclose(est.estimate_kappa(tips(q), base_imu_wxyz=base_imu),
                               blind.estimate_kappa(tips(q), base_imu_wxyz=base_imu), atol=1e-12)
