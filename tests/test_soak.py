"""A short seeded soak of the split system (real processes over Zenoh): a handful of faults of different
kinds, every invariant of topside.soak checked and held, the summary files written."""

from __future__ import annotations

import json

import pytest

from topside.soak import FAULTS, INVARIANTS, Soak

pytestmark = [pytest.mark.slow, pytest.mark.system]

KINDS = ["subsea_kill", "imu_nack", "servo_overload", "loadcell_disconnect", "hostile_burst", "subsea_freeze",
         "tendon_break", "topside_restart"]


@pytest.mark.timeout(300)
def test_short_soak_holds_every_invariant(tmp_path):
    soak = Soak(minutes=3.0, seed=7, out=tmp_path, arm_id="soaktest", max_faults=len(KINDS), kinds=KINDS)
    summary = soak.run()

    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["faults_injected"] == summary["faults_injected"]
    assert "| invariant | held | violations |" in (tmp_path / "summary.md").read_text()
    assert summary["faults_injected"]["count"] == len(KINDS)
    assert summary["faults_injected"]["per_kind"] == {k: 1 for k in KINDS}
    assert set(summary["invariants"]) == set(INVARIANTS)
    failed = {k: summary["violation_details"].get(k) for k, v in summary["invariants"].items() if not v["held"]}
    assert not failed, failed
    for kind in KINDS:
        ms = summary["detection_ms"][kind]
        assert ms is not None and ms <= FAULTS[kind].limit_ms, (kind, ms)
    assert summary["recording"]["messages"] > 1000
    assert summary["worst_lease_expiry_ms"] is not None and summary["worst_lease_expiry_ms"] < 2000
