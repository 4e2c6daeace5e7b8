"""Control laws, tension supervision and the safety state machine, each on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcc.geometry import canonical, from_kappa, to_kappa
from topside.config import ConfigError, LimitsConfig, TopsideConfig, config_from_dict
from topside.controllers import ImprovedController, PaperController, degrees_to_q, wrap_angle
from topside.safety import SafetyMachine
from topside.tension import TensionSupervisor


def _controller(cls, **control):
    cfg = TopsideConfig().replace(control=control) if control else TopsideConfig()
    return cls(cfg.geometry, cfg.control, cfg.model, cfg.limits), cfg


def test_wrap_angle_takes_the_shortest_way():
    assert wrap_angle(np.array([3 * math.pi / 2]))[0] == pytest.approx(-math.pi / 2)
    assert wrap_angle(np.array([-3 * math.pi / 2]))[0] == pytest.approx(math.pi / 2)
    assert wrap_angle(np.array([math.pi]))[0] == pytest.approx(math.pi)


def test_paper_law_is_gamma_jl_dq():
    ctrl, cfg = _controller(PaperController)
    q = canonical(degrees_to_q([30, 0, 0], [20, 0, 0]))
    q_d = canonical(degrees_to_q([40, 0, 0], [25, 0, 0]))
    l0 = np.zeros(12)
    out = ctrl.update(q.copy(), q_d, l0, np.zeros(12), 0.02)
    expected = cfg.control.gamma * cfg.geometry.tendon_jacobian(q) @ (q_d - q).reshape(-1)
    np.testing.assert_allclose(out, expected, atol=1e-15)


def test_paper_law_crosses_phi_pi_the_short_way():
    ctrl, cfg = _controller(PaperController)
    q = canonical(degrees_to_q([179, 0, 0], [30, 0, 0]))
    q_d = canonical(degrees_to_q([-179, 0, 0], [30, 0, 0]))
    out = ctrl.update(q.copy(), q_d, np.zeros(12), np.zeros(12), 0.02)
    dq = np.zeros((3, 2))
    dq[0, 0] = math.radians(2.0)
    expected = cfg.control.gamma * cfg.geometry.tendon_jacobian(q) @ dq.reshape(-1)
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_improved_feed_forward_is_the_nominal_tendon_map_at_zero_stiffness():
    cfg = TopsideConfig().replace(model={"bending_stiffness_Nm_per_rad": (0.0, 0.0, 0.0)})
    ctrl = ImprovedController(cfg.geometry, cfg.control, cfg.model, cfg.limits)
    q_d = canonical(degrees_to_q([-90, -45, 0], [40, 10, 35]))
    rest = np.cumsum(cfg.geometry.segment_lengths_m)[:, None]
    geometric = (cfg.geometry.tendon_lengths(q_d) - rest).reshape(-1)
    from pcc.geometry import to_kappa

    np.testing.assert_allclose(ctrl.feed_forward(to_kappa(q_d)), geometric, atol=1e-15)


def test_improved_has_no_singularity_at_the_straight_arm():
    ctrl, _ = _controller(ImprovedController)
    q = np.zeros((3, 2))
    q_d = canonical(degrees_to_q([0, 0, 0], [5, 0, 0]))
    out = ctrl.update(q, q_d, np.zeros(12), np.full(12, 3.0), 0.02)
    # The tendon on the bending side (sigma = 45 deg, phi_d = 0) is shortened; the opposite one lengthened.
    assert out[0] < 0 < out[2]
    assert np.all(np.isfinite(out))


def test_improved_pretension_shift_is_common_mode_only():
    ctrl, cfg = _controller(ImprovedController, kp=0.0, ki_per_s=0.0)
    q = np.zeros((3, 2))
    slack = np.zeros(12)
    out = ctrl.update(q, q, np.zeros(12), slack, 0.02)
    per_seg = out.reshape(3, 4)
    assert np.all(per_seg < 0)  # every tendon shortened to take up slack
    np.testing.assert_allclose(per_seg, per_seg[:, :1] * np.ones((1, 4)), atol=1e-15)
    # Common mode does not bend: the nominal tendon map sees no curvature change.
    a = cfg.geometry.tendon_jacobian_kappa()
    assert np.linalg.norm(np.linalg.pinv(a) @ out) < 1e-12


def test_stiffness_raises_the_pretension_target():
    ctrl, cfg = _controller(ImprovedController, kp=0.0, ki_per_s=0.0)
    tensions = np.full(12, cfg.control.pretension_N)
    base = ctrl.update(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(12), tensions, 0.02)
    ctrl.reset(tensions)
    ctrl.set_stiffness(np.array([0.0, 5.0, 0.0]))
    stiff = ctrl.update(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(12), tensions, 0.02)
    assert np.allclose(base, 0.0, atol=1e-12)
    assert np.all(stiff[4:8] < 0) and np.allclose(stiff[:4], 0) and np.allclose(stiff[8:], 0)


def test_least_tension_balance_sheds_the_pair_that_does_not_pull():
    # Segment 1 bent along tendon 1 (sigma = 45 deg): tendon 1 pulls, tendon 3 opposite it sits at the
    # pretension, and the other pair (2, 4) is co-contracted at 10 N. Their sums are equal (21.5 and 20 N), so
    # 'pair_sums' hardly moves; 'least_tension' pays the idle pair out, and neither bends the arm.
    tensions = np.array([20.0, 10.0, 1.5, 10.0] + [1.5] * 8)
    q = np.zeros((3, 2))
    out = {}
    for mode in ("pair_sums", "least_tension"):
        ctrl, cfg = _controller(ImprovedController, kp=0.0, ki_per_s=0.0, tension_balance=mode)
        out[mode] = ctrl.update(q, q, np.zeros(12), tensions, 0.02)
    gain_dt = cfg.control.pretension_gain_m_per_N_s * 0.02
    shed = out["least_tension"] - out["pair_sums"]
    # least-loaded of pair (1, 3) 1.5 N, of pair (2, 4) 10 N: a gap of 8.5 N, half of it per tendon
    np.testing.assert_allclose(shed[:4], gain_dt * 8.5 * np.array([-0.5, 0.5, -0.5, 0.5])
                               - gain_dt * 0.75 * np.array([0.5, -0.5, 0.5, -0.5]), atol=1e-12)
    np.testing.assert_allclose(shed[4:], 0.0, atol=1e-15)
    a = cfg.geometry.tendon_jacobian_kappa()
    assert np.linalg.norm(np.linalg.pinv(a) @ shed) < 1e-12  # a null-space mode: no bend


def test_least_tension_balance_needs_two_antagonist_pairs():
    with pytest.raises(ConfigError, match=r"control\.tension_balance: must be one of"):
        config_from_dict({"control": {"tension_balance": "equal"}})
    three = {"geometry": {"segment_lengths_m": [1 / 3] * 3, "tendon_radius_m": 0.025, "tendons_per_segment": 3},
             "servo": {"ids": list(range(1, 10)), "directions": [1] * 9},
             "load_cells": {"channels": [f"AIN{i}" for i in range(9)]}}
    config_from_dict(three)  # the default balance works with any tendon count
    with pytest.raises(ConfigError, match=r"control\.tension_balance: 'least_tension' needs four tendons"):
        config_from_dict({**three, "control": {"tension_balance": "least_tension"}})


def _supervisor(**limits):
    lim = LimitsConfig(**limits)
    return TensionSupervisor(lim, 4, alpha_m_per_N=0.001), lim


def test_slack_tendon_is_reeled_in():
    sup, lim = _supervisor()
    res = sup.apply(np.zeros(4), np.zeros(4), np.array([0.0, 5.0, 5.0, 5.0]))
    assert res.l_cmd[0] == pytest.approx(-0.001 * lim.tau_min_N)
    assert np.all(res.l_cmd[1:] == 0.0)
    assert any(code == "tendon_slack" for _, code, _ in res.events)


def test_tau_max_is_never_pulled_past():
    sup, lim = _supervisor()
    tensions = np.array([lim.tau_warn_N + 1, lim.tau_max_N + 10, 5.0, 5.0])
    res = sup.apply(np.zeros(4), np.full(4, -0.001), tensions)
    assert res.l_cmd[0] == 0.0  # above warn: may not be shortened
    assert res.l_cmd[1] > 0.0  # above max: paid out
    assert res.l_cmd[2] == pytest.approx(-0.001)
    codes = [code for _, code, _ in res.events]
    assert "tension_warning" in codes and "tension_alarm" in codes
    # Edge-triggered: the same condition again reports nothing new.
    assert sup.apply(res.l_cmd, res.l_cmd, tensions).events == []


def test_step_and_travel_limits():
    sup, lim = _supervisor(step_max_m=0.002, travel_max_m=0.005)
    res = sup.apply(np.zeros(4), np.array([0.01, -0.01, 0.0, 0.0]), np.full(4, 5.0))
    np.testing.assert_allclose(res.l_cmd, [0.002, -0.002, 0, 0])
    res = sup.apply(np.full(4, 0.0045), np.full(4, 0.0065), np.full(4, 5.0))
    np.testing.assert_allclose(res.l_cmd, np.full(4, 0.005))
    assert res.saturated.all()


def _limits_in_numpy(lim, alpha, pay_out, l_prev, l_proposed, tau):
    """Rules 1-3 of topside/tension.py written with numpy's array operations, as they were before they were
    compiled: the reference the compiled loop must match bit for bit."""
    delta = np.subtract(l_proposed, l_prev, dtype=float)
    original = delta.copy()
    slack = tau < lim.tau_min_N
    delta[slack] -= alpha * (lim.tau_min_N - tau[slack])
    np.maximum(delta, 0.0, out=delta, where=tau >= lim.tau_warn_N)
    over = tau > lim.tau_max_N
    np.maximum(delta, pay_out * (tau - lim.tau_max_N), out=delta, where=over)
    delta = np.clip(delta, -lim.step_max_m, lim.step_max_m)
    l_cmd = np.clip(l_prev + delta, -lim.travel_max_m, lim.travel_max_m)
    saturated = ~np.isclose(l_cmd - l_prev, original, rtol=0.0, atol=1e-12) & ~slack
    return l_cmd, saturated


def test_the_compiled_limits_are_numpys_to_the_bit_nan_and_infinities_included():
    sup, lim = _supervisor(step_max_m=0.002, travel_max_m=0.005)
    rng = np.random.default_rng(3)
    specials = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, lim.tau_min_N, lim.tau_warn_N, lim.tau_max_N])
    for _ in range(300):
        l_prev = rng.uniform(-0.006, 0.006, 4)
        l_proposed = l_prev + rng.normal(0.0, 0.002, 4)
        tau = rng.uniform(-1.0, 140.0, 4)
        for arr in (l_prev, l_proposed, tau):
            hit = rng.random(4) < 0.1
            arr[hit] = rng.choice(specials, hit.sum())
        expected, expected_saturated = _limits_in_numpy(lim, sup.alpha, sup.pay_out_gain, l_prev, l_proposed, tau)
        res = TensionSupervisor(lim, 4, alpha_m_per_N=0.001).apply(l_prev, l_proposed, tau)
        np.testing.assert_array_equal(res.l_cmd, expected)  # NaN where numpy has NaN, the same bits elsewhere
        assert np.array_equal(np.signbit(res.l_cmd), np.signbit(expected))
        np.testing.assert_array_equal(res.saturated, expected_saturated)


def test_a_tendon_without_tension_that_the_model_has_stretched_is_reported_broken():
    sup, lim = _supervisor(broken_after_m=0.01)
    l = np.zeros(4)
    tensions = np.array([0.0, 5.0, 5.0, 5.0])
    # The model has tendon 0 stretched 5 mm (it should pull): slack for now, not broken.
    res = sup.apply(l, l, tensions, expected_stretch_m=np.array([0.005, 0.001, 0.001, 0.001]))
    assert not any(code == "tendon_broken" for _, code, _ in res.events)
    # Stretched 15 mm by the model and still no tension: broken, reported once.
    res = sup.apply(l, l, tensions, expected_stretch_m=np.array([0.015, 0.001, 0.001, 0.001]))
    assert [code for _, code, _ in res.events if code == "tendon_broken"] == ["tendon_broken"]
    res = sup.apply(l, l, tensions, expected_stretch_m=np.array([0.015, 0.001, 0.001, 0.001]))
    assert not any(code == "tendon_broken" for _, code, _ in res.events)
    assert sup.broken.tolist() == [True, False, False, False]
    # A tendon on the inside of a bend is slack with a *negative* model stretch: never broken.
    res = sup.apply(l, l, np.full(4, 5.0), expected_stretch_m=np.array([-0.02, 0.001, 0.001, 0.001]))
    assert [c for _, c, _ in res.events if c.startswith("tendon_broken")] == ["tendon_broken_cleared"]


def test_a_broken_tendon_is_paid_back_to_where_it_began_to_read_nothing():
    sup, lim = _supervisor(broken_after_m=0.01)
    stretch = np.array([0.005, 0.001, 0.001, 0.001])
    l = np.array([-0.002, 0.0, 0.0, 0.0])
    sup.apply(l, l, np.full(4, 5.0), expected_stretch_m=stretch)
    # Cut: it reads nothing from here on, and the law reels it in 6 mm more before the break is reported.
    reeled = l.copy()
    for step in range(6):
        before, reeled = reeled, reeled - [0.001, 0.0, 0.0, 0.0]
        reeled = sup.apply(before, reeled, np.array([0.0, 5.0, 5.0, 5.0]),
                           expected_stretch_m=stretch + [0.002 * step, 0, 0, 0]).l_cmd
    assert sup.broken.tolist() == [True, False, False, False]
    np.testing.assert_allclose(sup.paid_back(reeled), [-0.002, 0.0, 0.0, 0.0])
    # Never shortened by it, and an intact tendon is left alone.
    np.testing.assert_allclose(sup.paid_back(np.array([0.003, -0.004, 0.0, 0.0])), [0.003, -0.004, 0.0, 0.0])


def test_a_mended_tendon_is_watched_afresh_from_where_it_is_rearmed():
    sup, lim = _supervisor(broken_after_m=0.01)
    l = np.zeros(4)
    tensions = np.array([0.0, 5.0, 5.0, 5.0])
    stretch = np.array([0.015, 0.001, 0.001, 0.001])  # the arm sagged while tendon 0 was cut
    sup.apply(l, l, tensions, expected_stretch_m=stretch)
    assert sup.broken.tolist() == [True, False, False, False]
    # Mended snug: it reads nothing yet, the model still has it 15 mm stretched. Re-armed, it is slack, not
    # broken, and the take-up reels it in (a negative length change).
    sup.rearm()
    res = sup.apply(l, l, tensions, expected_stretch_m=stretch)
    assert not sup.broken.any() and res.l_cmd[0] < 0.0
    # Reeled in 10 mm more and still nothing: broken after all.
    res = sup.apply(l, l, tensions, expected_stretch_m=stretch + [0.0105, 0, 0, 0])
    assert sup.broken.tolist() == [True, False, False, False]
    # Once it pulls it is watched from the zero again: a later cut with 15 mm of model stretch is a break.
    sup.rearm()
    sup.apply(l, l, np.full(4, 5.0), expected_stretch_m=stretch)
    sup.apply(l, l, tensions, expected_stretch_m=stretch)
    assert sup.broken.tolist() == [True, False, False, False]


def test_safety_modes_follow_causes_and_requests():
    s = SafetyMachine()
    assert s.mode == "INIT"
    s.zeroed = True
    assert s.update("zero").after == "ZEROED"
    s.holding_torque = True
    assert s.update("torque").after == "READY"
    s.run_requested = True
    assert s.update("run").after == "ACTIVE"
    s.set_cause("imu_stale", "no data for 120 ms")
    t = s.update("tick")
    assert t.after == "HOLD" and "imu_stale" in t.reason
    assert s.update("tick") is None
    s.clear_cause("imu_stale")
    assert s.update("tick").after == "ACTIVE"
    s.stop()
    assert s.update("stop").after == "STOPPED"


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"control\.gain: unknown key"):
        config_from_dict({"control": {"gain": 1}})
    with pytest.raises(ConfigError, match=r"limits"):
        config_from_dict({"limits": {"tau_min_N": 50.0, "tau_warn_N": 10.0}})
    with pytest.raises(ConfigError, match=r"servo\.ids"):
        config_from_dict({"servo": {"ids": [1, 2, 3]}})
    with pytest.raises(ConfigError, match=r"control\.rate_hz: must be a finite number"):
        config_from_dict({"control": {"rate_hz": "fast"}})
    cfg = config_from_dict({"arm_id": "a7", "control": {"controller": "paper"}})
    assert cfg.arm_id == "a7" and cfg.control.controller == "paper"


_HELD_Q = canonical(degrees_to_q([-90, -90, -90], [40, 10, 35]))
_TENSIONS = np.full(12, 3.0)


def _held(bypass_deg: float) -> tuple[ImprovedController, np.ndarray]:
    """An improved law that has held ``_HELD_Q`` for 1 s (the arm there), and its last command."""
    ctrl, _ = _controller(ImprovedController, error_bypass_deg=bypass_deg, tip_weight_filter_s=0.0)
    l_cmd = np.zeros(12)
    for _ in range(50):
        l_cmd = ctrl.update(_HELD_Q.copy(), _HELD_Q, l_cmd, _TENSIONS, 0.02)
    return ctrl, l_cmd


def _moved(dtheta1_deg: float) -> np.ndarray:
    q = _HELD_Q.copy()
    q[0, 1] += math.radians(dtheta1_deg)
    return q


def _kick(bypass_deg: float, jump_deg: float) -> float:
    """Tendon length change (m) in the cycle after segment 1 jumps ``jump_deg`` from a held goal."""
    ctrl, l_cmd = _held(bypass_deg)
    return float(np.abs(ctrl.update(_moved(jump_deg), _HELD_Q, l_cmd, _TENSIONS, 0.02) - l_cmd).max())


def _feedback_in_numpy(c, state, error, k_d, saturated, dt, limit):
    """The improved law's feedback as numpy array operations, as it was before it was compiled (the reference
    its compiled loop must match bit for bit). ``state``: dict of error_f, error_prev, rate_f (None at first)
    and integral, updated."""
    if state["error_f"] is None or c.error_filter_s <= 0.0:
        state["error_f"] = error.copy()
    else:
        state["error_f"] = state["error_f"] + (dt / (c.error_filter_s + dt)) * (error - state["error_f"])
        if c.error_bypass_deg > 0.0:
            jump = (np.linalg.norm((error - state["error_f"]).reshape(-1, 2), axis=1)
                    > math.radians(c.error_bypass_deg)).repeat(2)
            state["error_f"][jump] = error[jump]
    e = state["error_f"]
    band = math.radians(c.integral_deadband_deg) * np.clip(np.linalg.norm(k_d, axis=1) / math.radians(20.0), 0.1, 1.0)
    seg = np.linalg.norm(e.reshape(-1, 2), axis=1)
    scale = (np.clip(seg - band, 0.0, math.radians(c.integral_zone_deg)) / np.maximum(seg, 1e-12)).repeat(2)
    scale[saturated.repeat(2)] = 0.0
    state["integral"] = state["integral"] + c.ki_per_s * dt * e * scale
    per = state["integral"].reshape(-1, 2)
    norms = np.linalg.norm(per, axis=1)
    over = norms > limit
    per[over] *= (limit / norms[over])[:, None]
    prev = e.copy() if state["error_prev"] is None else state["error_prev"]
    rate_now = (e - prev) / dt
    state["error_prev"] = e.copy()
    if state["rate_f"] is None or c.error_filter_s <= 0.0:
        state["rate_f"] = rate_now
    else:
        state["rate_f"] = state["rate_f"] + (dt / (c.error_filter_s + dt)) * (rate_now - state["rate_f"])
    return c.kp * e + c.kd_s * state["rate_f"] + state["integral"]


@pytest.mark.parametrize("bypass_deg", [0.0, 2.0])
def test_the_compiled_feedback_is_numpys_to_the_bit(bypass_deg):
    from topside.controllers import _pid_step

    c = TopsideConfig().control.__class__(error_bypass_deg=bypass_deg)
    rng = np.random.default_rng(4)
    n, dt, limit = 3, 0.02, math.radians(c.integral_limit_deg)
    state = {"error_f": None, "error_prev": None, "rate_f": None, "integral": np.zeros(2 * n)}
    compiled = [np.empty(2 * n) for _ in range(3)] + [np.zeros(2 * n)]
    started = False
    for step in range(400):
        k_d = rng.normal(0.0, 0.3, (n, 2)) * (rng.random((n, 1)) < 0.8)
        error = rng.normal(0.0, 0.05 if step % 50 else 0.5, 2 * n)
        if step in (300, 301):
            error[1] = np.nan
        saturated = rng.random(n) < 0.1
        expected = _feedback_in_numpy(c, state, error, k_d, saturated, dt, limit)
        got = _pid_step(error, k_d, *compiled, started, saturated, dt, c.error_filter_s,
                        math.radians(c.error_bypass_deg), math.radians(c.integral_deadband_deg),
                        math.radians(c.integral_zone_deg), c.ki_per_s, c.kp, c.kd_s, limit)
        np.testing.assert_array_equal(got, expected, err_msg=f"step {step}")
        np.testing.assert_array_equal(compiled[3], state["integral"])
        started = True
        if step == 302:  # a NaN poisons the filters, as in numpy: start again, as the law's reset does
            state = {"error_f": None, "error_prev": None, "rate_f": None, "integral": np.zeros(2 * n)}
            compiled[3][:] = 0.0
            started = False


def test_improved_error_jump_past_the_bypass_is_acted_on_at_once():
    # 3 deg (a payload landing) passes the 0.3 s filter at 1.5 deg; the same jump filtered moves 1/16 of it.
    assert _kick(1.5, 3.0) > 8.0 * _kick(0.0, 3.0)
    # Below the bypass (IMU noise is 0.3 deg per sample), the filter still smooths it.
    assert _kick(1.5, 1.0) == pytest.approx(_kick(0.0, 1.0), rel=1e-12)


def test_improved_resume_after_hold_does_not_kick():
    ctrl, l_cmd = _held(1.5)
    # While holding, the arm was pushed 4 deg off (segment 1); control resumes from there.
    q = _moved(-4.0)
    ctrl.resume(q, l_cmd)
    first = ctrl.update(q.copy(), _HELD_Q, l_cmd, _TENSIONS, 0.02)
    # Nothing jumps: the held lengths, then back along the ramp (20 deg/s: 0.4 deg per cycle).
    step = np.abs(ctrl.feed_forward(to_kappa(q)) - ctrl.feed_forward(to_kappa(_HELD_Q))).max()  # all 4 deg
    assert np.abs(first - l_cmd).max() < 0.15 * step
    # Without resume, the 4 deg pass the bypass and the P and D terms answer them at once.
    kicked = _kick(1.5, -4.0)
    assert kicked > 0.5 * step


def test_improved_tip_weight_mode_holds_the_weight_its_bend_shows():
    # The arm at the disturbance posture bent by a 2 N tip weight with its tendons held: along the nominal
    # locked bend p = K_lock^-1 J^T g per newton. The mode reads that as 2 N not held, adds tip_weight_gain of
    # it at once and integrates it with its time constant; the feed-forward then holds the goal against it.
    ctrl, cfg = _controller(ImprovedController, tip_weight_filter_s=0.3, tip_weight_gain=0.7,
                            tip_weight_deadband_deg=0.0, tip_weight_after_s=0.0, reference_rate_deg_s=0.0)
    q_d = canonical(degrees_to_q([0, 0, 0], [-40, -10, -35]))
    k_d = to_kappa(q_d)
    _, jac = cfg.geometry.tip_position_and_jacobian_kappa(k_d)
    p = np.linalg.solve(ctrl._locked_stiffness, jac.T @ ctrl.gravity)
    q = from_kappa(k_d + 2.0 * p.reshape(-1, 2))
    tensions = np.full(12, 3.0)
    free = ctrl.feed_forward(k_d)
    ctrl.update(q_d.copy(), q_d, free, tensions, 0.02)  # the goal set, the arm on it
    ctrl.update(q.copy(), q_d, free, tensions, 0.02)  # the weight lands
    held = 0.7 * 2.0 + 0.02 / 0.3 * 2.0
    assert ctrl.tip_weight_N == pytest.approx(0.02 / 0.3 * 2.0, rel=1e-9)
    # The same feed-forward as an explicit tip force of that weight along gravity.
    explicit, _ = _controller(ImprovedController)
    explicit.set_tip_load(held * ctrl.gravity)
    np.testing.assert_allclose(ctrl.feed_forward(k_d), explicit.feed_forward(k_d), atol=1e-15)
    # Holding the weight reels in: the tendons on the loaded side shorten against the weightless command.
    assert np.min(ctrl.feed_forward(k_d) - free) < -1e-3
    # A limit cutting a tendon holds the integral (anti-windup); the proportional share still acts.
    before = ctrl.tip_weight_N
    ctrl.note_saturation(np.arange(12) == 5)
    ctrl.update(q.copy(), q_d, free, tensions, 0.02)
    assert ctrl.tip_weight_N == before
    # Back on the goal for tip_weight_calm_s, it lets go and keeps what it holds (the weight is still there).
    ctrl.note_saturation(np.zeros(12, dtype=bool))
    for _ in range(int(cfg.control.tip_weight_calm_s / 0.02) + 2):
        ctrl.update(q_d.copy(), q_d, free, tensions, 0.02)
    assert ctrl._tip_weight_engaged_s is None and ctrl.tip_weight_N == before
    explicit.set_tip_load(before * ctrl.gravity)  # the integral's share, without the proportional one
    np.testing.assert_allclose(ctrl.feed_forward(k_d), explicit.feed_forward(k_d), atol=1e-15)
    # Off (filter 0), the feed-forward ignores the bend.
    off, _ = _controller(ImprovedController, tip_weight_filter_s=0.0, reference_rate_deg_s=0.0)
    off.update(q_d.copy(), q_d, free, tensions, 0.02)
    off.update(q.copy(), q_d, free, tensions, 0.02)
    np.testing.assert_allclose(off.feed_forward(k_d), free, atol=1e-15)


def test_improved_tip_weight_mode_waits_for_a_held_goal_and_a_clear_load():
    # With the default levels (5 s of a held goal, 2 deg along the weight's bend), a bend while the goal is new, or
    # one inside 2 deg, is the integral's; the same bend after 5 s of holding is a weight.
    q_d = canonical(degrees_to_q([0, 0, 0], [-40, -10, -35]))
    ctrl, cfg = _controller(ImprovedController, reference_rate_deg_s=0.0, tip_weight_filter_s=0.5)
    k_d = to_kappa(q_d)
    _, jac = cfg.geometry.tip_position_and_jacobian_kappa(k_d)
    p = np.linalg.solve(ctrl._locked_stiffness, jac.T @ ctrl.gravity)
    unit = p / np.linalg.norm(p)
    tensions, free = np.full(12, 3.0), ctrl.feed_forward(k_d)

    def bent(deg):
        return from_kappa(k_d + math.radians(deg) * unit.reshape(-1, 2))

    ctrl.update(q_d.copy(), q_d, free, tensions, 0.02)
    for _ in range(10):
        ctrl.update(bent(4.0), q_d, free, tensions, 0.02)  # a new goal: not yet held 5 s
    assert ctrl.tip_weight_N == 0.0
    for _ in range(int(cfg.control.tip_weight_after_s / 0.02) + 1):
        ctrl.update(q_d.copy(), q_d, free, tensions, 0.02)
    ctrl.update(bent(1.5), q_d, free, tensions, 0.02)  # inside the 2 deg that engage it
    assert ctrl.tip_weight_N == 0.0
    ctrl.update(bent(4.0), q_d, free, tensions, 0.02)
    assert ctrl.tip_weight_N > 0.0  # the arm sags along the weight's bend: weight not yet held


def test_improved_tip_weight_mode_lets_a_lasting_error_go_to_the_integral():
    # An error along the weight's bend that the mode does not take away within tip_weight_engaged_max_s
    # (here the arm stuck 4 deg off): it lets go, keeps what it holds, and stays off until the error has been
    # back inside the 2 deg that engage it.
    q_d = canonical(degrees_to_q([0, 0, 0], [-40, -10, -35]))
    ctrl, cfg = _controller(ImprovedController, reference_rate_deg_s=0.0, tip_weight_after_s=0.0,
                            tip_weight_filter_s=0.5)
    k_d = to_kappa(q_d)
    _, jac = cfg.geometry.tip_position_and_jacobian_kappa(k_d)
    p = np.linalg.solve(ctrl._locked_stiffness, jac.T @ ctrl.gravity)
    stuck = from_kappa(k_d + math.radians(4.0) * (p / np.linalg.norm(p)).reshape(-1, 2))
    tensions, free = np.full(12, 3.0), ctrl.feed_forward(k_d)
    ctrl.update(q_d.copy(), q_d, free, tensions, 0.02)
    for _ in range(int(cfg.control.tip_weight_engaged_max_s / 0.02) + 5):
        ctrl.update(stuck.copy(), q_d, free, tensions, 0.02)
    kept = ctrl.tip_weight_N
    assert kept > 0.0 and ctrl._tip_weight_engaged_s is None
    for _ in range(50):
        ctrl.update(stuck.copy(), q_d, free, tensions, 0.02)
    assert ctrl.tip_weight_N == kept and ctrl._tip_weight_engaged_s is None  # not again while it lasts
    ctrl.update(q_d.copy(), q_d, free, tensions, 0.02)  # back inside: re-armed
    ctrl.update(stuck.copy(), q_d, free, tensions, 0.02)
    assert ctrl._tip_weight_engaged_s is not None
