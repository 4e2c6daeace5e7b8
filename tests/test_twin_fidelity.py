"""Fidelity of the twin to the paper: its own control law on the default plant shows the paper's errors.

A minimal copy of the paper's configuration-space law (Section III-B/C) runs in lockstep at 50 Hz:
``delta_l = gamma J_l(q) (q_d - q)`` with the phi error wrapped to the shortest path, and the tension
supervision ``tau < tau_min -> reel in alpha (tau_min - tau)``. Estimation is from the twin's IMU
quaternions after a straight-arm zeroing, with the nominal 90 deg holster yaw.
"""

import math

import numpy as np
import pytest
from conftest import pcc_plant

from pcc.geometry import ArmGeometry, canonical, to_kappa
from pcc.rotations import quaternion_to_rotation, rotation_from_rpy_deg
from sim.twin import Twin

RATE_HZ = 50
GAMMA = 0.05
TAU_MIN_N = 1.0
ALPHA_M_PER_N = 2e-4
NOMINAL = ArmGeometry.paper()
LOAD_CELL_NOMINAL = (0.5, 0.036)  # offset V, gain V/N: the datasheet values the controller assumes
TABLE_I_DEG = [
    ((-90, -90, -90), (0, 40, 5)),
    ((-90, -90, -90), (40, 10, -5)),
    ((-90, -90, -90), (40, 10, 35)),
    ((-90, -90, -90), (40, 10, -40)),
    ((-45, -45, -45), (40, 10, -5)),
    ((-45, -45, -45), (40, 10, 35)),
    ((-45, -45, 0), (40, 10, 35)),
    ((-45, -45, -90), (40, 10, 35)),
]
LOAD_POSTURE_DEG = ((-90, -90, -90), (40, 10, 35))


def _q_deg(posture):
    return canonical(np.radians(np.column_stack(posture)))


class PaperLaw:
    """The paper's law around a twin: zeroing, estimation, delta_l, tension supervision."""

    def __init__(self, twin: Twin):
        self.twin = twin
        rots = quaternion_to_rotation(twin.imu_quaternions())
        self.base = rots[0] @ rotation_from_rpy_deg(0.0, 0.0, 90.0).T
        self.offsets = [np.linalg.inv(r) for r in rots]  # zeroing with the arm straight
        self.command_m = np.zeros(NOMINAL.n_tendons)
        self.n = NOMINAL.n_segments

    def estimate(self) -> np.ndarray:
        rots = quaternion_to_rotation(self.twin.imu_quaternions())
        prev, q = np.eye(3), np.zeros((self.n, 2))
        for i in range(self.n):
            tip = rots[i] @ self.offsets[i]  # world rotation since zeroing
            frame = self.base.T @ tip @ self.base
            rel = prev.T @ frame
            q[i] = (math.atan2(rel[1, 2], rel[0, 2]), math.acos(min(1.0, max(-1.0, rel[2, 2]))))
            prev = frame
        return q

    def cycle(self, q_d: np.ndarray) -> None:
        q = self.estimate()
        dq = q_d - q
        dq[:, 0] = (dq[:, 0] + math.pi) % (2.0 * math.pi) - math.pi
        sigma, r = NOMINAL.tendon_angles_rad, NOMINAL.tendon_radius_m
        delta = np.concatenate(
            [GAMMA * (-r * th * np.sin(sigma - phi) * dq[i, 0] - r * np.cos(sigma - phi) * dq[i, 1])
             for i, (phi, th) in enumerate(q)]
        )
        offset_v, gain = LOAD_CELL_NOMINAL
        tau = (self.twin.load_cell_voltages() - offset_v) / gain
        slack = tau < TAU_MIN_N
        delta[slack] -= ALPHA_M_PER_N * (TAU_MIN_N - tau[slack])  # reel slack tendons in
        self.command_m += delta
        self.twin.set_tendon_payout_m(self.command_m)
        self.twin.step(0.5 / RATE_HZ)
        self.twin.step(0.5 / RATE_HZ)


def _error_deg(twin: Twin, q_d: np.ndarray) -> np.ndarray:
    """Per-segment angle between true and desired bending (curvature-vector distance), deg."""
    return np.degrees(np.linalg.norm(to_kappa(twin.q) - to_kappa(q_d), axis=1))


def test_paper_law_on_table_i_postures_errs_by_a_few_degrees():
    twin = Twin(pcc_plant())
    law = PaperLaw(twin)
    rmse = []
    for posture in TABLE_I_DEG:
        q_d = _q_deg(posture)
        errors = []
        for c in range(20 * RATE_HZ):
            law.cycle(q_d)
            if c >= 15 * RATE_HZ:  # the last 5 s of each window, as in the paper
                errors.append(_error_deg(twin, q_d))
        rmse.append(np.sqrt(np.mean(np.square(errors), axis=0)))
    rmse = np.array(rmse)
    # Not ~0 (a twin on which the law is perfect is too easy), not huge: the paper's "within 5 deg".
    assert rmse.max() < 8.0
    assert np.mean(rmse) > 0.5
    assert rmse.max() > 1.5


def test_300g_tip_load_deviates_about_6_degrees_under_the_paper_law():
    twin = Twin(pcc_plant())
    law = PaperLaw(twin)
    q_d = _q_deg(LOAD_POSTURE_DEG)
    for _ in range(20 * RATE_HZ):
        law.cycle(q_d)
    twin.set_tip_payload(0.3)
    worst = np.zeros(3)
    for _ in range(15 * RATE_HZ):
        law.cycle(q_d)
        worst = np.maximum(worst, np.abs(np.degrees(twin.q[:, 1] - q_d[:, 1])))
    assert 3.0 < worst.max() < 12.0
    assert np.all(np.abs(np.degrees(twin.q[:, 0] - q_d[:, 0])) < 5.0)  # phi barely moves: load in-plane


@pytest.mark.parametrize("posture", [TABLE_I_DEG[2], TABLE_I_DEG[6]])
def test_nominal_tendon_lengths_open_loop_land_off_the_set_point(posture):
    twin = Twin(pcc_plant())
    q_d = _q_deg(posture)
    twin.set_tendon_payout_m((NOMINAL.tendon_lengths(q_d) - NOMINAL.tendon_lengths(np.zeros((3, 2)))).ravel())
    for _ in range(1000):
        twin.step(0.01)
    error = _error_deg(twin, q_d)
    assert error.max() > 3.0
    assert np.linalg.norm(twin.tip_xyz() - NOMINAL.tip(q_d)[:3, 3]) > 0.05
