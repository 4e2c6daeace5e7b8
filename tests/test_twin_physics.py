"""Physics of the digital twin against closed forms (sim/)."""

import math
import tomllib

import numpy as np
import pytest
from conftest import pcc_plant
from scipy.optimize import minimize

from pcc.rotations import quaternion_to_rotation
from sim.cli import main as twin_main
from sim.plant import Plant, PlantError, dump_default_toml
from sim.sensors import QUATERNION_LSB
from sim.twin import Twin


def _plant(**mechanics) -> Plant:
    base = {"friction_moment_Nm": [0.0] * 3, "friction_axial_coeff": 0.0, "segment_wet_weight_N": [0.0] * 3}
    base.update(mechanics)
    return pcc_plant({"mechanics": base, "geometry": {"proximal_routing_radius_m": 0.0}})


def _settle(twin: Twin, seconds: float = 5.0) -> None:
    for _ in range(int(seconds * 100)):
        twin.step(0.01)


def test_straight_and_tension_free_at_rest_with_zero_weight():
    twin = Twin(_plant())
    _settle(twin, 2.0)
    assert np.all(twin.k == 0.0)
    assert np.all(twin.tensions_N() == 0.0)
    assert np.allclose(twin.tip_xyz(), [0.0, 0.0, 1.0])


def test_pull_on_one_tendon_bends_by_the_stiffness_prediction():
    plant = _plant()
    twin = Twin(plant)
    pull_m = 0.004
    payout = np.zeros(12)
    payout[0] = -pull_m  # segment 1, tendon at sigma = 45 deg
    twin.set_tendon_payout_m(payout)
    _settle(twin)
    r, kt = plant.geometry.tendon_radius_m, plant.mechanics.tendon_stiffness_N_per_m
    stiff = plant.mechanics.bending_stiffness_Nm_per_rad[0]
    # K theta = r kt (pull - r theta) - r kt r theta (antagonist at 225 deg stretches by r theta).
    theta = r * kt * pull_m / (stiff + 2.0 * kt * r * r)
    phi, th = twin.q[0]
    assert th == pytest.approx(theta, rel=1e-3)
    assert phi == pytest.approx(math.pi / 4, abs=1e-9)
    assert np.allclose(twin.q[1:], 0.0)


def test_tendon_paid_out_past_its_path_length_reads_zero_tension():
    twin = Twin(_plant())
    payout = np.zeros(12)
    payout[0] = -0.004
    payout[2] = 0.02  # the antagonist paid out far beyond its path
    twin.set_tendon_payout_m(payout)
    _settle(twin)
    tension = twin.tensions_N()
    assert tension[2] == 0.0
    assert tension[0] > 1.0


def test_change_inside_the_friction_dead_band_moves_nothing():
    plant = pcc_plant({"mechanics": {"segment_wet_weight_N": [0.0] * 3}})
    twin = Twin(plant)
    payout = np.zeros(12)
    payout[0] = -0.006
    twin.set_tendon_payout_m(payout)
    _settle(twin)
    k_before = twin.k
    assert np.linalg.norm(k_before[0]) > 0.05
    payout[0] -= 0.0001  # 0.1 mm more: about 0.6 N more on a 0.025 m lever, far inside the dead band
    twin.set_tendon_payout_m(payout)
    _settle(twin, 2.0)
    assert np.array_equal(twin.k, k_before)


def _potential_equilibrium(twin: Twin, free_m: np.ndarray, tip_force: np.ndarray) -> np.ndarray:
    """Independent equilibrium: minimise bending + tendon energy minus the work of the tip force."""
    mech = twin.mechanics
    geom = twin.geometry

    def energy(x):
        k = x.reshape(-1, 2)
        stretch = geom.tendon_lengths_kappa(k).reshape(-1) - free_m
        tendon = 0.5 * mech.tendon_stiffness * np.sum(np.maximum(stretch, 0.0) ** 2)
        bend = 0.5 * np.sum(mech.stiffness[:, None] * k * k)
        return bend + tendon - tip_force @ geom.tip_kappa(k)[:3, 3]

    return minimize(energy, twin.k.reshape(-1), method="BFGS", options={"gtol": 1e-12}).x.reshape(-1, 2)


@pytest.mark.parametrize("gravity", [(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)])
def test_locked_motors_300g_payload_deflects_by_stiffness(gravity):
    twin = Twin(_plant(gravity_dir_base=list(gravity), friction_moment_Nm=[0.0] * 3))
    twin.set_tip_payload(0.3)
    _settle(twin, 10.0)
    weight = twin.mechanics.payload_weight_N
    assert weight == pytest.approx(0.3 * 9.80665 * (1 - 1000 / 7850))
    k_ref = _potential_equilibrium(twin, twin.mechanics.free_length_m.copy(), weight * np.asarray(gravity))
    tip_ref = twin.geometry.tip_kappa(k_ref)[:3, 3]
    assert np.linalg.norm(twin.tip_xyz() - tip_ref) < 2e-4
    assert abs(twin.tip_xyz()[0]) > 0.05  # a real sag, toward gravity
    assert np.sign(twin.tip_xyz()[0]) == np.sign(gravity[0])


def test_flipping_gravity_flips_the_sag():
    tips = []
    for g in ((0.0, 1.0, 0.0), (0.0, -1.0, 0.0)):
        twin = Twin(pcc_plant({"mechanics": {"gravity_dir_base": list(g)}}))
        twin.set_tip_payload(0.2)
        _settle(twin, 5.0)
        tips.append(twin.tip_xyz())
    assert tips[0][1] > 0.02
    assert np.allclose(tips[0], tips[1] * np.array([1.0, -1.0, 1.0]), atol=1e-9)


def test_imu_noise_and_quantisation_match_the_file():
    plant = pcc_plant({"seed": 7, "imu": {"noise_deg": 0.5, "heading_drift_deg_per_min": 0.0}})
    twin = Twin(plant)
    truth = twin.imu.true_orientations(twin.frames()[1:, :3, :3], 0.0)
    angles = []
    for _ in range(2000):
        quat = twin.imu_quaternions()
        scaled = quat / QUATERNION_LSB
        assert np.array_equal(scaled, np.round(scaled))
        rel = np.einsum("nji,njk->nik", truth, quaternion_to_rotation(quat))
        angles.append(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    rms_deg = math.degrees(math.sqrt(np.mean(np.square(angles))))
    assert rms_deg == pytest.approx(0.5, rel=0.05)


def test_heading_drift_rotates_about_world_z():
    # the drift alone (the heading distortion, a function of each sensor's heading, would add to it)
    plant = pcc_plant({"imu": {"noise_deg": 0.0, "heading_drift_deg_per_min": 6.0,
                                     "heading_distortion_deg": 0.0}})
    twin = Twin(plant)
    r0 = twin.imu.true_orientations(twin.frames()[1:, :3, :3], 0.0)
    r1 = twin.imu.true_orientations(twin.frames()[1:, :3, :3], 60.0)
    rel = r1[0] @ r0[0].T
    assert math.degrees(math.atan2(rel[1, 0], rel[0, 0])) == pytest.approx(6.0, abs=1e-9)
    assert rel[2, 2] == pytest.approx(1.0)


def test_load_cell_voltages_follow_gain_offset_noise():
    plant = pcc_plant({"load_cell": {"gain_V_per_N": 0.04, "offset_V": 0.6, "noise_N": 0.1}})
    twin = Twin(plant)
    volts = np.array([twin.load_cell_voltages() for _ in range(3000)])
    assert volts.mean() == pytest.approx(0.6, abs=5e-4)
    assert volts.std() == pytest.approx(0.04 * 0.1, rel=0.05)


def test_same_seed_same_run():
    def run():
        twin = Twin(pcc_plant({"seed": 3}))
        payout = np.zeros(12)
        payout[5] = -0.01
        twin.set_tendon_payout_m(payout)
        out = []
        for _ in range(50):
            twin.step(0.01)
            out.append(np.concatenate([twin.imu_quaternions().ravel(), twin.load_cell_voltages()]))
        return np.array(out)

    assert np.array_equal(run(), run())


@pytest.mark.parametrize(
    "data, key",
    [
        ({"mechanics": {"damping_time_s": 0.0}}, "mechanics.damping_time_s"),
        ({"mechanics": {"friction_moment_Nm": [0.1, -0.1, 0.1]}}, "mechanics.friction_moment_Nm[1]"),
        ({"mechanics": {"gravity_dir_base": [0.0, 0.5, 0.0]}}, "mechanics.gravity_dir_base"),
        ({"imu": {"mount_rpy_deg": [[0, 0, 0]]}}, "imu.mount_rpy_deg"),
        ({"servo": {"spool_radius": 0.01}}, "servo.spool_radius"),
        ({"load_cell": {"gain_V_per_N": "big"}}, "load_cell.gain_V_per_N"),
        ({"sed": 1}, "sed"),
        ({"geometry": {"segments": 0}}, "geometry.segments"),
        ({"imu": {"heading_distortion_deg": [1.0, 2.0]}}, "imu.heading_distortion_deg"),
        ({"imu": {"heading_distortion_deg": [1.0, 2.0, -3.0]}}, "imu.heading_distortion_deg[2]"),
    ],
)
def test_plant_errors_name_the_key(data, key):
    with pytest.raises(PlantError, match=key.replace("[", r"\[").replace("]", r"\]")):
        pcc_plant(data)


def test_dump_plant_parses_back_to_the_default(capsys, tmp_path):
    assert twin_main(["--dump-plant"]) == 0
    text = capsys.readouterr().out
    assert text == dump_default_toml()
    assert Plant.from_dict(tomllib.loads(text)) == Plant()
    path = tmp_path / "plant.toml"
    path.write_text(text)
    assert twin_main(["--plant", str(path), "--check"]) == 0
    path.write_text("[mechanics]\ntendon_stiffness_N_per_m = -5\n")
    assert twin_main(["--plant", str(path), "--check"]) == 2
    assert "mechanics.tendon_stiffness_N_per_m" in capsys.readouterr().err


def test_a_slowly_pulled_segment_jumps_by_its_slip_quantum():
    # Stick-slip: the moment on a stuck segment builds up to the dead band D, then the segment slides against
    # kinetic_ratio * D until its springs have shed the rest: (1 - ratio) D / K (ArmMechanics.slip_quantum_rad).
    plant = pcc_plant({"mechanics": {"segment_wet_weight_N": [0.0] * 3}})
    twin = Twin(plant)
    mech = twin.mechanics
    payout = np.zeros(12)
    payout[0] = -0.006
    twin.set_tendon_payout_m(payout)
    _settle(twin)
    jumps, predicted = [], []
    k_prev, start, quantum = twin.k[0].copy(), None, mech.slip_quantum_rad()[0]
    while len(jumps) < 3:
        payout[0] -= 1e-6  # 1 um per 10 ms: the pull grows far slower than a slide lasts (about 50 ms)
        twin.set_tendon_payout_m(payout)
        twin.step(0.01)
        k = twin.k[0].copy()
        moved = np.linalg.norm(k - k_prev) > 1e-9
        if moved and start is None:
            start = k_prev
            predicted.append(quantum)
        elif not moved and start is not None:
            jumps.append(np.linalg.norm(k_prev - start))
            start = None
        if not moved:
            quantum = mech.slip_quantum_rad()[0]
        k_prev = k
        assert payout[0] > -0.02, "the segment never broke away"
    assert np.degrees(jumps[0]) > 0.2  # a real jump, far above the IMU's resolution
    assert np.allclose(jumps, predicted, rtol=0.1)


def test_each_imu_can_have_its_own_heading_distortion():
    # A number for every IMU, or a list: one per tip IMU (the base IMU then undistorted), or one more for the
    # base IMU. Each reads A sin(heading + phase) of its own heading: at one orientation, only the
    # distorted sensors move, each by its own error.
    def readings(imu):
        twin = Twin(pcc_plant({"seed": 1, "imu": {"noise_deg": 0.0, "heading_drift_deg_per_min": 0.0, **imu}}))
        return twin.imu.true_orientations(twin.frames()[1:, :3, :3], 0.0)

    clean = readings({"heading_distortion_deg": 0.0})
    same = readings({"heading_distortion_deg": 3.0, "heading_distortion_phase_deg": 40.0})
    own = readings({"heading_distortion_deg": [3.0, 0.0, 1.0], "heading_distortion_phase_deg": [40.0, 0.0, 40.0]})

    def error_deg(rot, ref):
        rel = rot @ np.swapaxes(ref, -1, -2)  # the turn about world z each sensor reads too far
        return np.degrees(np.arctan2(rel[:, 1, 0], rel[:, 0, 0]))

    heading = np.arctan2(clean[:, 1, 0], clean[:, 0, 0])
    np.testing.assert_allclose(error_deg(same, clean), 3.0 * np.sin(heading + np.radians(40.0)), atol=1e-9)
    np.testing.assert_allclose(error_deg(own, clean), [3.0, 0.0, 1.0] * np.sin(heading + np.radians(40.0)),
                               atol=1e-9)
    # The base IMU: undistorted with one entry per tip IMU, its own error with one more.
    def base_heading_deg(imu):
        twin = Twin(pcc_plant({"seed": 1, "imu": {"noise_deg": 0.0, "heading_drift_deg_per_min": 0.0, **imu}}))
        tips = twin.frames()[1:, :3, :3].reshape(3, 9).tolist()
        w, x, y, z = twin.imu.quaternions_from_rows(tips, 0.0, with_base=True)[-1]
        return math.degrees(math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z)))

    plain = base_heading_deg({"heading_distortion_deg": 0.0})
    assert abs(base_heading_deg({"heading_distortion_deg": [3.0, 3.0, 3.0]}) - plain) < 0.01
    expected = 2.0 * math.sin(math.radians(plain + 10.0))
    got = base_heading_deg({"heading_distortion_deg": [3.0, 3.0, 3.0, 2.0],
                            "heading_distortion_phase_deg": [0.0, 0.0, 0.0, 10.0]}) - plain
    assert abs(got - expected) < 0.01  # quaternion registers are 1/2^14: 0.007 deg
    assert pcc_plant({"imu": {"heading_distortion_deg": [1.0, 2.0, 3.0, 0.5]}}).imu.heading_distortion_deg == \
        (1.0, 2.0, 3.0, 0.5)



def test_a_vehicle_yaw_turns_every_imu_heading_and_leaves_the_arm_alone():
    # The swing of a compass: the vehicle turns a quarter circle at 10 deg/s. Without distortion every sensor's
    # heading turns with it and the orientations between sensors stay; with it, each reads the one-cycle error
    # of its own heading as it turns (what a compass calibration can see).
    def twin_with(distortion_deg):
        return Twin(pcc_plant({"imu": {"noise_deg": 0.0, "heading_drift_deg_per_min": 0.0,
                                       "heading_distortion_deg": distortion_deg}}))

    def heading_deg(rot):
        return np.degrees(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))

    twin = twin_with(0.0)
    tips = twin.frames()[1:, :3, :3]
    r0 = twin.imu.true_orientations(tips, 0.0)
    twin.imu.yaw_vehicle(math.radians(90.0), math.radians(10.0), 1.0)
    assert twin.imu.vehicle_yaw_rad(5.5) == pytest.approx(math.radians(45.0))
    r1 = twin.imu.true_orientations(tips, 20.0)  # done after 9 s: 90 deg, and no further
    np.testing.assert_allclose(np.remainder(heading_deg(r1) - heading_deg(r0), 360.0), 90.0, atol=1e-9)
    np.testing.assert_allclose(r1[1].T @ r1[2], r0[1].T @ r0[2], atol=1e-12)
    np.testing.assert_allclose(r1[:, 2, 2], r0[:, 2, 2], atol=1e-12)  # tilt: gravity in each sensor unchanged
    distorted = twin_with(3.0)
    d0 = distorted.imu.true_orientations(tips, 0.0)
    distorted.imu.yaw_vehicle(math.radians(90.0), math.radians(10.0), 0.0)
    d1 = distorted.imu.true_orientations(tips, 20.0)
    h0 = np.radians(heading_deg(r0))
    expected = 90.0 + 3.0 * (np.sin(h0 + math.radians(90.0)) - np.sin(h0))
    np.testing.assert_allclose(np.remainder(heading_deg(d1) - heading_deg(d0), 360.0), expected, atol=1e-6)
    with pytest.raises(ValueError, match="rate > 0"):
        twin.imu.yaw_vehicle(1.0, 0.0, 0.0)


def test_a_vehicle_tilt_turns_the_arms_weight_and_the_imus_with_it():
    # Gravity 37 deg off the base axis (a pitched vehicle), reached by tilting a level twin over 1 s: the
    # frictionless PCC arm settles where a twin started pitched does, and every IMU reads the pitched attitude.
    pitched = (math.sin(math.radians(37.0)), 0.0, -math.cos(math.radians(37.0)))
    plant = dict(friction_moment_Nm=[0.0] * 3, friction_axial_coeff=0.0, segment_wet_weight_N=[0.5] * 3)
    level = Twin(pcc_plant({"mechanics": {**plant, "gravity_dir_base": [0.0, 0.0, -1.0]},
                            "imu": {"noise_deg": 0.0, "heading_drift_deg_per_min": 0.0}}))
    started = Twin(pcc_plant({"mechanics": {**plant, "gravity_dir_base": list(pitched)},
                              "imu": {"noise_deg": 0.0, "heading_drift_deg_per_min": 0.0}}))
    _settle(level, 2.0)
    np.testing.assert_allclose(level.k, 0.0, atol=1e-9)  # gravity along the arm bends nothing
    level.tilt_vehicle(pitched, 1.0)
    _settle(level, 0.5)
    halfway = level.gravity_dir_base.copy()
    _settle(level, 15.0)
    _settle(started, 15.0)
    assert math.degrees(math.acos(-halfway[2])) == pytest.approx(0.49 * 37.0, abs=0.5)  # along the way
    np.testing.assert_allclose(level.gravity_dir_base, pitched, atol=1e-12)
    assert np.degrees(np.abs(started.k).max()) > 3.0  # it sags
    np.testing.assert_allclose(level.k, started.k, atol=1e-4)
    tips = level.frames()[1:, :3, :3]
    np.testing.assert_allclose(level.imu.true_orientations(tips, 0.0), started.imu.true_orientations(tips, 0.0),
                               atol=1e-9)


def test_a_tilted_bead_arm_sags_as_one_built_tilted_within_its_friction():
    pitched = (0.6018150232, 0.0, -0.7986355100)
    plant = Plant.from_dict({"model": "beads", "mechanics": {"gravity_dir_base": [0.0, 0.0, -1.0]}})
    level = Twin(plant)
    started = Twin(Plant.from_dict({"model": "beads", "mechanics": {"gravity_dir_base": list(pitched)}}))
    level.tilt_vehicle(pitched, 5.0)
    _settle(level, 20.0)
    sag = np.degrees(np.linalg.norm(started.k, axis=1))
    assert sag[0] > 3.0  # the frictionless statics it starts in
    # Friction holds the tilted one within its band of that (up to about 1 deg on segment 1 here).
    np.testing.assert_allclose(np.degrees(np.linalg.norm(level.k, axis=1)), sag, atol=1.5)


def test_a_vehicle_tilt_refuses_what_is_no_direction_or_no_duration():
    twin = Twin(pcc_plant())
    with pytest.raises(ValueError, match="gravity_dir_base"):
        twin.tilt_vehicle((0.0, 0.0, 0.0), 1.0)
    with pytest.raises(ValueError, match="gravity_dir_base"):
        twin.tilt_vehicle((0.0, float("nan"), -1.0), 1.0)
    with pytest.raises(ValueError, match="duration"):
        twin.tilt_vehicle((0.0, 0.0, -1.0), -1.0)
    np.testing.assert_allclose(twin.gravity_dir_base, (0.0, 0.0, -1.0))  # nothing changed
