"""The arm's own motion in the load observer (topside/motion.py): the nominal PCC arm's momentum and drag against
closed forms and finite differences, and against the bead twin's MuJoCo chain swinging free in water."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pcc.geometry import ArmGeometry, from_kappa
from sim.beads.arm import BeadArm
from tests.test_beads_arm import LENGTH_M, SLACK_M, _neutral
from topside.config import ConfigError, NominalModelConfig, TopsideConfig
from topside.motion import MAX_STEP_RAD, ArmMotion
from topside.shape import MASS_POINTS, station_arcs

GEOMETRY = ArmGeometry.paper()
BENT = np.array([[0.5, -0.2], [-0.3, 0.6], [0.4, 0.25]])


def _points(k: np.ndarray) -> np.ndarray:
    """The lumped mass points (n points, 3) from the arcs' own frames (``frames_along``, not the Jacobians)."""
    fractions = (np.arange(MASS_POINTS) + 0.5) / MASS_POINTS
    return GEOMETRY.frames_along(from_kappa(k), fractions)[:, :, :3, 3].reshape(-1, 3)


def test_the_point_jacobians_move_the_points_as_the_arcs_do():
    jac = GEOMETRY.point_jacobians_kappa(BENT, MASS_POINTS)
    h = 1e-6
    for c in range(6):
        step = np.zeros(6)
        step[c] = h
        numeric = (_points(BENT + step.reshape(3, 2)) - _points(BENT - step.reshape(3, 2))) / (2 * h)
        np.testing.assert_allclose(jac[:, :, c], numeric, atol=1e-7)
    straight = GEOMETRY.point_jacobians_kappa(np.zeros((3, 2)), 1)
    assert straight[0, 0, 0] == pytest.approx(0.25 * GEOMETRY.segment_lengths_m[0] / 2)  # f^2 L / 2, f = 1/2
    with pytest.raises(ValueError, match="points must be >= 1"):
        GEOMETRY.point_jacobians_kappa(BENT, 0)


def test_the_momentum_of_a_straight_arm_bending_at_its_base_is_its_points_mass_times_their_lever():
    model = NominalModelConfig()
    motion = ArmMotion(GEOMETRY, model, 0.0)
    water = 1000.0 * math.pi * model.arm_width_m**2 / 4 * GEOMETRY.segment_lengths_m[0]  # 1.006 kg a segment
    assert motion.segment_inertia_kg[0] == pytest.approx(0.18 + water)
    # A unit rate of k_x1: a point at f on segment 1 moves by f^2 L / 2, one beyond it by L/2 plus its distance.
    length, m = GEOMETRY.segment_lengths_m[0], (0.18 + water) / MASS_POINTS
    f = (np.arange(MASS_POINTS) + 0.5) / MASS_POINTS
    levers = np.concatenate([f**2 * length / 2, length / 2 + f * length, length / 2 + length + f * length])
    rate = np.zeros(6)
    rate[0] = 1.0
    momentum, drag = motion.momentum_and_drag(np.zeros((3, 2)), rate)
    assert momentum[0] == pytest.approx(m * np.sum(levers**2))  # 0.686 kg m^2, the module's example
    assert momentum[0] == pytest.approx(0.686, abs=0.001)
    c = 0.5 * 1000.0 * model.drag_coefficient * model.arm_width_m * length / MASS_POINTS
    assert drag[0] == pytest.approx(-c * np.sum(levers**3))  # Morison: |v| v on each point's stretch


def test_the_momentum_is_twice_the_kinetic_energy_and_the_drag_only_takes_power():
    model = NominalModelConfig()
    motion = ArmMotion(GEOMETRY, model, 0.0)
    rate = np.array([0.3, -0.1, 0.2, 0.4, -0.5, 0.1])
    h = 1e-6
    v = (_points(BENT + h * rate.reshape(3, 2)) - _points(BENT - h * rate.reshape(3, 2))) / (2 * h)
    masses = np.repeat(motion.segment_inertia_kg / MASS_POINTS, MASS_POINTS)
    c = np.repeat(0.5 * 1000.0 * model.drag_coefficient * model.arm_width_m * GEOMETRY.segment_lengths_m / MASS_POINTS,
                  MASS_POINTS)
    speed = np.linalg.norm(v, axis=1)
    momentum, drag = motion.momentum_and_drag(BENT, rate)
    assert momentum @ rate == pytest.approx(np.sum(masses * speed**2), rel=1e-6)
    assert drag @ rate == pytest.approx(-np.sum(c * speed**3), rel=1e-6)
    # A payload adds its mass and half its volume of water at the tip.
    with_payload, _ = motion.momentum_and_drag(BENT, rate, payload_kg=0.3)
    _, tip = GEOMETRY.tip_position_and_jacobian_kappa(BENT)
    extra = 0.3 * (1.0 + 0.5 * 1000.0 / model.payload_density_kg_m3)
    assert (with_payload - momentum) @ rate == pytest.approx(extra * np.sum((tip @ rate) ** 2), rel=1e-9)


def test_at_rest_it_takes_nothing_and_a_jump_or_a_dead_estimate_is_not_motion():
    motion = ArmMotion(GEOMETRY, NominalModelConfig(), 0.1)
    np.testing.assert_array_equal(motion.motion_force(BENT, 0.02), np.zeros(6))
    for _ in range(5):
        assert np.max(np.abs(motion.motion_force(BENT, 0.02))) < 1e-12
    jumped = BENT.copy()
    jumped[0, 0] += 2 * MAX_STEP_RAD  # a new zero moves the estimate at once
    np.testing.assert_array_equal(motion.motion_force(jumped, 0.02), np.zeros(6))
    np.testing.assert_array_equal(motion.velocity, np.zeros(6))
    broken = jumped.copy()
    broken[1, 1] = math.nan  # a dead sensor's estimate: nothing, and the next good one starts from rest
    np.testing.assert_array_equal(motion.motion_force(broken, 0.02), np.zeros(6))
    np.testing.assert_array_equal(motion.motion_force(jumped, 0.02), np.zeros(6))
    assert np.all(np.isfinite(motion.motion_force(jumped + 0.01, 0.02)))


def _lowpass(x: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    y = np.empty_like(x)
    y[0] = x[0]
    for i in range(1, len(x)):
        y[i] = y[i - 1] + dt_s / (tau_s + dt_s) * (x[i] - y[i - 1])
    return y


def test_a_free_swing_in_water_is_not_read_as_load():
    # The bead twin's weightless arm, tendons slack, pushed aside and let go: nothing acts on it from outside, but
    # its elastic moment K k swings with it, and a static residual reads that as load. The PCC arm's momentum and
    # drag, with the chain's own masses, width and coefficients, take most of it out, through the observer's
    # 0.4 s low-pass (the chain's faster bead modes, which PCC has no stiffness for, are left to it).
    params = _neutral(joint_damping_Nms_per_rad=0.0)
    arm = BeadArm(params)
    free = arm.rest_length_m + SLACK_M
    arm.add_point_force(LENGTH_M, [3.0 * params.bending_rigidity_Nm2 * 0.05 / LENGTH_M**3, 0.0, 0.0], 0.0, 1e-9)
    arm.settle(free, time_s=0.0)
    arm.clear_point_forces()
    lay = arm.layout
    model = NominalModelConfig(segment_mass_kg=tuple(float(lay.dry_mass_kg[lay.link_segment == i].sum())
                                                     for i in range(3)),
                               arm_width_m=params.bead_width_m, added_mass_coefficient=params.added_mass_coefficient,
                               drag_coefficient=params.drag_coefficient_transverse)
    arcs, _ = station_arcs(GEOMETRY, params.segment_length_m[0] / params.beads_per_segment / 2)  # holster middle
    motion = ArmMotion(arcs, model, 0.1)
    stiffness = np.repeat(params.bending_rigidity_Nm2 / arcs.segment_lengths_m, 2)  # EI / l per bend angle
    dt = 0.02
    elastic, dynamic = [], []
    for i in range(400):
        arm.advance(dt / 2, free, i * dt)
        arm.advance(dt / 2, free, (i + 0.5) * dt)
        k = arm.k
        elastic.append(stiffness * k.reshape(-1))
        dynamic.append(elastic[-1] + motion.motion_force(k, dt))
    static_reading = _lowpass(np.array(elastic), 0.4, dt)[25:, 0::2]  # the bending plane: k_x
    with_motion = _lowpass(np.array(dynamic), 0.4, dt)[25:, 0::2]
    rms_static = np.sqrt(np.mean(static_reading**2, axis=0))
    rms_motion = np.sqrt(np.mean(with_motion**2, axis=0))
    assert rms_static[0] > 0.01  # N m on segment 1: a tenth of what 0.3 kg at the tip puts on it
    np.testing.assert_array_less(rms_motion, 0.35 * rms_static)


def test_the_motion_model_is_configured_and_checked():
    config = TopsideConfig()
    assert config.load.motion and config.model.segment_mass_kg == (0.18, 0.18, 0.18)
    with pytest.raises(ConfigError, match="model: arm_width_m must be > 0"):
        config.replace(model={"arm_width_m": 0.0}).validate()
    with pytest.raises(ConfigError, match="load.velocity_filter_s"):
        config.replace(load={"velocity_filter_s": -1.0}).validate()
    with pytest.raises(ConfigError, match="model.segment_mass_kg"):
        config.replace(model={"segment_mass_kg": (0.1, 0.2)}).validate()
    assert dataclasses.replace(config.load, motion=False).motion is False
