"""The twin's second-order model (sim/inertia.py, ``mechanics.inertia = true``) against closed forms."""

import math

import numpy as np
import pytest
from conftest import pcc_plant

from sim.plant import Plant
from sim.twin import Twin
from tests.test_twin_physics import _potential_equilibrium, _settle

G = 9.80665


def _inertial(**mechanics) -> Plant:
    base = {"inertia": True, "friction_moment_Nm": [0.0] * 3, "friction_axial_coeff": 0.0,
            "segment_wet_weight_N": [0.0] * 3}
    base.update(mechanics)
    return pcc_plant({"mechanics": base, "geometry": {"proximal_routing_radius_m": 0.0}})


def test_one_segment_with_a_tip_mass_rings_at_the_closed_form_frequency():
    # One straight segment, massless, no drag, no damping, a neutrally buoyant 0.3 kg sphere at the tip
    # (0.15 kg of added mass). At k = 0 the tip moves by L/2 per radian, so M = m L^2 / 4, and with four
    # tendons at 90 deg K_eff = K + 2 k_t r^2 in every direction: omega = sqrt(K_eff / M).
    plant = pcc_plant({
        "geometry": {"segments": 1, "segment_length_m": [1.0 / 3.0], "proximal_routing_radius_m": 0.0},
        "mechanics": {"inertia": True, "friction_moment_Nm": [0.0], "friction_axial_coeff": 0.0,
                      "segment_wet_weight_N": [0.0], "segment_mass_kg": [0.0], "added_mass_kg_per_m": 0.0,
                      "drag_coefficient": 0.0, "damping_time_s": 1e-6, "bending_stiffness_Nm_per_rad": [0.9],
                      "payload_density_kg_m3": 1000.0, "tip_payload_kg": 0.3},
    })
    twin = Twin(plant)
    payout = np.zeros(4)
    payout[0] = -0.0002  # a small pull: theta stays far below 1 deg, where M and J are those of k = 0
    twin.set_tendon_payout_m(payout)
    t, theta = [], []
    for i in range(120):
        twin.step(0.005)
        t.append((i + 1) * 0.005)
        theta.append(float(np.linalg.norm(twin.k[0])))
    r, kt = plant.geometry.tendon_radius_m, plant.mechanics.tendon_stiffness_N_per_m
    k_eff = 0.9 + 2.0 * kt * r * r
    theta_eq = r * kt * 0.0002 / k_eff
    mass = 0.3 + 0.5 * 1000.0 * (0.3 / 1000.0)
    period = 2.0 * math.pi / math.sqrt(k_eff / (mass * (1.0 / 6.0) ** 2))
    x = np.array(theta) - theta_eq
    ups = [t[i] for i in range(1, len(x)) if x[i - 1] < 0.0 <= x[i]]
    assert len(ups) >= 2
    assert ups[1] - ups[0] == pytest.approx(period, rel=0.03)
    assert max(theta) == pytest.approx(2.0 * theta_eq, rel=0.15)  # a step starts an oscillation about theta_eq


@pytest.mark.parametrize("inertia", [True, False])
def test_a_step_payload_cannot_outrun_its_own_weight_only_with_inertia(inertia):
    # The tip payload's weight is the only new force, so the tip can accelerate at most at g (1 - rho_w/rho_p)
    # (the payload alone, in free fall). The quasi-static model has no inertia and breaks that bound.
    twin = Twin(_inertial(inertia=inertia, gravity_dir_base=[1.0, 0.0, 0.0]))
    _settle(twin, 1.0)
    start = twin.tip_xyz()
    twin.set_tip_payload(0.3)
    for _ in range(4):
        twin.step(0.005)
    moved = float(np.linalg.norm(twin.tip_xyz() - start))
    bound = 0.5 * G * (1.0 - 1000.0 / 7850.0) * 0.02 ** 2
    if inertia:
        assert 0.0 < moved < bound
    else:
        assert moved > 10.0 * bound


def test_inertial_arm_comes_to_rest_at_the_potential_minimum():
    twin = Twin(_inertial(gravity_dir_base=[1.0, 0.0, 0.0], damping_time_s=1.0))
    payout = np.zeros(12)
    payout[4] = -0.003
    twin.set_tendon_payout_m(payout)
    twin.set_tip_payload(0.2)
    _settle(twin, 30.0)
    weight = twin.mechanics.payload_weight_N
    k_ref = _potential_equilibrium(twin, twin.mechanics.free_length_m.copy(), weight * np.array([1.0, 0.0, 0.0]))
    assert np.linalg.norm(twin.tip_xyz() - twin.geometry.tip_kappa(k_ref)[:3, 3]) < 5e-4
    assert np.abs(twin.mechanics.inertial.v).max() < 1e-3


def test_inertial_arm_holds_still_inside_the_friction_dead_band():
    twin = Twin(pcc_plant({"mechanics": {"inertia": True, "segment_wet_weight_N": [0.0] * 3}}))
    payout = np.zeros(12)
    payout[0] = -0.006
    twin.set_tendon_payout_m(payout)
    _settle(twin, 10.0)
    k_before = twin.k
    assert np.linalg.norm(k_before[0]) > 0.05
    assert not twin.mechanics.sliding.any()
    payout[0] -= 0.0001  # about 0.6 N more on a 25 mm lever: inside the dead band
    twin.set_tendon_payout_m(payout)
    _settle(twin, 2.0)
    assert np.array_equal(twin.k, k_before)


def test_point_jacobians_match_finite_differences():
    twin = Twin(_inertial())
    mech = twin.mechanics
    k = np.random.default_rng(3).normal(0.0, 0.6, (3, 2))
    frac = mech.inertial._frac
    points, jac = mech.point_jacobians(k, frac)
    assert np.allclose(points, mech.point_positions(k, frac), atol=1e-15)
    step = 1e-6
    for a in range(6):
        dk = np.zeros(6)
        dk[a] = step
        dk = dk.reshape(3, 2)
        numeric = (mech.point_positions(k + dk, frac) - mech.point_positions(k - dk, frac)) / (2.0 * step)
        assert np.allclose(jac[..., a], numeric, atol=1e-8)
