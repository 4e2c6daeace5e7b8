"""The landing detector (topside/landing.py) and the improved law's kick: a tip weight told from the arm's first
tenth of a second, announced once, and held at once; on the bead twin a 300 g landing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcc.geometry import ArmGeometry, to_kappa
from topside.config import ConfigError, LimitsConfig, LoadConfig, NominalModelConfig, TopsideConfig, config_from_dict
from topside.controllers import ImprovedController, degrees_to_q
from topside.landing import LANDING_RESPONSE_PAPER_ARM, LandingDetector, landing_response, response_from_samples

PERIOD_S = 0.02
GRAVITY = np.array([0.0, 0.0, -1.0])
Q_D = degrees_to_q([-90, -90, -90], [40, 10, 35])


class Events:
    def __init__(self) -> None:
        self.seen: list[tuple[str, str]] = []

    def event(self, level, name, message, now_s=None, **_):
        self.seen.append((name, message))


def _detector(**load):
    geometry = ArmGeometry.paper()
    events = Events()
    config = LoadConfig(**{"landing_fit_s": 0.1, **load})
    return LandingDetector(geometry, config, PERIOD_S, events), geometry, events


def _pattern(geometry, rows: int) -> np.ndarray:
    """``h(t)`` per N at Q_D, (rows, 2n), from the default response."""
    _, jac = geometry.tip_position_and_jacobian_kappa(to_kappa(Q_D))
    moment = (jac.T @ GRAVITY).reshape(3, 2)
    response = np.array(LANDING_RESPONSE_PAPER_ARM)[:rows]
    return (response[:, :, None] * moment[None]).reshape(rows, -1)


def _run(detector, ks, t0_s=0.0):
    """Feed curvature samples (each (2n,)) at Q_D's goal; the (cycle, weight) of every announcement."""
    out = []
    for i, k in enumerate(ks):
        w = detector.update(t0_s + i * PERIOD_S, _q_of(k), Q_D, GRAVITY, PERIOD_S)
        if w:
            out.append((i, w))
    return out


def _q_of(k_flat: np.ndarray) -> np.ndarray:
    from pcc.geometry import from_kappa

    return from_kappa(np.asarray(k_flat).reshape(3, 2))


def _held_then(detector, geometry, weight_N, noise_rad=0.0, after=None, seed=0):
    rng = np.random.default_rng(seed)
    k_d = to_kappa(Q_D).reshape(-1)
    settle = int(4.5 / PERIOD_S)
    rows = len(LANDING_RESPONSE_PAPER_ARM)
    h = _pattern(geometry, rows)
    shape = h if after is None else after
    ks = [k_d + noise_rad * rng.standard_normal(6) for _ in range(settle)]
    ks += [k_d + weight_N * shape[i] + noise_rad * rng.standard_normal(6) for i in range(rows)]
    return ks, settle


# With 0.05 deg of noise on every sample, a lighter weight is read less well: 1 N moves segment 3 by 0.4 deg in
# the tenth of a second the fit sees.
@pytest.mark.parametrize(("weight_N", "within"), [(2.57, 0.1), (-2.57, 0.1), (1.0, 0.25)])
def test_a_weight_that_lands_or_leaves_at_a_held_goal_is_announced_once_a_tenth_of_a_second_after(weight_N, within):
    detector, geometry, events = _detector()
    detector.carried_N = 3.0 if weight_N < 0 else 0.0  # a load leaves that landed before
    ks, landed = _held_then(detector, geometry, weight_N, noise_rad=math.radians(0.05), seed=1)
    told = _run(detector, ks)
    assert len(told) == 1, told
    cycle, w = told[0]
    # Told by 0.1 s after (50 Hz): the hypothesis of a landing a cycle earlier fits well enough a cycle sooner.
    assert detector.fit_samples - 2 <= cycle - landed + 1 <= detector.fit_samples
    assert w == pytest.approx(weight_N, rel=within)
    assert [name for name, _ in events.seen] == ["tip_load_step"]
    assert ("landed on" if weight_N > 0 else "left") in events.seen[0][1]


def test_nothing_is_told_at_a_goal_held_less_than_landing_after_s_or_a_restless_arm():
    detector, geometry, _ = _detector()
    k_d = to_kappa(Q_D).reshape(-1)
    h = _pattern(geometry, 15)
    # The goal held 2 s (landing_after_s is 3 s) when the weight lands.
    ks = [k_d] * 100 + [k_d + 2.57 * h[i] for i in range(15)]
    assert _run(detector, ks) == []
    # Held long, but the arm 2 deg off the goal (not calm: landing_calm_deg 1.5) until the weight lands.
    detector, _, _ = _detector()
    off = k_d + np.radians([0.0, 2.0, 0.0, 0.0, 0.0, 0.0])
    ks = [off] * 250 + [off + 2.57 * h[i] for i in range(15)]
    assert _run(detector, ks) == []


def test_a_motion_the_response_does_not_explain_is_not_a_weight():
    detector, geometry, _ = _detector()
    # The same speed, but across the weight's moment on every segment (each segment's 2-vector turned 90 deg).
    h = _pattern(geometry, 15).reshape(15, 3, 2)
    across = np.stack([-h[:, :, 1], h[:, :, 0]], axis=2).reshape(15, 6)
    ks, _ = _held_then(detector, geometry, 2.57, after=across)
    assert _run(detector, ks) == []
    # A weight too light to act on (landing_min_N 0.5 N).
    detector, geometry, _ = _detector()
    ks, _ = _held_then(detector, geometry, 0.3)
    assert _run(detector, ks) == []


def test_a_non_finite_estimate_tells_nothing():
    detector, geometry, _ = _detector()
    ks, landed = _held_then(detector, geometry, 2.57)
    ks[landed + 2] = np.full(6, np.nan)
    assert _run(detector, ks) == []


def test_a_load_leaves_only_as_much_as_landed():
    detector, geometry, events = _detector()
    ks, _ = _held_then(detector, geometry, -2.57)
    assert _run(detector, ks) == [] and events.seen == []  # nothing landed: the end of an upward push, say
    detector, geometry, events = _detector()
    detector.carried_N = 1.0
    ks, _ = _held_then(detector, geometry, -2.57)
    told = _run(detector, ks)
    assert [w for _, w in told] == [-1.0] and detector.carried_N == 0.0
    detector.forget()
    assert detector.carried_N == 0.0


def test_a_new_goal_starts_the_hold_again():
    detector, geometry, _ = _detector()
    ks, _ = _held_then(detector, geometry, 2.57)
    k_d = to_kappa(Q_D).reshape(-1)
    for i, k in enumerate(ks[:-15]):
        detector.update(i * PERIOD_S, _q_of(k), Q_D, GRAVITY, PERIOD_S)
    other = degrees_to_q([-90, -90, -90], [40, 10, 30])
    detector.update(5.0, _q_of(k_d), other, GRAVITY, PERIOD_S)
    h = _pattern(geometry, 15)
    told = [detector.update(5.0 + i * PERIOD_S, _q_of(k_d + 2.57 * h[i]), other, GRAVITY, PERIOD_S) for i in range(15)]
    assert not any(told)


def test_the_response_is_each_segments_motion_along_its_moment():
    geometry = ArmGeometry.paper()
    rows = 15
    h = _pattern(geometry, rows)
    a = response_from_samples(geometry, to_kappa(Q_D), GRAVITY, h)
    assert np.allclose(a, np.array(LANDING_RESPONSE_PAPER_ARM)[:rows], atol=1e-12)


def test_a_malformed_response_is_named_and_another_arm_has_none_by_default():
    with pytest.raises(ValueError, match="load.landing_response: needs rows of 3 finite numbers"):
        landing_response(LoadConfig(landing_response=((0.1, 0.2),)), 3)
    with pytest.raises(ValueError, match="load.landing_response: must be a list of rows"):
        landing_response(LoadConfig(landing_response=("x",)), 3)
    assert landing_response(LoadConfig(), 4) is None
    geometry = ArmGeometry.paper()
    assert landing_response(LoadConfig(), geometry.n_segments).shape == (len(LANDING_RESPONSE_PAPER_ARM), 3)
    with pytest.raises(ValueError, match="needs 13 rows"):
        LandingDetector(geometry, LoadConfig(landing_fit_s=0.2, landing_response=((0.0, 0.0, 0.1),) * 3), PERIOD_S)
    with pytest.raises(ConfigError, match="load.landing_response"):
        config_from_dict({"load": {"landing_fit_s": 0.1, "landing_response": [[0.1, 0.2]]}})


def test_the_kick_puts_the_feed_forwards_change_for_the_weight_into_the_integral():
    geometry = ArmGeometry.paper()
    config = TopsideConfig()
    law = ImprovedController(geometry, config.control, NominalModelConfig(), LimitsConfig())
    l_cmd = law.feed_forward(to_kappa(Q_D))
    law.warm_start(Q_D, l_cmd)
    before = law._integral_k.copy()
    law.kick(2.0, GRAVITY)
    loaded = law.feed_forward(to_kappa(Q_D))
    law.set_tip_load(2.0 * GRAVITY)
    change = law.feed_forward(to_kappa(Q_D)) - loaded
    bending = law._a @ (law._integral_k - before)
    # The change's bending part (each segment's mean taken out: the pretension shifting's) is the integral's.
    common = change.reshape(3, -1).mean(axis=1, keepdims=True)
    assert np.allclose(bending, (change.reshape(3, -1) - common).reshape(-1), atol=1e-9)
    assert np.linalg.norm(bending) > 1e-3  # 2 N at this posture is millimetres of tendon
    # The weight's side pulls in: segment 1's bend grows with the weight, so its integral does too.
    assert np.linalg.norm(law._integral_k[:2]) > np.linalg.norm(before[:2])


@pytest.mark.slow
def test_on_the_bead_twin_300_g_landing_is_told_and_held_with_half_the_sag_or_less(tmp_path):
    from lab.experiments.disturbance import _watch, held_system
    from sim.plant import Plant

    peaks = {}
    for fit_s in (0.0, 0.1):
        toml = tmp_path / f"landing_{fit_s}.toml"
        toml.write_text(f"[load]\nlanding_fit_s = {fit_s}\n")
        system, q_d = held_system(Plant(), "improved", str(toml))
        with system:
            system.sim_command("payload", mass_kg=0.3)
            start_s = system.runner.now_s
            _, _, kappa = _watch(system, q_d, 3.0)
            peaks[fit_s] = kappa.max(axis=0)
            last = system.topside.landing.last
        if fit_s:
            assert last is not None and last["t_s"] - start_s <= 0.13, last  # fit_s and a cycle or so
            assert last["weight_N"] == pytest.approx(0.3 * 9.80665 * (1 - 1000 / 7850), rel=0.3)
    assert peaks[0.1][0] < peaks[0.0][0] / 2, peaks
    assert peaks[0.1][0] < 7.0, peaks


@pytest.mark.slow
def test_on_the_bead_twin_the_arm_stiffens_while_it_carries_300_g_and_its_antagonists_stay_taut():
    # Measured (docs/EXPERIMENTS.md): over the 4 s after the landing some tendon of segment 1 or 2 reads below
    # 0.5 N 64 % of the time at the pretension of 1.5 N alone, 20-26 % with 1.5 N more while the load is carried.
    from lab.experiments.disturbance import held_system
    from sim.plant import Plant
    from topside.config import TopsideConfig

    slack = {}
    for carry_N in (0.0, TopsideConfig().load.carry_pretension_N):
        config = TopsideConfig().replace(load={"carry_pretension_N": carry_N})
        system, _ = held_system(Plant(), "improved", config=config)
        with system:
            system.sim_command("payload", mass_kg=0.3)
            least = []
            for _ in range(400):  # the twin's 10 ms steps
                system.runner.step()
                least.append(np.asarray(system.topside.hardware.tensions, dtype=float).reshape(3, 4).min(axis=1))
            stiffened = system.topside.controller.carry_pretension_N
        slack[carry_N] = (np.array(least)[:, :2] < 0.5).mean(axis=0)
        assert stiffened == carry_N  # told landed, so carried
    assert np.all(slack[1.5] < 0.5 * slack[0.0]), slack


def test_carrying_lasts_while_a_told_load_is_on_and_carry_hold_s_after_it_is_told_gone():
    detector, geometry, _ = _detector(carry_hold_s=8.0)
    ks, landed = _held_then(detector, geometry, 2.57)
    assert not detector.carrying(0.0)
    [(cycle, w)] = _run(detector, ks)
    assert detector.carrying(cycle * PERIOD_S)
    # The law brings the arm back to the goal under it; later the same load is told gone.
    k_d = to_kappa(Q_D).reshape(-1)
    back = [k_d] * int(4.5 / PERIOD_S) + [k_d - w * h for h in _pattern(geometry, 15)]
    t0_s = 100.0
    [(left_cycle, left)] = _run(detector, back, t0_s=t0_s)
    assert left == pytest.approx(-w) and detector.carried_N == pytest.approx(0.0, abs=1e-9)
    gone_s = t0_s + left_cycle * PERIOD_S
    assert detector.carrying(gone_s + 7.9) and not detector.carrying(gone_s + 8.1)
    # A new zero: nothing carried, nothing held on.
    detector.carried_N = 2.0
    detector.forget()
    assert not detector.carrying(gone_s)
    # Off with the detector.
    off, _, _ = _detector(landing_fit_s=0.0)
    off.carried_N = 2.0
    assert not off.carrying(0.0)
