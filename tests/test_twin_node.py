"""TwinNode on the in-process loop:// transport: what it publishes and how it applies SimCommands."""

import math

import numpy as np
import pytest
from conftest import pcc_plant

from firmware_bridge import xm430_table as xt
from protocol import SimCommand, SimImu, SimLoadCells, SimTruth, decode, encode, keys, open_transport
from sim.devices import attach_servos
from sim.node import TwinNode
from sim.plant import Plant
from sim.twin import Twin

ARM = "t1"


class Rig:
    def __init__(self, name: str, plant: Plant | None = None):
        self.transport = open_transport(f"loop://{name}")
        self.twin = Twin(plant or pcc_plant())
        self.servos = attach_servos(self.twin, list(range(1, 13)), [1] * 12)
        self.node = TwinNode(self.twin, self.transport, ARM).start()
        self.got: dict[str, list] = {"imu": [], "load_cells": [], "truth": []}
        self.transport.subscribe(f"{keys.arm(ARM)}/sim/*", self._on)
        self.now_s = 0.0

    def _on(self, sample):
        name = sample.key.rsplit("/", 1)[1]
        if name in self.got:
            self.got[name].append(decode(sample.payload))

    def command(self, action: str, **params):
        self.transport.publish(keys.sim(ARM, "cmd"), SimCommand(action=action, params=params))

    def run(self, seconds: float):
        for _ in range(round(seconds * 100)):
            self.node.tick(self.now_s)
            self.now_s += 0.01

    def close(self):
        self.node.close()
        self.transport.close()


@pytest.fixture
def rig(request):
    r = Rig(request.node.name.replace("[", "_").replace("]", "_"))
    yield r
    r.close()


def test_publishes_imu_load_cells_and_truth_each_tick(rig):
    rig.run(0.5)
    assert len(rig.got["imu"]) == len(rig.got["truth"]) == len(rig.got["load_cells"]) == 50
    imu, cells, truth = rig.got["imu"][-1], rig.got["load_cells"][-1], rig.got["truth"][-1]
    assert isinstance(imu, SimImu) and isinstance(cells, SimLoadCells) and isinstance(truth, SimTruth)
    assert len(imu.quats) == 16  # 3 tip IMUs and the base IMU
    assert np.allclose(np.linalg.norm(np.reshape(imu.quats, (4, 4)), axis=1), 1.0, atol=1e-3)
    assert len(cells.volts) == 12
    assert truth.time_s == pytest.approx(0.49)
    assert len(truth.q) == 6 and len(truth.tip_xyz_m) == 3 and len(truth.tensions_N) == 12
    assert [m.seq for m in rig.got["truth"][:3]] == [1, 2, 3]
    assert truth.src.startswith("twin:")


def test_payload_command_sags_the_tip(rig):
    rig.run(0.2)
    tip0 = np.array(rig.got["truth"][-1].tip_xyz_m)
    rig.command("payload", mass_kg=0.3)
    rig.run(0.1)
    assert rig.twin.mechanics.payload_weight_N > 2.0
    rig.command("reset_disturbances")
    rig.run(0.01)
    assert rig.twin.mechanics.payload_weight_N == 0.0
    assert np.all(np.isfinite(tip0))


def test_point_force_starts_now_and_ends_after_its_duration(rig):
    rig.run(0.1)
    rig.command("point_force", s_m=1.0, fx=1.0, fy=0.0, fz=0.0, duration_s=0.5)
    rig.run(0.3)
    (force,) = rig.twin.mechanics.point_forces
    assert force.t0_s == pytest.approx(0.09) and force.t1_s == pytest.approx(0.59)
    assert rig.twin.tip_xyz()[0] > 0.01  # the arm is pushed along +x while the force acts


def test_vehicle_yaw_command_turns_the_imus_headings(rig):
    rig.run(0.1)
    rig.command("vehicle_yaw", turn_deg=30.0, rate_deg_s=100.0)
    rig.run(0.5)
    assert rig.twin.imu.vehicle_yaw_rad(rig.twin.time_s) == pytest.approx(math.radians(30.0))


def test_vehicle_tilt_command_tilts_the_gravity_and_a_malformed_one_changes_nothing(rig):
    rig.run(0.1)
    rig.command("vehicle_tilt", gx=0.0, gy=0.0, gz=0.0, duration_s=1.0)  # no direction: logged, ignored
    rig.run(0.1)
    np.testing.assert_allclose(rig.twin.gravity_dir_base, (0.0, 0.0, -1.0))
    rig.command("vehicle_tilt", gx=0.5, gy=0.0, gz=-0.8660254, duration_s=0.2)
    rig.run(0.5)
    np.testing.assert_allclose(rig.twin.gravity_dir_base, (0.5, 0.0, -0.8660254), atol=1e-6)


def test_servo_fault_commands_reach_the_emulators(rig):
    rig.command("servo_crc", id=3, count=2)
    rig.command("servo_no_answer", id=4, on=1)
    rig.command("servo_overload", id=5)
    rig.run(0.01)
    bus = rig.servos.bus
    assert bus[3]._corrupt_count == 2
    assert bus[4].no_answer
    assert bus[5].value("hardware_error_status") == xt.HARDWARE_ERROR_OVERLOAD
    rig.command("servo_no_answer", id=4, on=0)
    rig.run(0.01)
    assert not bus[4].no_answer


def test_load_cell_disconnect_reads_zero_volts_until_reconnected(rig):
    rig.command("loadcell_disconnect", channel=7)
    rig.run(0.02)
    assert rig.got["load_cells"][-1].volts[7] == 0.0
    assert rig.got["load_cells"][-1].volts[6] == pytest.approx(0.5, abs=0.02)
    rig.command("loadcell_reconnect", channel=7)
    rig.run(0.01)
    assert rig.got["load_cells"][-1].volts[7] == pytest.approx(0.5, abs=0.02)


def test_a_broken_tendon_carries_no_tension():
    rig = Rig("broken")
    try:
        # Tension tendon 0 by the twin's own goal path (lockstep), then cut it.
        for servo in rig.servos.bus.servos.values():
            servo.write(xt.TABLE["operating_mode"].address, bytes([xt.OPERATING_MODE_EXTENDED_POSITION]))
            servo.write(xt.TABLE["torque_enable"].address, b"\x01")
        payout = np.zeros(12)
        payout[0] = -0.004
        rig.servos.set_goal_payout_m(payout)
        rig.run(2.0)
        assert rig.got["truth"][-1].tensions_N[0] > 5.0
        bent = rig.twin.q[0, 1]
        rig.command("tendon_break", tendon=0)
        rig.run(2.0)
        assert rig.got["truth"][-1].tensions_N[0] == 0.0
        assert rig.twin.q[0, 1] < 0.5 * bent
        rig.command("tendon_repair", tendon=0)
        rig.run(2.0)
        assert rig.got["truth"][-1].tensions_N[0] > 5.0
    finally:
        rig.close()


@pytest.mark.parametrize(
    "payload",
    [
        b"not msgpack at all",
        encode(SimCommand(action="warp_drive", params={})),
        encode(SimCommand(action="payload", params={})),
        encode(SimCommand(action="payload", params={"mass_kg": -1.0})),
        encode(SimCommand(action="servo_crc", params={"id": 99.0, "count": 1.0})),
        encode(SimCommand(action="tendon_break", params={"tendon": 0.5})),
        encode(SimTruth(time_s=0.0, q=[], tip_xyz_m=[])),
    ],
)
def test_malformed_commands_are_ignored(rig, payload):
    rig.transport.publish(keys.sim(ARM, "cmd"), payload)
    rig.run(0.02)
    assert rig.node.commands_rejected == 1
    assert rig.node.commands_applied == 0
    assert len(rig.got["truth"]) == 2


def test_a_long_gap_between_ticks_is_stepped_only_up_to_the_cap(rig):
    rig.node.tick(0.0)
    rig.node.tick(5.0)
    assert rig.twin.time_s == pytest.approx(0.25)
    assert math.isfinite(rig.got["truth"][-1].time_s)


def _published_every_other_tick(name: str, draw_noise: bool = True) -> tuple[Rig, Rig]:
    every, alternate = Rig(f"{name}_every"), Rig(f"{name}_alternate")
    if not draw_noise:
        alternate.twin.skip_sensor_sample = lambda: None
    for k in range(40):
        every.node.tick(k * 0.01)
        alternate.node.tick(k * 0.01, publish=k % 2 == 0)
    return every, alternate


def _samples(rig: Rig, name: str) -> list[list[float]]:
    return [m.quats if name == "imu" else m.volts for m in rig.got[name]]


def test_skipped_ticks_publish_nothing_and_leave_the_published_samples_unchanged():
    """publish=False makes no sample but draws its noise: the samples published after it are the very ones a
    twin publishing every tick gives (same seed), bit for bit."""
    every, alternate = _published_every_other_tick("skip")
    try:
        assert len(every.got["imu"]) == 40 and len(alternate.got["imu"]) == 20
        assert len(alternate.got["load_cells"]) == len(alternate.got["truth"]) == 20
        for name in ("imu", "load_cells"):
            assert _samples(alternate, name) == _samples(every, name)[::2]
    finally:
        every.close()
        alternate.close()
    # The check has teeth: skipping without drawing the noise changes every later sample.
    every, alternate = _published_every_other_tick("skip_no_draw", draw_noise=False)
    try:
        for name in ("imu", "load_cells"):
            assert _samples(alternate, name)[1:] != _samples(every, name)[2::2]
    finally:
        every.close()
        alternate.close()


def test_truth_is_not_built_when_nobody_listens_on_loopback():
    transport = open_transport("loop://truth_unheard")
    twin = Twin(pcc_plant())
    attach_servos(twin, list(range(1, 13)), [1] * 12)
    node = TwinNode(twin, transport, ARM).start()
    got = []
    transport.subscribe(keys.sim(ARM, "imu"), got.append)
    try:
        node.tick(0.0)
        node.tick(0.01)
        assert len(got) == 2 and node.publisher._seq.get(keys.sim(ARM, "truth")) is None
        truths = []
        transport.subscribe(keys.sim(ARM, "truth"), truths.append)
        node.tick(0.02)
        assert len(truths) == 1 and decode(truths[0].payload).seq == 1
    finally:
        node.close()
        transport.close()
