"""The twin with ``model = "beads"``: plant keys, truth and sensors from the bead chain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import SimTruth, decode, keys, open_transport
from sim.node import TwinNode
from sim.plant import Plant, PlantError
from sim.twin import Twin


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


@pytest.mark.parametrize("model", ["beads", "pcc"])
def test_a_repaired_tendon_is_re_tied_snug_whatever_its_servo_reeled_in_while_cut(model):
    twin = Twin(Plant.from_dict({"model": model, "imu": {"noise_deg": 0.0}}))
    payout = np.zeros(12)
    payout[[0, 2]] = -0.004  # both tendons of a pair pretensioned: the arm stays straight
    twin.set_tendon_payout_m(payout)
    for _ in range(100):
        twin.step(0.01)
    before = twin.tensions_N()
    assert before[0] > 5.0 and before[2] > 5.0
    twin.break_tendon(0)
    payout[0] = -0.018  # the slack take-up reels the cut tendon in 14 mm more
    twin.set_tendon_payout_m(payout)
    for _ in range(100):
        twin.step(0.01)
    assert twin.tensions_N()[0] == 0.0
    twin.break_tendon(0, broken=False)
    # Re-tied at its path's length: no tension at first (a re-tie at the old length would pull 14 mm x 6000 N/m
    # = 84 N on top of the pretension), and it pulls again as soon as its servo reels in.
    assert twin.tensions_N()[0] < 1e-9
    twin.step(0.05)
    assert twin.tensions_N()[0] < 3.0
    payout[0] -= 0.002
    twin.set_tendon_payout_m(payout)
    for _ in range(100):
        twin.step(0.01)
    assert 5.0 < twin.tensions_N()[0] < 20.0
