"""The load observer on the lockstep twin: a 300 g tip payload is estimated and announced, landing and leaving;
and the disturbance report carries the curvature-vector and payload keys."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import pcc_plant

from lab.experiments import disturbance, report
from lab.experiments.postures import disturbance_q
from lab.experiments.schedule import Recording
from lab.harness import LockstepSystem
from protocol import keys
from topside.config import TopsideConfig


@pytest.mark.slow
def test_a_300_g_payload_is_estimated_within_15_percent_and_its_landing_and_leaving_are_events():
    # The observer reads the tendons, and the PCC twin's friction band carries part of a payload wherever the law
    # stops the arm: with the tip-weight mode on, the arm is back sooner and its tendons hold 22 N in place of
    # 30-40 N, and the estimate reads 0.23 kg (docs/EXPERIMENTS.md). The observer alone is judged here.
    system = LockstepSystem(TopsideConfig().replace(control={"tip_weight_filter_s": 0.0}), pcc_plant())
    events = []
    system.transport.subscribe(keys.event(system.arm_id), lambda r: events.append(r.message()))
    with system:
        system.run_for(3.0)
        system.goto_config(disturbance_q())
        system.run_for(system.config.load.tare_s + 2.0)  # a payload within tare_s of a new goal is tared away
        assert system.topside.load.estimate.payload_kg < 0.05
        system.sim_command("payload", mass_kg=0.3)
        system.run_for(6.0)
        estimate = system.topside.load.estimate.payload_kg
        landed = [e.text for e in events if e.code == "payload_landed"]
        system.sim_command("payload", mass_kg=0.0)
        system.run_for(6.0)
        left = [e.code for e in events if e.code == "payload_left"]
        after = system.topside.load.estimate.payload_kg
    assert abs(estimate - 0.3) < 0.045, estimate
    assert len(landed) == 1 and " kg at the tip" in landed[0]
    assert left == ["payload_left"] and after < 0.05


def _recording(seed: int) -> Recording:
    """A synthetic trace: the disturbance windows, the arm off by 3 deg of theta1 for 1 s after each event."""
    rng = np.random.default_rng(seed)
    windows = disturbance.windows(6.0, seed, pushes=2)
    t = np.arange(0.0, sum(w.duration_s for w in windows), 0.02)
    spans, start = [], 0.0
    for w in windows:
        spans.append((w.label, start, start + w.duration_s))
        start += w.duration_s
    q_d = np.repeat(disturbance_q()[None], len(t), axis=0)
    q_true = q_d + rng.normal(0.0, 1e-3, q_d.shape)
    payload = np.zeros(len(t))
    for label, s0, _ in spans[1:]:
        q_true[(t >= s0) & (t < s0 + 1.0), 0, 1] += np.radians(3.0)
        if label == "payload 300 g":
            payload[t >= s0 + 0.5] = 0.29
        if label == "release 300 g":
            payload[t >= s0 + 0.5] = 0.0
    return Recording(t_s=t, q=q_true, q_true=q_true, q_d=q_d, tip=np.zeros((len(t), 3)),
                     tip_true=np.zeros((len(t), 3)), windows=spans, payload_kg=payload)


def test_the_disturbance_report_has_the_curvature_vector_and_payload_keys(tmp_path):
    trials = [disturbance.measure(_recording(seed)) for seed in (1, 2)]
    d = disturbance.combine(trials)
    oracle = {"kappa_max_deviation_deg": [1.0, 0.5, 0.2], "max_deviation_deg": [0.0] * 6,
              "kappa_recovery_s": [2.0, None, 0.0], "kappa_residual_deg": [0.3, 0.1, 0.1]}
    disturbance.attach_baselines(d, {"feedforward_oracle": oracle})
    path = report.write_json({"disturbance": d}, tmp_path)
    got = json.loads(path.read_text())["disturbance"]
    for key in ("kappa_max_deviation_deg", "kappa_residual_deg", "kappa_recovery_s", "oracle_kappa_max_deviation_deg"):
        assert len(got[key]) == 3, key
    assert 2.9 < got["kappa_max_deviation_deg"][0] < 3.2
    assert 0.9 < got["kappa_recovery_s"][0] < 1.1
    assert got["kappa_residual_deg"][0] < 0.3
    assert got["push_kappa_recovery_s"] == 0.0  # back within 1 deg when each push ends
    assert abs(got["payload_estimate_error_pct"] - 100.0 * 0.01 / 0.3) < 1e-6
    assert got["oracle_kappa_max_deviation_deg"] == [1.0, 0.5, 0.2]
    assert got["oracle_kappa_recovery_s"] == [2.0, None, 0.0] and got["oracle_kappa_residual_deg"] == [0.3, 0.1, 0.1]
