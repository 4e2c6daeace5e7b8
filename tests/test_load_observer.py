"""The load observer's statics, payload split and events, and the improved law's anti-windup (no twin)."""

from __future__ import annotations

import math

import numpy as np

from pcc.geometry import from_kappa, to_kappa
from topside.config import TopsideConfig
from topside.controllers import ImprovedController, degrees_to_q
from topside.estimation import Estimator
from topside.load import G_M_S2, LoadObserver

Q = degrees_to_q([-90, -90, -90], [40, 10, 35])


class _Reporter:
    def __init__(self):
        self.events = []

    def event(self, level, code, text, **_):
        self.events.append((code, text))


def _balanced_tensions(observer, config, q, mass_kg, lever_geometry=None):
    """Tensions that hold ``q`` under the nominal statics with ``mass_kg`` of steel at the tip, plus 5 N each
    (the payload's lever on the arcs of ``lever_geometry``, default the configuration's)."""
    k = to_kappa(q)
    g = np.array([0.0, 0.0, -1.0])
    _, jac = (lever_geometry or config.geometry).tip_position_and_jacobian_kappa(k)
    weight = mass_kg * G_M_S2 * (1.0 - 1000.0 / config.model.payload_density_kg_m3)
    q_ext = observer.weight_forces(k) + jac.T @ (weight * g)
    a = np.array(config.geometry.tendon_jacobian_kappa())
    stiffness = np.repeat(config.model.bending_stiffness_Nm_per_rad, 2)
    return np.linalg.pinv(a.T) @ (q_ext - stiffness * k.reshape(-1)) + 5.0


def test_a_known_payload_in_the_nominal_statics_is_estimated_exactly_with_its_direction():
    config = TopsideConfig()
    observer = LoadObserver(config.geometry, config.model, config.load)
    estimator = Estimator(config.geometry)
    for mass in (0.0, 0.3):
        tensions = _balanced_tensions(observer, config, Q, mass)
        for _ in range(400):
            observer.update(0.0, Q, tensions, estimator, None, 0.02)
        assert math.isclose(observer.estimate.payload_kg, mass, abs_tol=1e-6)
        # (the fit's fade toward a straight arm, UNWEIGHABLE_M, leaves 2e-6 of the weight's 2 N m here)
        assert np.allclose(observer.estimate.disturbance_Nm, 0.0, atol=1e-5)
    assert np.allclose(observer.estimate.direction, [0.0, 0.0, -1.0], atol=1e-6)
    assert observer.state_fields()["payload_kg"] == observer.estimate.payload_kg


def test_the_payload_fit_leans_on_the_coordinates_the_eyelet_friction_cannot_move():
    # Arm-side tensions off by friction anywhere within each line's band (seeded draws): weighted by the bands, the
    # fit reads 300 g closer than the plain least squares where the bands differ between segments (here segment
    # 2's lines grip three times harder than the capstan model's own band at Q says); with no friction error it
    # reads it exactly, and with no band it is the plain fit.
    from topside.capstan import CapstanCompensation

    config = TopsideConfig()
    c = config.load
    capstan = CapstanCompensation(3, 4, c.capstan_friction, c.capstan_wrap_rad, config.model.tendon_stiffness_N_per_m)
    estimator = Estimator(config.geometry)
    exact = _balanced_tensions(LoadObserver(config.geometry, config.model, c), config, Q, 0.3)
    band = capstan.band_N(Q, exact)  # (0 on the lines this pinv balance leaves below 0 N: slack, no friction)

    def read(tensions, friction_band_N):
        observer = LoadObserver(config.geometry, config.model, c)
        observer.update(0.0, Q, tensions, estimator, None, 0.02, friction_band_N=friction_band_N)
        return observer.estimate.payload_kg

    assert math.isclose(read(exact, band), 0.3, abs_tol=1e-6)
    weights = LoadObserver(config.geometry, config.model, c).fit_weights(band)
    assert math.isclose(float(np.mean(weights)), 1.0) and weights.min() < 0.7 and weights.max() > 1.2
    assert np.array_equal(LoadObserver(config.geometry, config.model, c).fit_weights(None), np.ones(6))
    gripping = band.copy()
    gripping[4:8] *= 3.0
    rng = np.random.default_rng(7)
    plain, weighted = [], []
    for _ in range(200):
        tensions = exact + gripping * rng.uniform(-1.0, 1.0, size=band.shape)
        plain.append(read(tensions, None) - 0.3)
        weighted.append(read(tensions, gripping) - 0.3)
    rms_plain, rms_weighted = (float(np.sqrt(np.mean(np.square(e)))) for e in (plain, weighted))
    assert rms_weighted < 0.6 * rms_plain, (rms_weighted, rms_plain)


def test_with_the_imus_short_of_the_segment_ends_the_payloads_lever_is_taken_on_their_arcs():
    # The IMU curvature bends each segment between IMU stations (topside/shape.py): the lever of a tip payload on
    # those coordinates is the stations' arcs', shorter for the first segment, longer for the last.
    import dataclasses

    config = TopsideConfig()
    stations = np.array([0.0278, 0.0278, 0.0])
    lengths = config.geometry.segment_lengths_m - stations + np.concatenate([[0.0], stations[:-1]])
    arcs = dataclasses.replace(config.geometry, segment_lengths_m=lengths)
    on_stations = LoadObserver(config.geometry, config.model, config.load, imu_from_end_m=stations)
    at_the_ends = LoadObserver(config.geometry, config.model, config.load)
    tensions = _balanced_tensions(on_stations, config, Q, 0.3, lever_geometry=arcs)
    estimator = Estimator(config.geometry)
    for observer in (on_stations, at_the_ends):
        observer.update(0.0, Q, tensions, estimator, None, 0.02)
    assert math.isclose(on_stations.estimate.payload_kg, 0.3, abs_tol=1e-6)
    assert at_the_ends.estimate.payload_kg > 0.31  # the arcs' shorter lever read as more weight


def test_the_models_error_at_a_new_goal_is_tared_and_a_payload_is_carried_through_a_move():
    # What the nominal statics read as payload at a held posture (here 0.15 kg, "model error") is taken out once
    # the goal has been held load.tare_s; a payload that then lands is read alone, and one carried into a move
    # stays what it was while the statics at the new posture are tared again.
    config = TopsideConfig()
    reporter = _Reporter()
    observer = LoadObserver(config.geometry, config.model, config.load, reporter)
    estimator = Estimator(config.geometry)
    other = degrees_to_q([0, 0, 0], [20, 10, 5])
    t = 0.0

    def hold(q, mass_kg, seconds, goal=None):
        nonlocal t
        tensions = _balanced_tensions(observer, config, q, mass_kg)
        for _ in range(int(round(seconds / 0.02))):
            t += 0.02
            observer.update(t, q, tensions, estimator, None, 0.02, goal_q=q if goal is None else goal)
        return observer.estimate.payload_kg

    assert hold(Q, 0.15, config.load.tare_s + 2.0) < 1e-6  # the model's error at Q, tared
    assert math.isclose(hold(Q, 0.45, 3.0), 0.3, abs_tol=1e-3)  # 0.3 kg lands
    assert observer.estimate.present
    hold(Q, 0.45, 0.02, goal=other)  # the goal moves before the arm does
    assert math.isclose(hold(other, 0.25, 3.0), 0.3, abs_tol=1e-3)  # carried into the move: what it was
    assert math.isclose(hold(other, 0.25, config.load.tare_s), 0.3, abs_tol=1e-3)  # tared again around it
    assert hold(other, -0.05, 3.0) < 1e-3  # it leaves
    assert [c for c, _ in reporter.events] == ["payload_landed", "payload_left"]


def test_a_straight_arm_cannot_weigh_and_a_noisy_one_does_not_run_away():
    # Straight up under gravity a tip weight bends nothing (J_tip^T g = 0): the residual's noise there is no
    # payload. With the motion model on, the payload's own inertia enters the residual, so a weight read from
    # noise used to feed itself: on the soak's straight calibration posture it ran to 1e6 kg within seconds and
    # every ArmState was refused for it (its schema stops at 1e6).
    config = TopsideConfig()
    reporter = _Reporter()
    observer = LoadObserver(config.geometry, config.model, config.load, reporter)
    estimator = Estimator(config.geometry)
    straight = np.zeros((3, 2))
    tensions = _balanced_tensions(observer, config, straight, 0.0)
    rng = np.random.default_rng(3)
    t, worst = 0.0, 0.0
    for _ in range(3000):  # 60 s; IMU noise of 0.02 deg and 0.05 N per cell
        t += 0.02
        q = from_kappa(rng.normal(scale=math.radians(0.02), size=(3, 2)))
        observer.update(t, q, tensions + rng.normal(scale=0.05, size=12), estimator, None, 0.02)
        worst = max(worst, observer.estimate.payload_kg)
    assert worst < 0.5 * config.load.detect_kg
    assert reporter.events == []
    # Whatever the estimate holds, the state it publishes is finite and within the schema.
    observer.estimate.payload_kg = float("inf")
    observer.estimate.disturbance_Nm[0] = float("nan")
    fields = observer.state_fields()
    assert fields["payload_kg"] == 1e6 and all(math.isfinite(v) for v in fields["load_Nm"])


def test_a_payload_landing_and_leaving_are_events_after_the_confirmation_time():
    config = TopsideConfig()
    reporter = _Reporter()
    observer = LoadObserver(config.geometry, config.model, config.load, reporter)
    estimator = Estimator(config.geometry)
    loaded, empty = (_balanced_tensions(observer, config, Q, m) for m in (0.3, 0.0))
    t = 0.0
    for tensions in (empty, loaded, empty):
        for _ in range(150):
            t += 0.02
            observer.update(t, Q, tensions, estimator, None, 0.02)
    codes = [c for c, _ in reporter.events]
    assert codes == ["payload_landed", "payload_left"]
    assert reporter.events[0][1].startswith("0.30 kg at the tip")
    assert not observer.estimate.present


def test_the_feedforward_holds_the_goal_under_the_payload_through_the_nominal_maps():
    config = TopsideConfig()
    law = ImprovedController(config.geometry, config.control, config.model, config.limits)
    k = to_kappa(Q)
    unloaded = law.feed_forward(k)
    law.set_tip_load(np.array([0.0, 0.0, -2.5]))
    loaded = law.feed_forward(k)
    # The tendons pulling against a downward tip force are shortened, by the stretch of the extra tension.
    a = np.array(config.geometry.tendon_jacobian_kappa())
    _, jac = config.geometry.tip_position_and_jacobian_kappa(k)
    extra_tension = (unloaded - loaded) * config.model.tendon_stiffness_N_per_m
    assert np.allclose(-a.T @ extra_tension, -jac.T @ np.array([0.0, 0.0, -2.5]), atol=1e-6)


def test_the_integral_holds_still_while_a_limit_cuts_the_command():
    config = TopsideConfig()
    law = ImprovedController(config.geometry, config.control, config.model, config.limits)
    q_d = Q.copy()
    q = Q.copy()
    q[0, 1] -= math.radians(5.0)
    l_cmd, tensions = np.zeros(12), np.full(12, 5.0)
    law.note_saturation(np.ones(12, dtype=bool))
    for _ in range(200):
        law.update(q, q_d, l_cmd, tensions, 0.02)
    assert np.allclose(law._integral_k, 0.0)
    law.note_saturation(np.zeros(12, dtype=bool))
    for _ in range(50):
        law.update(q, q_d, l_cmd, tensions, 0.02)
    assert np.linalg.norm(law._integral_k[:2]) > 0.01
