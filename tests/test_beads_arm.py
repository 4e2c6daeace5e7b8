"""Physics of the bead-chain arm (sim.beads.arm) against rod theory and its own linearised dynamics.

The equivalent rod of the arm: the same bending rigidity (NiTi rod plus TPU hinges, ``BeadArmParams.
bending_rigidity_Nm2``), the beads' wet weight spread along it and each IMU holster's extra wet weight as a
point load at its link's centre; solved by tests/cosserat.py's shooting method.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.beads.arm import BeadArm
from sim.beads.params import BeadArmParams
from sim.beads.truth import pcc_backbone
from tests.cosserat import RodProperties, shoot_rod

HORIZONTAL = (1.0, 0.0, 0.0)
SLACK_M = 0.2  # drives paid out this far beyond the straight path: the tendons never tighten
PAYLOAD_KG = 0.3
LENGTH_M = 1.0


def _neutral(**kw) -> BeadArmParams:
    """Every part as dense as water: no wet weight."""
    return BeadArmParams(bead_volume_m3=0.010 / 1000.0, imu_potting_density_kg_m3=1000.0,
                         backbone_density_kg_m3=1000.0, tendon_density_kg_m3=1000.0, **kw)


def _equivalent_rod(arm: BeadArm, payload_kg: float = 0.0):
    """The Cosserat rod of the same backbone: (RodProperties, point loads), gravity along +x."""
    p, lay = arm.params, arm.layout
    rho = p.water_density_kg_m3
    wet = (lay.dry_mass_kg - rho * lay.volume_m3) * p.gravity_m_s2
    extra_mass = p.imu_bead_mass_kg - p.bead_mass_kg
    extra = extra_mass * (1.0 - rho / p.imu_potting_density_kg_m3) * p.gravity_m_s2
    spread = (wet.sum() - extra * lay.holster_links.size) / LENGTH_M
    rod = RodProperties(LENGTH_M, p.bending_rigidity_Nm2, p.bending_rigidity_Nm2, (spread, 0.0, 0.0))
    loads = [(float(lay.link_start_m[k] + lay.link_lengths_m[k] / 2.0), [extra, 0.0, 0.0], [0.0, 0.0, 0.0])
             for k in lay.holster_links]
    if payload_kg:
        payload_wet = payload_kg * (1.0 - rho / p.payload_density_kg_m3) * p.gravity_m_s2
        loads.append((LENGTH_M, [payload_wet, 0.0, 0.0], [0.0, 0.0, 0.0]))
    return rod, loads


def _worst(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1).max())


def test_neutrally_buoyant_arm_does_not_sag():
    arm = BeadArm(_neutral(gravity_dir_base=HORIZONTAL))
    arm.settle(arm.rest_length_m)
    assert arm.tip_xyz() == pytest.approx([0.0, 0.0, LENGTH_M], abs=1e-12)
    for i in range(100):
        arm.advance(0.01, arm.rest_length_m, i * 0.01)
    assert arm.tip_xyz() == pytest.approx([0.0, 0.0, LENGTH_M], abs=1e-9)
    assert np.all(arm.tensions_N() == 0.0)


@pytest.mark.parametrize("payload_kg", [0.0, PAYLOAD_KG])
def test_sag_under_wet_weight_and_payload_matches_the_equivalent_cosserat_rod(payload_kg):
    # Motors locked with the tendons paid out past the sagged path: the backbone alone holds the arm.
    arm = BeadArm(BeadArmParams(gravity_dir_base=HORIZONTAL))
    arm.set_tip_payload(payload_kg)
    arm.settle(arm.rest_length_m + SLACK_M)
    rod, loads = _equivalent_rod(arm, payload_kg)
    reference = shoot_rod(rod, loads, arm.node_arc_lengths_m(), load_steps=6)
    assert np.all(arm.tensions_N() == 0.0)
    assert reference[-1, 0] > 0.4 * LENGTH_M  # a large sag: the rod's wet weight is 5 EI / L^3
    # Measured: 0.05 % (weight) and 0.12 % (300 g) of the length at the default 16 links per segment alternating,
    # one per bead (6 links of pairs: 0.14 % and 0.19 %).
    assert _worst(arm.backbone_m(), reference) < 0.01 * LENGTH_M
    # The static shape is the dynamics' rest: a second of stepping moves nothing.
    tip = arm.tip_xyz().copy()
    for i in range(100):
        arm.advance(0.01, arm.rest_length_m + SLACK_M, i * 0.01)
    assert np.linalg.norm(arm.tip_xyz() - tip) < 1e-9


def test_a_tendon_paid_out_past_its_path_reads_zero_tension():
    # Weightless: upright with its antagonist slack, the arm's wet weight would nearly topple segment 1.
    arm = BeadArm(_neutral())
    free = arm.rest_length_m.copy()
    free[0] -= 0.004  # pull tendon 0 (segment 1, sigma = 45 deg)
    free[2] += 0.02  # its antagonist (225 deg) paid out beyond its path
    arm.settle(free)
    tension = arm.tensions_N()
    assert tension[0] > 1.0
    assert tension[2] == 0.0
    phi, theta = arm.q[0]
    assert theta > 0.01 and phi == pytest.approx(math.pi / 4, abs=0.05)


def _cantilever_mode(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First cantilever mode (Euler-Bernoulli, clamped-free) normalised to 1 at the tip, and its second
    derivative, at arc lengths ``s`` of a rod of length 1 m."""
    beta = 1.8751040687 / LENGTH_M
    sigma = (math.cosh(beta * LENGTH_M) + math.cos(beta * LENGTH_M)) / (math.sinh(beta * LENGTH_M)
                                                                       + math.sin(beta * LENGTH_M))
    x = beta * s
    shape = np.cosh(x) - np.cos(x) - sigma * (np.sinh(x) - np.sin(x))
    curvature = beta**2 * (np.cosh(x) + np.cos(x) - sigma * (np.sinh(x) + np.sin(x)))
    tip = math.cosh(beta) - math.cos(beta) - sigma * (math.sinh(beta) - math.sin(beta))
    return shape / tip, curvature / tip


def _release(params: BeadArmParams, seconds: float):
    """Push the weightless arm's tip 5 cm aside, hold it at rest, let go: times and tip x (m)."""
    arm = BeadArm(params)
    free = arm.rest_length_m + SLACK_M
    arm.add_point_force(LENGTH_M, [3.0 * params.bending_rigidity_Nm2 * 0.05 / LENGTH_M**3, 0.0, 0.0], 0.0, 1e-9)
    arm.settle(free, time_s=0.0)
    arm.clear_point_forces()
    times, tip = [0.0], [arm.tip_xyz()[0]]
    steps = int(round(seconds / 0.01))
    for i in range(steps):
        arm.advance(0.01, free, i * 0.01)
        times.append((i + 1) * 0.01)
        tip.append(arm.tip_xyz()[0])
    return arm, np.array(times), np.array(tip)


def _peaks(times, x):
    """Times and values of the positive local maxima of x after t = 0 (parabolic interpolation)."""
    out = []
    for i in range(1, len(x) - 1):
        if x[i] > 0 and x[i] >= x[i - 1] and x[i] > x[i + 1]:
            a, b, c = x[i - 1], x[i], x[i + 1]
            shift = 0.5 * (a - c) / (a - 2 * b + c)
            out.append((times[i] + shift * (times[1] - times[0]), b - 0.25 * (a - c) * shift))
    return out


def test_a_released_arm_swings_with_its_added_mass_and_decays_by_its_drag():
    # Linearised model: one mode, the clamped-free beam's first (shape phi, tip = 1), Rayleigh's quotient
    # omega^2 = EI int phi''^2 ds / sum_k m_k phi_k^2 over the links' masses (with the added mass in water),
    # and quadratic drag c_k = rho C_n D l_k / 2 per link, whose loss per cycle at tip amplitude A,
    # (8/3) omega^2 A^3 sum c_k |phi_k|^3, against the mode's energy omega^2 A^2 M* / 2 gives
    # dA/dcycle = -kappa A^2, i.e. 1/A_next - 1/A = kappa = (8/3) sum c_k |phi_k|^3 / M*.
    water = _neutral(joint_damping_Nms_per_rad=0.0)
    air = _neutral(joint_damping_Nms_per_rad=0.0, with_water=False, gravity_m_s2=0.0)
    arm_w, t_w, x_w = _release(water, 12.0)
    arm_a, t_a, x_a = _release(air, 5.0)
    lay = arm_w.layout
    centre = lay.link_start_m + lay.link_lengths_m / 2.0
    shape, _ = _cantilever_mode(centre)
    fine = np.linspace(0.0, LENGTH_M, 2001)
    _, curvature = _cantilever_mode(fine)
    stiffness = water.bending_rigidity_Nm2 * np.trapezoid(curvature**2, fine)
    modal_w = float(np.sum((lay.dry_mass_kg + lay.added_mass_kg) * shape**2))
    modal_a = float(np.sum(lay.dry_mass_kg * shape**2))
    period_w = 2 * math.pi * math.sqrt(modal_w / stiffness)
    period_a = 2 * math.pi * math.sqrt(modal_a / stiffness)
    drag = 0.5 * water.water_density_kg_m3 * water.drag_coefficient_transverse * water.bead_width_m * lay.link_lengths_m
    kappa = 8.0 / 3.0 * float(np.sum(drag * np.abs(shape) ** 3)) / modal_w

    peaks_w = _peaks(t_w, x_w)
    peaks_a = _peaks(t_a, x_a)
    measured_w = peaks_w[0][0]
    measured_a = peaks_a[0][0]
    assert measured_w == pytest.approx(period_w, rel=0.03)
    assert measured_a == pytest.approx(period_a, rel=0.03)
    assert measured_w > 2.0 * measured_a  # the water it carries slows it
    kappa_measured = 1.0 / peaks_w[0][1] - 1.0 / x_w[0]
    assert kappa_measured == pytest.approx(kappa, rel=0.15)
    assert peaks_a[0][1] == pytest.approx(x_a[0], rel=0.02)  # no drag, no hinge damping: no decay in air


def _pcc_distance(arm: BeadArm) -> float:
    s = arm.node_arc_lengths_m()
    return _worst(arm.backbone_m(), pcc_backbone(arm.q, arm.segment_length_m, s))


def test_the_shapes_are_not_constant_curvature():
    # Largest distance between the true backbone and the PCC arcs with the same tip orientations (mm).
    arm = BeadArm(BeadArmParams(gravity_dir_base=HORIZONTAL))
    arm.settle(arm.rest_length_m)
    sag = _pcc_distance(arm)
    free = arm.rest_length_m.copy()
    free[[0, 5, 8]] -= [0.006, 0.004, 0.006]  # segment 1 at 45 deg, 2 at 135 deg, 3 at 45 deg
    arm.settle(free)
    bent = _pcc_distance(arm)
    arm.set_tip_payload(PAYLOAD_KG)
    arm.settle(free)
    loaded = _pcc_distance(arm)
    straight = BeadArm(BeadArmParams())  # standing up: straight, and so exactly PCC
    straight.settle(straight.rest_length_m)
    assert _pcc_distance(straight) < 1e-12
    # Measured (the default, 16 links per segment alternating): sag 23.6 mm, bent 25.1 mm, 300 g 119.4 mm (6 links
    # of pairs: 28.2, 34.2 and 166.7 mm: the coarser chain puts its nodes further from the arcs).
    print(f"PCC distance: sag {sag * 1e3:.2f} mm, bent {bent * 1e3:.2f} mm, 300 g {loaded * 1e3:.2f} mm")
    assert sag > 1e-4 and bent > 1e-4 and loaded > 1e-4


def test_a_period_that_diverges_stops_the_arm_where_it_was_and_says_so(caplog):
    # A 10 MN push at the tip for one period: no step MuJoCo can take holds it, and unguarded MuJoCo would reset
    # the arm to its straight pose unseen.
    arm = BeadArm(BeadArmParams(gravity_dir_base=HORIZONTAL))
    arm.settle(arm.rest_length_m)
    sagged = arm.tip_xyz().copy()
    arm.add_point_force(LENGTH_M, [1e7, 0.0, 0.0], 0.05, 0.06)
    with caplog.at_level("ERROR", logger="sim.beads.arm"):
        for i in range(20):
            arm.advance(0.01, arm.rest_length_m, i * 0.01)
    assert arm.divergences == 1
    assert any("diverged at t = 0.050 s" in r.getMessage() for r in caplog.records)
    assert np.all(np.isfinite(arm.data.qpos))
    assert np.linalg.norm(arm.tip_xyz() - sagged) < 1e-6  # at rest before, stopped where it was, at rest after
