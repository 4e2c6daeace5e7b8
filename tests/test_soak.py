"""A short seeded soak of the split system (real processes over Zenoh): a handful of faults of different
kinds, every invariant of lab.soak checked and held, the summary files written."""

from __future__ import annotations

import json

import pytest

from lab.soak import FAULTS, INVARIANTS, Soak, thresholds

# solo: its invariants include best-effort stream drops, which a second test worker's load can cause.
pytestmark = [pytest.mark.slow, pytest.mark.system, pytest.mark.solo]

KINDS = ["subsea_kill", "imu_nack", "servo_overload", "loadcell_disconnect", "hostile_burst", "subsea_freeze",
         "tendon_break", "topside_restart"]


# long: about 3 minutes of real processes (the calibration 2.5 of them); make test-long (and CI after make test)
# runs it.
@pytest.mark.long
@pytest.mark.timeout(600)
def test_short_calibrated_soak_holds_every_invariant(tmp_path):
    soak = Soak(minutes=3.0, seed=7, out=tmp_path, arm_id="soaktest", max_faults=len(KINDS), kinds=KINDS,
                calibrate=True)
    summary = soak.run()

    # Calibrated first, as an operator does: the compass swings answered, the fit saved beside the zero (where the
    # restarted topside of the topside_restart fault takes it back from), the minutes counted after it.
    assert summary["calibration"]["event"] == "calibrated", summary["calibration"]
    assert (tmp_path / "processes" / "calibration.json.model.json").exists()
    assert "Calibrated first" in (tmp_path / "summary.md").read_text()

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
    # Both tip estimates are judged against the twin's truth; on the bead twin the shape estimate (the one the
    # improved law controls) is the nearer one.
    estimates = summary["estimate_tip_error_mm"]
    assert set(estimates) == {"shape", "pcc"}
    assert estimates["shape"]["samples"] > 10
    assert estimates["shape"]["p50"] < estimates["pcc"]["p50"], estimates
    assert "Tip estimate (PCC)" in (tmp_path / "summary.md").read_text()


def test_a_soak_runs_the_topside_with_the_configuration_it_is_given(tmp_path):
    toml = tmp_path / "topside.toml"
    toml.write_text('[control]\ntension_balance = "least_tension"\n[limits]\ntau_warn_N = 100.0\ntau_max_N = 120.0\n')
    soak = Soak(minutes=1.0, seed=1, out=tmp_path / "out", config_file=toml)
    assert soak.config.control.tension_balance == "least_tension"
    args = soak.topside_args(tmp_path / "calibration.json")
    assert args[args.index("--config") + 1] == str(toml.resolve())
    assert thresholds(soak.config)["tau_max_N"] == 120.0  # the checker holds the topside to its own limits
    default = Soak(minutes=1.0, seed=1, out=tmp_path / "out2")
    assert "--config" not in default.topside_args(tmp_path / "calibration.json")
    assert thresholds(default.config)["tau_max_N"] == default.config.limits.tau_max_N


def test_a_soak_on_a_plant_file_that_does_not_load_stops_with_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    topside = Path(sys.executable).with_name("topside")
    proc = subprocess.run([str(topside), "soak", "--minutes", "0.1", "--plant", str(tmp_path / "none.toml"),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        f"topside soak: --plant: {tmp_path / 'none.toml'}: cannot read plant file: [Errno 2] No such file or "
        f"directory: '{tmp_path / 'none.toml'}'"]
    assert not (tmp_path / "out").exists()  # nothing started
    soak = Soak(minutes=1.0, seed=1, out=tmp_path / "out2", plant_file="deploy/plants/beads.toml")
    assert soak.plant_file is not None and soak.plant_file.is_absolute() and soak.plant_file.name == "beads.toml"
