"""The load cells' tensions taken back to the arm's side of the bead friction (topside/capstan.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcc.geometry import from_kappa
from topside.capstan import MAX_TRAVEL_M, CapstanCompensation
from topside.config import ConfigError, TopsideConfig

N, N_T, MU, WRAP, KT = 3, 4, 0.1, 0.16, 3000.0


def _bent_segment_1(theta_deg: float = 40.0) -> np.ndarray:
    k = np.zeros((N, 2))
    k[0, 0] = math.radians(theta_deg)
    return from_kappa(k)


def _reel(capstan, q, tensions, travel_m):
    """Two cycles: the spools where they are, then ``travel_m`` reeled in (negative: paid out)."""
    capstan.arm_side(q, tensions, np.zeros(N * N_T))
    return capstan.arm_side(q, tensions, np.full(N * N_T, -travel_m))


def test_a_reeled_in_tendon_carries_less_inside_the_arm_by_the_capstan_equation():
    capstan = CapstanCompensation(N, N_T, MU, WRAP, KT)
    q, tensions = _bent_segment_1(), np.full(N * N_T, 20.0)
    arm = _reel(capstan, q, tensions, 0.001)
    beta_1 = math.radians(40.0) + WRAP  # segment 1's tendons: its bend and its eyelets
    beta_3 = math.radians(40.0) + 3 * WRAP  # segment 3's tendons run through all three segments
    assert arm[0] == pytest.approx(20.0 * math.exp(-MU * beta_1), rel=1e-9)  # 18.36 N, the module's example
    assert arm[0] == pytest.approx(18.36, abs=0.01)
    assert arm[-1] == pytest.approx(20.0 * math.exp(-MU * beta_3), rel=1e-9)
    paid_out = _reel(CapstanCompensation(N, N_T, MU, WRAP, KT), q, tensions, -0.001)
    assert paid_out[0] == pytest.approx(20.0 * math.exp(MU * beta_1), rel=1e-9)


def test_the_friction_band_is_half_the_range_of_the_capstan_bounds():
    capstan = CapstanCompensation(N, N_T, MU, WRAP, KT)
    q, tensions = _bent_segment_1(), np.full(N * N_T, 20.0)
    band = capstan.band_N(q, tensions)
    beta_1 = math.radians(40.0) + WRAP
    low, high = 20.0 * math.exp(-MU * beta_1), 20.0 * math.exp(MU * beta_1)
    assert band[0] == pytest.approx((high - low) / 2.0, rel=1e-12)
    assert band[0] == pytest.approx(1.72, abs=0.005)  # the docstring's example
    assert band[-1] == pytest.approx(20.0 * math.sinh(MU * (math.radians(40.0) + 3 * WRAP)), rel=1e-12)
    slack = tensions.copy()
    slack[1] = -0.3  # a slack line's cell reading a little below 0: no friction
    assert capstan.band_N(q, slack)[1] == 0.0
    assert CapstanCompensation(N, N_T, 0.0, WRAP, KT).band_N(q, tensions) is None
    assert capstan.band_N(q, np.full(N * N_T, np.nan)) is None


def test_a_spool_that_turns_round_takes_the_friction_through_zero_over_one_stretch():
    capstan = CapstanCompensation(N, N_T, MU, WRAP, KT)
    q, tensions = _bent_segment_1(), np.full(N * N_T, 20.0)
    _reel(capstan, q, tensions, 0.001)
    beta_1 = math.radians(40.0) + WRAP
    half_turn_m = MU * beta_1 * 20.0 / KT  # half of 2 mu beta T / k_t
    arm = capstan.arm_side(q, tensions, np.full(N * N_T, -0.001 + half_turn_m))
    assert capstan.direction[0] == pytest.approx(0.0, abs=1e-9)
    assert arm[0] == pytest.approx(20.0, rel=1e-9)


def test_off_or_fed_nonsense_it_passes_the_cells_on_and_a_zero_is_no_motion():
    q, tensions = _bent_segment_1(), np.full(N * N_T, 20.0)
    off = CapstanCompensation(N, N_T, 0.0, WRAP, KT)
    assert not off.enabled
    np.testing.assert_array_equal(_reel(off, q, tensions, 0.001), tensions)
    on = CapstanCompensation(N, N_T, MU, WRAP, KT)
    bad = tensions.copy()
    bad[3] = math.nan
    np.testing.assert_array_equal(on.arm_side(q, bad, np.zeros(N * N_T)), bad)
    jumped = _reel(on, q, tensions, 2.0 * MAX_TRAVEL_M)  # the length origin moved: not a reel-in
    np.testing.assert_array_equal(jumped, tensions)
    with pytest.raises(ValueError, match="capstan friction"):
        CapstanCompensation(N, N_T, -0.1, WRAP, KT)


def test_the_config_names_a_bad_capstan_key():
    with pytest.raises(ConfigError, match="capstan_friction"):
        TopsideConfig().replace(load={"capstan_friction": 1.5}).validate()


def test_on_the_twin_the_node_feeds_the_load_observer_the_arm_side_tensions():
    from lab.harness import LockstepSystem

    config = TopsideConfig().replace(load={"capstan_friction": MU})
    with LockstepSystem(config) as system:
        system.run_for(3.0)
        fed = []
        update = system.topside.load.update

        def recorded(now_s, q, tensions, *args, **kwargs):  # what the node gives the load observer
            fed.append(np.array(tensions))
            return update(now_s, q, tensions, *args, **kwargs)

        system.topside.load.update = recorded
        system.goto_config(np.radians([[0.0, 30.0], [90.0, 20.0], [0.0, 0.0]]))
        system.run_for(4.0)
        cells = np.asarray(system.topside.hardware.tensions, dtype=float)
        direction = system.topside.capstan.direction.copy()
    assert direction[:4].max() == 1.0 and direction[:4].min() == -1.0  # segment 1: one side reeled in, one out
    reeled = int(np.argmax(direction[:4]))
    assert fed[-1][reeled] < cells[reeled]  # the reeled-in tendon carries less inside the arm than its cell reads
