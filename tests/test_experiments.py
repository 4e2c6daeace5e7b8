"""The experiments: short lockstep runs write complete reports; metrics on closed-form traces; a Zenoh run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import pcc_plant

from lab.experiments import disturbance
from lab.experiments.cli import run
from lab.experiments.schedule import Recording

KEYS = {"experiment", "controller", "plant", "seed", "trials", "dwell_s"}
POSTURE_KEYS = {"index", "phi_d_deg", "theta_d_deg", "rmse_phi_deg", "rmse_theta_deg", "rmse_kappa_deg",
                "rmse_tip_m"}


def _finite(values) -> bool:
    return all(v is None or math.isfinite(v) for v in np.ravel(values))


@pytest.mark.slow
def test_short_lockstep_posture_run_writes_report_and_figures(tmp_path):
    out = tmp_path / "out"
    result = run("posture", "improved", plant=pcc_plant(), plant_name="default", trials=2, dwell_s=7.0, seed=3,
                 out=out, jobs=1, postures=(0, 1), progress=False)
    data = json.loads((out / "report.json").read_text())
    assert KEYS <= set(data) and data["controller"] == "improved" and data["seed"] == 3 and data["trials"] == 2
    assert [p["index"] for p in data["postures"]] == [1, 2]
    for p in data["postures"]:
        assert POSTURE_KEYS <= set(p)
        assert len(p["rmse_phi_deg"]) == len(p["rmse_theta_deg"]) == len(p["rmse_kappa_deg"]) == 3
        assert _finite(p["rmse_phi_deg"]) and _finite(p["rmse_theta_deg"]) and _finite(p["rmse_kappa_deg"])
        assert all(v is not None for v in p["rmse_theta_deg"] + p["rmse_kappa_deg"])
        assert math.isfinite(p["rmse_tip_m"]) and p["rmse_tip_m"] < 0.2
        for theta_d, phi_rmse in zip(p["theta_d_deg"], p["rmse_phi_deg"], strict=True):
            assert (phi_rmse is None) == (abs(theta_d) < 5.0)
    # Posture 1 has theta_d = 0 on segment 1: phi null there only.
    assert data["postures"][0]["rmse_phi_deg"][0] is None and data["postures"][0]["rmse_phi_deg"][2] is not None
    assert (out / "report.md").read_text().startswith("# Experiments on the twin")
    # The report names the twin's mechanics and explains the differences for that twin, not another's.
    assert data["plant_model"] == "pcc" and "The twin is PCC by construction" in (out / "report.md").read_text()
    # The machine's speed beside the wall time: a bare loop of 10^6 additions is 10 ms to 2 s anywhere.
    assert 0.01 < data["machine_yardstick_s"] < 2.0
    assert "a bare Python loop of 10^6 additions took" in (out / "report.md").read_text()
    for name in ("posture_improved.png", "posture_rmse.png"):
        assert (out / name).stat().st_size > 10_000
    assert result["figures"]


@pytest.mark.slow
def test_short_task_run_covers_both_controllers(tmp_path):
    out = tmp_path / "td"
    run("task", "both", plant=pcc_plant(), plant_name="default", trials=1, dwell_s=7.0, seed=0, out=out, jobs=2,
        targets=2, progress=False)
    data = json.loads((out / "report.json").read_text())
    assert [r["controller"] for r in data["runs"]] == ["paper", "improved"]
    for r in data["runs"]:
        assert set(r["task"]["rmse_m"]) == {"x", "y", "z"} and len(r["task"]["targets"]) == 2
        assert all(0.0 <= v < 0.3 for v in r["task"]["rmse_m"].values())


@pytest.mark.slow
def test_short_disturbance_run_reports_the_baselines_and_the_slip_quantum(tmp_path, monkeypatch):
    # The baselines' holds shortened (they run in this process, jobs=1): what is asserted below holds after
    # 8-10 s of settling (measured: oracle 6.0 deg against the locked arm's 12.0 deg); the experiment's own
    # 20 and 25 s are for its figures.
    monkeypatch.setattr(disturbance, "LOCKED_SETTLE_S", 8.0)
    monkeypatch.setattr(disturbance, "ORACLE_HOLD_S", 10.0)
    out = tmp_path / "dist"
    run("disturbance", "improved", plant=pcc_plant(), plant_name="default", trials=1, dwell_s=18.0, seed=0, out=out,
        jobs=1, progress=False)
    d = json.loads((out / "report.json").read_text())["disturbance"]
    assert len(d["max_deviation_deg"]) == len(d["recovery_s"]) == len(d["residual_deg"]) == 6
    assert _finite(d["max_deviation_deg"]) and _finite(d["residual_deg"])
    assert max(d["max_deviation_deg"]) > 0.0
    assert (out / "disturbance_improved.png").exists()
    # The arm's own sag with the motors locked bounds any controller: after one control period it has
    # begun, it only grows over the watch, and the controlled arm never sags further than the locked one.
    locked = d["locked_motors"]
    first, worst = locked["deviation_after_one_control_period_deg"], locked["max_deviation_deg"]
    assert max(first) > 1.0 and all(w >= f for w, f in zip(worst, first, strict=True))
    assert max(d["max_deviation_deg"]) <= max(worst) + 0.5
    assert "motors locked" in (out / "report.md").read_text()
    # Servos sent to the loaded goals at the instant the load lands do better than locked ones, never worse.
    oracle = d["feedforward_oracle"]["max_deviation_deg"]
    assert max(oracle) < max(worst) and "feed-forward oracle" in (out / "report.md").read_text()
    # ... watched for one phase of the run (18 s / 3 = 6 s), its recovery and residual beside the law's.
    assert d["feedforward_oracle"]["watch_s"] == 6.0
    assert len(d["oracle_kappa_recovery_s"]) == len(d["oracle_kappa_residual_deg"]) == 3
    assert _finite(d["oracle_kappa_residual_deg"]) and "oracle, recovery to 1 deg" in (out / "report.md").read_text()
    # The payload loads the proximal tendons, and their friction with them: the stick-slip jump of segments 1
    # and 2 grows under it (segment 3 carries little of it). As phi at theta_d = 10 deg, segment 2's is large.
    quantum = d["feedforward_oracle"]["slip_quantum_deg"]
    assert all(quantum["loaded"][i] > 1.5 * quantum["unloaded"][i] for i in (0, 1))
    assert quantum["loaded_as_phi"][1] == pytest.approx(quantum["loaded"][1] / 10.0 * 57.29578, rel=1e-6)
    assert "positioning resolution" in (out / "report.md").read_text()
    # The same pushes with the servos held (the goals untouched throughout): the arm's own recovery after each,
    # beside the law's. A 1-2 N push bends the held arm well past the 1 deg band.
    pushes = d["locked_pushes"]
    assert not pushes["servo_goals_moved"] and pushes["watch_s"] == 6.0
    assert len(pushes["kappa_recovery_s"]) == 1 and len(pushes["kappa_recovery_s"][0]) == 4
    assert all(len(row) == 3 for row in pushes["kappa_recovery_s"][0])
    assert max(pushes["kappa_max_deviation_deg"]) > 1.0
    assert d["locked_push_kappa_recovery_s"] == pushes["push_kappa_recovery_s"]
    assert d["locked_push_kappa_recovery_s"] is None or d["locked_push_kappa_recovery_s"] > 0.0
    assert "the same pushes with the servos held" in (out / "report.md").read_text()


def _synthetic(err_deg_of_t) -> Recording:
    t = np.arange(0.0, 20.0, 0.02)
    q_d = np.tile(np.radians([[-90.0, 40.0], [-90.0, 10.0], [-90.0, 35.0]]), (len(t), 1, 1))
    q_true = q_d.copy()
    q_true[:, 0, 1] += np.radians(err_deg_of_t(t))
    z = np.zeros((len(t), 3))
    return Recording(t_s=t, q=q_true, q_true=q_true, q_d=q_d, tip=z, tip_true=z,
                     windows=[("settle", 0.0, 10.0), ("payload 300 g", 10.0, 20.0)])


@pytest.mark.slow
def test_an_experiment_runs_the_topside_configuration_it_is_given(tmp_path):
    # The same posture with the law's feedback switched off by the file (feed-forward only): the arm stops
    # where the nominal model puts it, far from the goal; the report names the file.
    toml = tmp_path / "topside.toml"
    toml.write_text("[control]\nkp = 0.0\nki_per_s = 0.0\nkd_s = 0.0\n")
    rmse = {}
    for name, config_file in (("default", None), ("feed-forward only", toml)):
        out = tmp_path / name
        run("posture", "improved", plant=pcc_plant(), plant_name="default", trials=1, dwell_s=7.0, seed=3, out=out,
            jobs=1, postures=(2,), progress=False, config_file=config_file)
        data = json.loads((out / "report.json").read_text())
        assert data.get("topside_config") == (None if config_file is None else str(toml.resolve()))
        rmse[name] = max(data["postures"][0]["rmse_kappa_deg"])
    assert rmse["feed-forward only"] > 3 * rmse["default"]
    assert f"topside configuration: `{toml.resolve()}`" in (tmp_path / "feed-forward only" / "report.md").read_text()


def _experiment_command(argv: list[str]) -> int:
    """``topside experiment ARGV`` as the CLI parses and runs it; its exit code."""
    import argparse

    from lab.experiments.cli import add_experiment_arguments, run_experiment_command

    parser = argparse.ArgumentParser()
    parser.add_argument("-v", "--verbose", action="count", default=0)
    add_experiment_arguments(parser)
    return run_experiment_command(parser.parse_args(argv))


def test_a_bad_topside_configuration_is_refused_naming_the_key(tmp_path, capsys):
    toml = tmp_path / "bad.toml"
    toml.write_text('[control]\ntension_balance = "equal"\n')
    assert _experiment_command(["posture", "--config", str(toml), "--out", str(tmp_path / "out")]) == 2
    assert "control.tension_balance" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_disturbance_metrics_on_a_closed_form_trace():
    # theta1 jumps to 3 deg at t = 10 s and decays as 3 exp(-(t - 10)): back within 1 deg after ln 3 s.
    rec = _synthetic(lambda t: np.where(t >= 10.0, 3.0 * np.exp(-(t - 10.0)), 0.0))
    d = disturbance.measure(rec)
    assert d["variables"][1] == "theta1"
    assert d["max_deviation_deg"][1] == pytest.approx(3.0, abs=1e-6)
    assert d["recovery_s"][1] == pytest.approx(math.log(3.0), abs=0.03)
    assert d["recovery_s"][0] == 0.0 and d["max_deviation_deg"][0] == pytest.approx(0.0, abs=1e-9)
    assert d["residual_deg"][1] < 0.05


def test_disturbance_metrics_report_no_recovery_when_the_error_stays():
    rec = _synthetic(lambda t: np.where(t >= 10.0, 2.0, 0.0))
    d = disturbance.measure(rec)
    assert d["recovery_s"][1] is None
    assert d["residual_deg"][1] == pytest.approx(2.0, abs=1e-6)


@pytest.mark.slow
def test_short_zenoh_posture_experiment_on_real_processes(tmp_path):
    out = tmp_path / "z"
    run("posture", "improved", plant=pcc_plant(), plant_name="default", trials=1, dwell_s=7.0, seed=0, out=out,
        zenoh=True, postures=(2,), progress=False)
    data = json.loads((out / "report.json").read_text())
    assert "zenoh" in data["runner"]
    (p,) = data["postures"]
    assert p["index"] == 3 and _finite(p["rmse_theta_deg"]) and all(v is not None for v in p["rmse_phi_deg"])
    assert max(p["rmse_theta_deg"]) < 10.0
    assert (out / "posture_improved.png").exists()


@pytest.mark.long
def test_the_zenoh_driver_calibrates_the_arm_before_the_windows_when_asked():
    # `topside experiment --zenoh --calibrate`: the real topside process drives its calibration postures (real
    # time, 80-180 s) and the driver waits for the fit's event.
    from lab.experiments.runner_zenoh import ZenohDriver

    with ZenohDriver("improved", pcc_plant(), calibrate=True) as driver:
        assert driver.calibration["event"] == "calibrated", driver.calibration
        assert "statics residual" in driver.calibration["text"]
        assert driver.latest.mode == "ACTIVE"


def test_a_bead_twin_report_does_not_call_its_twin_pcc():
    from lab.experiments.report import _differences

    beads = "\n".join(_differences("beads"))
    assert "PCC by construction" not in beads and "bead chain in MuJoCo" in beads
    assert "PCC by construction" in "\n".join(_differences("pcc"))


def test_the_ablation_variants_each_switch_off_one_effect():
    from lab.experiments.ablation import variants
    from sim.beads.arm_model import arm_design
    from sim.beads.from_plant import params_from_plant
    from sim.plant import Plant

    plant = Plant()
    vs = {v.name: v.plant for v in variants(plant)}
    assert list(vs) == ["no_wet_weight", "no_bead_friction", "no_drag", "pcc_shape"]

    def wet_N(p):
        params = params_from_plant(p)
        _, layout = arm_design(params)
        return 9.80665 * float(layout.dry_mass_kg.sum() - params.water_density_kg_m3 * layout.volume_m3.sum())

    # The default arm weighs about 1.2 N in water; neutrally buoyant, nothing (to rounding).
    assert wet_N(plant) > 0.5 and abs(wet_N(vs["no_wet_weight"])) < 1e-9
    assert vs["no_bead_friction"].beads.tendon_friction_coefficient == 0.0
    assert vs["no_drag"].beads.drag_coefficient_transverse == vs["no_drag"].beads.drag_coefficient_axial == 0.0
    assert vs["pcc_shape"].model == "pcc" and vs["pcc_shape"].beads == plant.beads
    # Everything else is the plant's own.
    for name, p in vs.items():
        assert p.geometry == plant.geometry and p.imu == plant.imu and p.servo == plant.servo, name
    with pytest.raises(ValueError, match="bead plant"):
        variants(pcc_plant())


@pytest.mark.slow
def test_an_ablated_run_reports_each_effect_beside_the_plant(tmp_path):
    from sim.plant import Plant

    out = tmp_path / "abl"
    run("posture", "paper", plant=Plant(), plant_name="default", trials=1, dwell_s=6.0, seed=0, out=out, jobs=2,
        postures=(0,), progress=False, ablate=True)
    data = json.loads((out / "report.json").read_text())
    names = [v["name"] for v in data["ablation"]["variants"]]
    assert names == ["no_wet_weight", "no_bead_friction", "no_drag", "pcc_shape"]
    for name in names:
        sub = json.loads((out / "ablation" / name / "report.json").read_text())
        assert sub["plant_model"] == ("pcc" if name == "pcc_shape" else "beads")
        assert data["ablation"]["variants"][names.index(name)]["headline"]["paper"]["posture_worst"] == \
            sub["posture_worst"]
    md = (out / "report.md").read_text()
    assert "## Each effect switched off in turn" in md
    assert "without the arm's wet weight (gravity's net effect) (`no_wet_weight`): Table I worst" in md


def test_ablate_refuses_a_pcc_plant_in_one_line(tmp_path, capsys):
    plant = tmp_path / "pcc.toml"
    plant.write_text('model = "pcc"\n')
    assert _experiment_command(["posture", "--plant", str(plant), "--ablate", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--ablate needs a bead plant" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_the_zenoh_runs_topside_is_told_how_the_twin_is_built_and_keeps_every_key_of_its_file(tmp_path):
    import tomllib

    from lab.experiments.runner_zenoh import operator_config_file
    from sim.plant import Plant
    from topside.config import load_config

    toml = tmp_path / "mine.toml"
    toml.write_text('arm_id = "a7"\n\n[control]\nkd_s = 0.45\n\n[shape]\nprior_uncertainty = 0.2\n')
    pcc = load_config(operator_config_file(toml, pcc_plant(), tmp_path))
    assert (pcc.arm_id, pcc.control.kd_s, pcc.shape.prior_uncertainty) == ("a7", 0.45, 0.2)
    assert pcc.shape.model == "pcc" and pcc.shape.imu_from_end_m == (0.0, 0.0, 0.0)
    beads = Plant()
    half_link = 0.5 * beads.geometry.segment_length_m[0] / beads.beads.links_per_segment
    written = operator_config_file(None, beads, tmp_path)
    assert load_config(written).shape.imu_from_end_m == pytest.approx((half_link, half_link, 0.0))
    assert set(tomllib.loads(written.read_text())) == {"shape"}


@pytest.mark.slow
def test_the_baselines_of_a_calibrated_run_hold_with_the_calibrated_model():
    # A calibrated run's law holds the goal with the fitted model; its bounds must too, or they bound another arm.
    system, q_d = disturbance.held_system(pcc_plant(), "improved", calibrate=True)
    with system:
        tracker = system.topside.commands.model
        assert tracker.result is not None and "failed" not in tracker.result, tracker.result
        nominal = system.config.model.bending_stiffness_Nm_per_rad
        assert tuple(tracker.model.bending_stiffness_Nm_per_rad) != tuple(nominal)  # the fit is in force
        assert system.topside.safety.mode == "ACTIVE"
        assert float(np.degrees(np.abs(system.twin.q - q_d)).max()) < 5.0
