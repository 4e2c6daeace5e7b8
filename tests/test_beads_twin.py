"""The twin with ``model = "beads"``: plant keys, truth and sensors from the bead chain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.harness import LockstepSystem
from protocol import ModeCommand, SimTruth, decode, keys, open_transport
from sim.node import TwinNode
from sim.plant import Plant, PlantError
from sim.twin import Twin
from topside.config import TopsideConfig


def test_plant_validates_the_beads_table_and_names_the_key():
    assert Plant().model == "beads"
    with pytest.raises(PlantError, match="beads.joints"):
        Plant.from_dict({"beads": {"joints": "ball"}})
    with pytest.raises(PlantError, match="beads.timestep_s"):
        Plant.from_dict({"beads": {"timestep_s": 0.0}})
    with pytest.raises(PlantError, match="model"):
        Plant.from_dict({"model": "rods"})


def test_bead_twin_reports_the_holster_orientations_and_the_last_links_tip():
    twin = Twin(Plant.from_dict({"model": "beads", "imu": {"noise_deg": 0.0},
                                 "beads": {"links_per_segment": 8, "joints": "pairs", "timestep_s": 0.01}}))
    assert np.allclose(twin.q[:, 1], 0.0, atol=1e-9)  # standing up, at rest under its weight: straight
    assert twin.tip_xyz() == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    payout = np.zeros(12)
    payout[0] = -0.004  # segment 1 towards sigma = 45 deg
    twin.set_tendon_payout_m(payout)
    for _ in range(150):
        twin.step(0.01)
    phi, theta = twin.q[0]
    assert theta > 0.02 and phi == pytest.approx(math.pi / 4, abs=0.1)
    backbone = twin.backbone_m()
    assert backbone.shape == (25, 3)
    assert np.allclose(backbone[-1], twin.tip_xyz())
    assert np.allclose(twin.frames()[-1, :3, 3], twin.tip_xyz())
    assert twin.tensions_N()[0] > 0.0
    assert twin.imu_readings().shape == (4, 4)


def test_pcc_twin_backbone_ends_at_its_tip():
    twin = Twin(Plant(model="pcc"))
    backbone = twin.backbone_m(points_per_segment=4)
    assert backbone.shape == (13, 3)
    assert np.allclose(backbone[-1], twin.tip_xyz())


@pytest.mark.parametrize("model", ["beads", "pcc"])
def test_twin_node_publishes_the_true_backbone(model):
    transport = open_transport(f"loop://beads_backbone_{model}")
    twin = Twin(Plant.from_dict({"model": model}))
    got = []
    transport.subscribe(keys.sim("b1", "truth"), lambda sample: got.append(decode(sample.payload)))
    with TwinNode(twin, transport, "b1") as node:
        for i in range(3):
            node.tick(i * 0.01)
    transport.close()
    truth = got[-1]
    assert isinstance(truth, SimTruth)
    backbone = np.reshape(truth.backbone_m, (-1, 3))
    assert np.allclose(backbone, twin.backbone_m())
    assert np.allclose(backbone[0], 0.0) and np.allclose(backbone[-1], truth.tip_xyz_m)
    if model == "beads":
        assert len(backbone) == twin.mechanics.n_links + 1  # every link node and the tip



def test_on_the_bead_twin_a_cut_tendon_is_given_back_what_the_law_reeled_in_before_it_is_re_seated():
    """Tendon 4 cut at a bent posture, held 2 s after the HOLD, re-seated and run again (the soak's
    tendon_break). Until the break is reported (1.2 s) the law reels the cut tendon in (to -14.2 mm); the twin
    re-seats it at its original length, so whatever was reeled in, and the arm's sag while it was cut, become
    stretch at once. Reported broken, its servo is paid back to where the tendon began to read nothing
    (-9.1 mm): peak true tension 87.5 N, measured; 116 N without (a soak saw 132 and 156 N after longer
    detections: docs/EXPERIMENTS.md). Tendons 5 and 7 the same way: 27 and 28 N, against 113 and 96."""
    with LockstepSystem(TopsideConfig(), Plant()) as system:
        system.run_for(3.0)
        system.goto_config(np.radians([-90, 40, -45, 10, -90, 35]).reshape(3, 2))
        system.run_for(15.0)
        t_cut = system.twin.time_s
        system.sim_command("tendon_break", tendon=4)
        while system.topside.safety.mode != "HOLD" and system.twin.time_s < t_cut + 3.0:
            system.run_for(0.01)
        assert system.topside.safety.mode == "HOLD"
        assert system.twin.time_s - t_cut < 1.5
        system.run_for(2.0)
        system.sim_command("tendon_repair", tendon=4)
        peak = 0.0
        for _ in range(20):
            system.run_for(0.01)
            peak = max(peak, float(system.twin.tensions_N().max()))
        system.operator.send(keys.cmd_mode(system.arm_id), ModeCommand(mode="run", reason="tendon re-seated"))
        for _ in range(300):
            system.run_for(0.01)
            peak = max(peak, float(system.twin.tensions_N().max()))
        assert system.topside.safety.mode == "ACTIVE"
        assert peak < 100.0


@pytest.mark.parametrize("range_deg", [15.0, 0.0])
def test_under_300_g_the_bead_stops_keep_the_chain_from_snaking(range_deg):
    """The disturbance posture held by the improved law, then 300 g at the tip. Without stops the tendons'
    pull bends single hinges of the chain past a bead's range (18.2 deg measured at one hinge per bead; 49 deg
    with 6 links of two hinges); with the beads' 15 deg each every hinge stays within its stop."""
    plant = Plant.from_dict({"beads": {"bead_hinge_range_deg": range_deg}})
    with LockstepSystem(TopsideConfig(), plant) as system:
        system.run_for(3.0)
        system.goto_config(np.radians([-90, 40, -90, 10, -90, 35]).reshape(3, 2))
        system.run_for(15.0)
        system.sim_command("payload", mass_kg=0.3)
        worst = 0.0
        for _ in range(30):
            system.run_for(0.5)
            worst = max(worst, float(np.degrees(np.abs(system.twin.mechanics.data.qpos)).max()))
    bead_range_deg = 15.0
    if range_deg > 0.0:
        assert worst < bead_range_deg + 1.0  # MuJoCo's soft limit lets a stop give a little (15.1 measured)
    else:
        assert worst > bead_range_deg + 2.0


def test_a_tendon_left_slack_by_a_lagging_servo_is_not_reported_broken():
    # Table I postures 1-3 (20 s each), then posture 4 swings segment 3 from +35 to -40 deg. The paper's law
    # sends its tendons there faster than the servos' profile velocity takes them: a spool lags its goal by
    # ~50 mm, and the tendon it is still paying out reads nothing. Judged against the goals, the model had
    # tendon 11 stretched 20 mm and the arm was held (tendon_broken); judged against where the spools are,
    # it is slack, as it is.
    from lab.experiments.postures import table_i_q

    config = TopsideConfig().replace(control={"controller": "paper"})
    with LockstepSystem(config, Plant.from_dict({"seed": 2})) as system:
        system.run_for(3.0)
        for q_d in table_i_q()[:3]:
            system.goto_config(q_d)
            system.run_for(20.0)
        system.goto_config(table_i_q()[3])
        lag_m = 0.0
        for _ in range(40):
            system.run_for(0.1)
            hw = system.topside.hardware
            lag_m = max(lag_m, float(np.abs(hw.l_cmd - hw.l_present).max()))
        assert lag_m > 0.03
        assert system.topside.safety.mode == "ACTIVE", system.topside.safety.causes


@pytest.mark.parametrize("offset_max_deg", [10.0, 0.0])
def test_the_zero_takes_the_tip_imus_heading_offset_out_of_a_bent_segment_1(offset_max_deg):
    """The default plant's IMUs read heading 3 deg x sin(heading) off: the base IMU (heading 30 deg) 1.50, the
    tip IMUs (mounted at 90 deg yaw, heading 120) 2.60, so the tips read 1.10 deg off the base. Put in the
    mountings (``heading_offset_max_deg = 0``), that turns with segment 1 as it bends 40 deg: the loop leaves
    the true phi1 1.1 deg short of the goal; taken as heading, it goes."""
    shape = {"heading_offset_max_deg": offset_max_deg}
    with LockstepSystem(TopsideConfig().replace(shape=shape), Plant()) as system:
        system.run_for(3.0)
        expected = 3.0 * (math.sin(math.radians(120.0)) - math.sin(math.radians(30.0)))
        found = system.topside.zeroing.report["heading_offset_deg"]
        system.goto_config(np.radians([-90, 40, -90, 10, -90, 35]).reshape(3, 2))
        system.run_for(12.0)
        phi1 = []
        for _ in range(20):
            system.run_for(0.1)
            phi1.append(system.twin.q[0, 0])
    phi_error_deg = math.degrees(np.mean(phi1)) + 90.0
    if offset_max_deg:
        assert found == pytest.approx(expected, abs=0.15)
        assert abs(phi_error_deg) < 0.3
    else:
        assert found == 0.0
        assert phi_error_deg == pytest.approx(-expected, abs=0.3)
