"""The twin driven through firmware_bridge's XM430 emulators by the real ServoBus driver (sim.devices)."""

import math

import numpy as np
import pytest
from conftest import pcc_plant

from firmware_bridge import xm430_table as xt
from firmware_bridge.errors import ServoHardwareError
from firmware_bridge.loopback_port import LoopbackPort
from firmware_bridge.servo_bus import ServoBus, TendonMap
from sim.devices import LIMP_THRESHOLD_N, EmulatedServos, attach_servos
from sim.plant import Plant
from sim.twin import Twin

IDS = list(range(1, 13))
DIRECTIONS = [1, -1] * 6
RADIUS_M = 0.01


def _plant() -> Plant:
    mechanics = {"friction_moment_Nm": [0.0] * 3, "friction_axial_coeff": 0.0, "segment_wet_weight_N": [0.0] * 3}
    return pcc_plant({"mechanics": mechanics, "geometry": {"proximal_routing_radius_m": 0.0}})


def _rig(current_limit_mA: float = 1500.0):
    twin = Twin(_plant())
    servos = attach_servos(twin, IDS, DIRECTIONS)
    bus = ServoBus(LoopbackPort(servos.bus), IDS)
    bus.connect()
    bus.configure(profile_velocity_rad_s=3.0, profile_acceleration_rad_s2=0.0, current_limit_mA=current_limit_mA)
    bus.torque(True)
    zero = [s.position_ticks for s in bus.read_state().values()]
    return twin, servos, bus, TendonMap(RADIUS_M, DIRECTIONS, zero)


def _run(twin: Twin, seconds: float) -> None:
    for _ in range(round(seconds * 100)):
        twin.step(0.01)


def test_twin_accepts_emulated_servos_in_its_constructor():
    servos = EmulatedServos(IDS, DIRECTIONS, RADIUS_M)
    twin = Twin(_plant(), servos=servos)
    _run(twin, 0.1)
    assert twin.servos is servos
    assert np.array_equal(servos.payout_m(), np.zeros(12))
    assert np.all(twin.k == 0.0)


@pytest.mark.parametrize("tendon", [0, 1])  # direction +1 and -1
def test_reeling_one_tendon_in_through_the_driver_bends_the_segment_toward_it(tendon):
    twin, servos, bus, tendon_map = _rig()
    pull_m = 0.004
    delta = np.zeros(12)
    delta[tendon] = -pull_m
    bus.write_goal_ticks(dict(zip(IDS, tendon_map.ticks_from_length_change(delta).tolist(), strict=True)))
    _run(twin, 5.0)
    paid = servos.payout_m()
    assert paid[tendon] == pytest.approx(-pull_m, abs=RADIUS_M * 2 * math.pi / 4096)
    plant = twin.plant
    r, kt = plant.geometry.tendon_radius_m, plant.mechanics.tendon_stiffness_N_per_m
    stiff = plant.mechanics.bending_stiffness_Nm_per_rad[0]
    # Same closed form as the physics test, with the pull the servo actually made (whole ticks).
    theta = r * kt * -paid[tendon] / (stiff + 2.0 * kt * r * r)
    phi, th = twin.q[0]
    assert th == pytest.approx(theta, rel=1e-3)
    sigma = twin.geometry.tendon_angles_rad[tendon]
    assert phi == pytest.approx(sigma, abs=1e-9)
    # The driver reads back what the twin's spool did.
    state = bus.read_state()
    assert tendon_map.length_change_from_ticks([state[i].position_ticks for i in IDS])[tendon] == pytest.approx(
        paid[tendon], abs=1e-9)
    # The servo carries the tendon's load: Present Current = tension * r / torque constant.
    current_A = twin.tensions_N()[tendon] * RADIUS_M / xt.TORQUE_CONSTANT_NM_PER_A
    assert abs(state[IDS[tendon]].current_mA) == pytest.approx(current_A * 1e3, abs=xt.CURRENT_UNIT_MA)


def test_injected_overload_raises_servo_hardware_error():
    twin, servos, bus, _ = _rig()
    servos.bus[5].inject_hardware_error(xt.HARDWARE_ERROR_OVERLOAD)
    _run(twin, 0.05)
    with pytest.raises(ServoHardwareError, match="id 5.*overload"):
        bus.read_state()


def test_a_stalled_servo_overloads_then_goes_limp_and_pays_out():
    # 60 mA of current limit holds 0.107 N m: 10.7 N of tension on a 10 mm spool.
    twin, servos, bus, tendon_map = _rig(current_limit_mA=60.0)
    delta = np.zeros(12)
    delta[0] = -0.01  # far more pull than the servo can hold
    bus.write_goal_ticks(dict(zip(IDS, tendon_map.ticks_from_length_change(delta).tolist(), strict=True)))
    limit_N = 22 * xt.CURRENT_UNIT_MA * 1e-3 * xt.TORQUE_CONSTANT_NM_PER_A / RADIUS_M
    _run(twin, 0.5)
    assert servos.payout_m()[0] > -0.01 + 1e-3  # stalled short of the goal
    assert twin.tensions_N()[0] == pytest.approx(limit_N, rel=0.1)
    _run(twin, 1.0)
    with pytest.raises(ServoHardwareError, match="id 1.*overload") as caught:
        bus.read_state()
    assert caught.value.hardware_errors == {1: xt.HARDWARE_ERROR_OVERLOAD}
    assert not servos.bus[1].torque_on
    stalled_at = servos.payout_m()[0]
    _run(twin, 2.0)
    assert servos.payout_m()[0] > stalled_at  # limp: the tendon pulled it out
    assert twin.tensions_N()[0] < LIMP_THRESHOLD_N + 0.5


def test_reboot_renumbers_the_shaft_but_the_spool_does_not_move():
    twin, servos, bus, tendon_map = _rig()
    delta = np.zeros(12)
    delta[0] = -0.004
    bus.write_goal_ticks(dict(zip(IDS, tendon_map.ticks_from_length_change(delta).tolist(), strict=True)))
    _run(twin, 2.0)
    before, k_before = servos.payout_m(), twin.k
    ticks_before = bus.read_state()[1].position_ticks
    assert ticks_before < 0
    bus.reboot([1])
    assert bus.read_state()[1].position_ticks == ticks_before % 4096
    assert np.array_equal(servos.payout_m(), before)
    _run(twin, 0.01)
    # Torque is off after a reboot: the tensioned tendon back-drives its limp servo, slowly at first.
    assert np.linalg.norm(twin.k - k_before) < 1e-2


def test_load_torque_sign_follows_the_direction():
    servos = EmulatedServos([1, 2], [1, -1], RADIUS_M)
    for sid in (1, 2):
        servos.bus[sid].write(xt.TABLE["torque_enable"].address, b"\x01")
    servos.advance(0.01, np.array([100.0, 100.0]))
    current = [servos.bus[sid].value("present_current") * xt.CURRENT_UNIT_MA for sid in (1, 2)]
    expected_mA = 100.0 * RADIUS_M / xt.TORQUE_CONSTANT_NM_PER_A * 1e3
    assert current[0] == pytest.approx(-expected_mA, abs=xt.CURRENT_UNIT_MA)
    assert current[1] == pytest.approx(expected_mA, abs=xt.CURRENT_UNIT_MA)


def test_attach_rejects_a_wrong_number_of_servos():
    with pytest.raises(ValueError, match="12 tendons"):
        attach_servos(Twin(_plant()), [1, 2, 3], [1, 1, 1])
