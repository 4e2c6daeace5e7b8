"""report.json (the schema external checks read, plus detail) and report.md (tables beside the paper's figures)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from lab.experiments import ablation, disturbance, posture, task

PAPER = {
    "posture_deg": 5.0, "posture_spread_deg": (1.0, 2.0), "task_rmse_m": {"y": 0.026, "z": 0.015},
    "disturbance_max_deviation_deg": 6.0,
}
TARGETS = {"default": {"worst_deg": 1.0, "task_m": 0.005, "deviation_300g_deg": 2.0, "residual_deg": 0.5,
                       "ratio": 3.0},
           "hard": {"worst_deg": 3.0, "task_m": 0.015}}


def controller_report(results: list, controller: str, header: dict) -> dict:
    """One controller's object: the issue's keys, then more detail."""
    out = {**header, "controller": controller}
    by_exp: dict[str, list] = {}
    for r in results:
        if r.spec.controller == controller:
            by_exp.setdefault(r.spec.experiment, []).append(r)
    for exp, rs in by_exp.items():
        rs.sort(key=lambda r: r.spec.trial)
        metrics = [r.metrics for r in rs]
        if exp == "posture":
            out["postures"] = posture.combine(metrics)
            out["posture_worst"] = posture.worst(out["postures"])
            out["posture_mean_rmse_deg"] = _mean_rmse(out["postures"])
            out["posture_within_paper"] = posture.within(out["postures"], PAPER["posture_deg"])
        elif exp == "task":
            out["task"] = task.combine(metrics)
        elif exp == "disturbance":
            out["disturbance"] = disturbance.combine(metrics)
    return out


def _mean_rmse(rows: list[dict]) -> float:
    vals = [v for r in rows for k in ("rmse_phi_deg", "rmse_theta_deg") for v in r[k] if v is not None]
    return sum(vals) / len(vals)


def comparison(runs: dict[str, dict]) -> dict:
    """Ratios paper / improved of the headline figures (> 1: the improved controller is better)."""
    p, i = runs.get("paper"), runs.get("improved")
    if not p or not i:
        return {}
    out = {}
    if "postures" in p and "postures" in i:
        out["posture_mean_rmse_ratio"] = _ratio(p["posture_mean_rmse_deg"], i["posture_mean_rmse_deg"])
        out["posture_worst_rmse_ratio"] = _ratio(p["posture_worst"]["value_deg"], i["posture_worst"]["value_deg"])
    if "task" in p and "task" in i:
        out["task_rmse_ratio"] = {a: _ratio(p["task"]["rmse_m"][a], i["task"]["rmse_m"][a]) for a in "xyz"}
    if "disturbance" in p and "disturbance" in i:
        out["disturbance_max_deviation_ratio"] = _ratio(max(p["disturbance"]["max_deviation_deg"]),
                                                        max(i["disturbance"]["max_deviation_deg"]))
    return out


def _ratio(a: float, b: float) -> float | None:
    return a / b if b and math.isfinite(a / b) else None


def write_json(report: dict, out_dir: Path) -> Path:
    path = out_dir / "report.json"
    path.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    return path


# -- markdown --------------------------------------------------------------------------------------------
def _f(v, digits: int = 2, scale: float = 1.0) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f}"


def _pm(v, s, digits: int = 2, scale: float = 1.0) -> str:
    if v is None:
        return "-"
    return f"{v * scale:.{digits}f} ± {s * scale:.{digits}f}" if s is not None else _f(v, digits, scale)


def markdown(report: dict, figures: list[Path], wall_s: float | None) -> str:
    runs = report["runs"] if "runs" in report else [report]
    lines = [f"# Experiments on the twin: {report['experiment']}", "",
             f"- plant: `{report['plant']}`, seed {report['seed']} (trial k runs the twin with plant seed "
             f"{report['seed']} + k, and draws its pushes from the same number), {report['trials']} trial(s), "
             f"dwell {report['dwell_s']:g} s per set-point, {report['runner']}",
             *([f"- topside configuration: `{report['topside_config']}`"] if report.get("topside_config") else []),
             *(["- before the windows: " + " then ".join(
                 step for step, done in (("the arm zeroed with the vehicle level, then tilted to the plant's "
                                          "attitude (the default on a tilted plant)", report.get("zeroed_level")),
                                         ("`topside calibrate` (`--calibrate`)", report.get("calibrated"))) if done)]
               if report.get("zeroed_level") or report.get("calibrated") else []),
             "- **Errors are measured on the twin's truth** (`q_true`, the simulated arm's own configuration) "
             "against the goal `q_d`; the IMU estimate's error (`q` against `q_d`, and the PCC tip against the "
             "true tip) is given beside it. Steady state = the last 5 s of each window (as in the paper). "
             "phi errors are blank where |theta_d| < 5 deg (phi is undefined on a straight segment); the "
             "curvature-vector error |k - k_d| (k = theta (cos phi, sin phi)) is given everywhere.",
             "- Posture figures are the mean over trials ± the standard deviation over trials (the paper's "
             "'spread').", ""]
    if wall_s is not None:
        yardstick = report.get("machine_yardstick_s")
        speed = (f" (this machine, just before: a bare Python loop of 10^6 additions took {yardstick * 1e3:.0f} ms)"
                 if yardstick is not None else "")
        lines += [f"Wall time: {wall_s:.0f} s{speed}.", ""]
    for run in runs:
        lines += _run_markdown(run)
    if "comparison" in report and report["comparison"]:
        c = report["comparison"]
        lines += ["## Paper controller / improved controller", "",
                  "| figure | ratio (paper / improved) |", "|---|---|"]
        for k, v in c.items():
            if isinstance(v, dict):
                v = ", ".join(f"{a} {_f(x, 1)}" for a, x in v.items())
            else:
                v = _f(v, 1)
            lines.append(f"| {k} | {v} |")
        lines.append("")
    if report.get("ablation"):
        lines += ablation.markdown(report["ablation"])
    lines += ["## Figures", ""] + [f"- `{p.name}`" for p in figures] + [""]
    lines += _differences(report.get("plant_model", "pcc"))
    return "\n".join(lines)


def _run_markdown(run: dict) -> list[str]:
    c = run["controller"]
    lines = [f"## Controller `{c}`", ""]
    if "postures" in run:
        lines += ["### Posture tracking (Table I), RMSE in degrees, twin truth vs goal", "",
                  "Paper (Fig. 8): within ~5 deg for almost all postures and segments (phi3 larger in postures "
                  "7-8), ~1-2 deg spread between trials.", "",
                  "| posture | phi_d | theta_d | phi1 | phi2 | phi3 | theta1 | theta2 | theta3 | kappa (worst seg) "
                  "| tip (mm) | estimate theta (worst seg) | PCC tip vs truth (mm) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in run["postures"]:
            s = r["spread"]
            phis = [_pm(v, e) for v, e in zip(r["rmse_phi_deg"], s["rmse_phi_deg"], strict=True)]
            thetas = [_pm(v, e) for v, e in zip(r["rmse_theta_deg"], s["rmse_theta_deg"], strict=True)]
            est = r["estimate"]
            lines.append(f"| {r['index']} | {_angles(r['phi_d_deg'])} | {_angles(r['theta_d_deg'])} | "
                         + " | ".join(phis + thetas)
                         + f" | {_f(max(r['rmse_kappa_deg']))} | {_f(r['rmse_tip_m'], 1, 1e3)} | "
                         f"{_f(max(est['rmse_theta_deg']))} | {_f(est['rmse_tip_vs_truth_m'], 1, 1e3)} |")
        w = run["posture_worst"]
        n = run.get("posture_within_paper") or posture.within(run["postures"], PAPER["posture_deg"])
        lines += ["", f"Worst: {w['variable']}{w['segment']} in posture {w['posture']}: {w['value_deg']:.2f} deg; "
                  f"mean over all postures, segments and variables {run['posture_mean_rmse_deg']:.2f} deg; "
                  f"{n['count']} of {n['of']} postures and segments within {n['limit_deg']:g} deg (theta, and phi "
                  "where defined).", ""]
    if "task" in run:
        t = run["task"]
        lines += ["### Task-space tracking, RMSE of the true tip against the target (mm)", "",
                  "| | x | y | z |", "|---|---|---|---|",
                  f"| paper (Fig. 9, average over set-points) | - | {PAPER['task_rmse_m']['y'] * 1e3:.0f} | "
                  f"{PAPER['task_rmse_m']['z'] * 1e3:.0f} |",
                  "| ours, pooled over all steady-state samples | "
                  + " | ".join(_pm(t["rmse_m"][a], t["spread_m"][a], 1, 1e3) for a in "xyz") + " |",
                  "| ours, average of per-target RMSE (paper's measure) | "
                  + " | ".join(_f(t["rmse_mean_over_targets_m"][a], 1, 1e3) for a in "xyz") + " |",
                  "| PCC estimate vs true tip (pooled) | "
                  + " | ".join(_f(t["estimate_vs_truth_rmse_m"][a], 1, 1e3) for a in "xyz") + " |",
                  "| shape (rod) estimate vs true tip (pooled) | "
                  + " | ".join(_f(t.get("shape_estimate_vs_truth_rmse_m", {}).get(a), 1, 1e3) for a in "xyz")
                  + " |", "",
                  "| target | x, y, z (m) | RMSE x | y | z (mm) |", "|---|---|---|---|---|"]
        for p in t["per_target"]:
            lines.append(f"| {p['label']} | {', '.join(f'{v:.3f}' for v in p['target_m'])} | "
                         + " | ".join(_pm(p["rmse_m"][a], p["spread_m"][a], 1, 1e3) for a in "xyz") + " |")
        lines.append("")
    if "disturbance" in run:
        d = run["disturbance"]
        names = d["variables"]
        lines += ["### Disturbance mitigation (q_d = (-90, 40, -90, 10, -90, 35) deg)", "",
                  f"Paper (Fig. 10): deviation up to ~{PAPER['disturbance_max_deviation_deg']:.0f} deg under the "
                  "payloads, theta1 and theta3 not fully corrected.", "",
                  "Headline (worst over the 300 g attach and release phases and over trials):", "",
                  "| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|",
                  "| max deviation (deg) | " + " | ".join(_f(v) for v in d["max_deviation_deg"]) + " |",
                  "| recovery to 1 deg (s) | " + " | ".join("never" if v is None else _f(v, 1)
                                                            for v in d["recovery_s"]) + " |",
                  "| residual, RMS of last 5 s (deg) | " + " | ".join(_f(v) for v in d["residual_deg"]) + " |", ""]
        if "kappa_max_deviation_deg" in d:
            segs = [f"segment {i + 1}" for i in range(len(d["kappa_max_deviation_deg"]))]
            oracle_k = d.get("oracle_kappa_max_deviation_deg")
            held = (d.get("feedforward_oracle") or {}).get("hold_mode", "ACTIVE")
            oracle_note = "" if held == "ACTIVE" else f", no bound: its hold ended in {held}"
            lines += ["The same on the curvature vector, |k - k_d| per segment (phi is ill-conditioned where theta_d "
                      "is small):", "",
                      "| curvature vector | " + " | ".join(segs) + " |", "|---" * (len(segs) + 1) + "|",
                      "| max deviation (deg) | " + " | ".join(_f(v) for v in d["kappa_max_deviation_deg"]) + " |",
                      "| recovery to 1 deg (s) | " + " | ".join("never" if v is None else _f(v, 1)
                                                              for v in d["kappa_recovery_s"]) + " |",
                      "| residual, RMS of last 5 s (deg) | " + " | ".join(_f(v) for v in d["kappa_residual_deg"])
                      + " |",
                      *([f"| feed-forward oracle, max deviation (deg){oracle_note} | "
                         + " | ".join(_f(v) for v in oracle_k) + " |"] if oracle_k else []),
                      *([f"| feed-forward oracle, recovery to 1 deg (s){oracle_note} | "
                         + " | ".join("never" if v is None else _f(v, 1) for v in d["oracle_kappa_recovery_s"]) + " |",
                         f"| feed-forward oracle, residual (deg){oracle_note} | "
                         + " | ".join(_f(v) for v in d["oracle_kappa_residual_deg"]) + " |"]
                        if d.get("oracle_kappa_recovery_s") else []), "",
                      "After the pushes (from each push's end), worst over pushes and segments: recovery to 1 deg "
                      + ("never" if d.get("push_kappa_recovery_s") is None else f"{d['push_kappa_recovery_s']:.1f} s")
                      + ("" if "locked_push_kappa_recovery_s" not in d else
                         "; the same pushes with the servos held (topside stopped), the arm's own: "
                         + ("never" if d["locked_push_kappa_recovery_s"] is None
                            else f"{d['locked_push_kappa_recovery_s']:.1f} s"))
                      + ". The topside's payload estimate 2 s after the 300 g lands: "
                      + ("not recorded" if d.get("payload_estimate_error_pct") is None
                         else f"{d['payload_estimate_error_pct']:.1f} % off 300 g (worst trial)")
                      + "; 2 s after its release: "
                      + ("not recorded" if d.get("payload_release_estimate_kg") is None
                         else f"{d['payload_release_estimate_kg']:.3f} kg (worst trial)") + ".", ""]
        locked = d.get("locked_motors")
        if locked:
            period_ms = locked["control_period_s"] * 1e3
            lines += ["The same 300 g on the same plant with the motors locked (topside stopped, every servo "
                      "holding its goal): the arm's own sag. By the end of the first control period "
                      f"({period_ms:.0f} ms) the arm has bent this far before a command computed from the load "
                      "can reach a servo; on the quasi-static twin (`mechanics.inertia = false`, no inertia) "
                      "that is most of the sag, with inertia (`deploy/plants/inertial.toml`) a small part of it:",
                      "",
                      "| motors locked | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
            for ms, values in locked["deviation_at_ms"].items():
                lines.append(f"| after {ms} ms (deg) | " + " | ".join(_f(v) for v in values) + " |")
            lines += ["| max over 1 s (deg) | " + " | ".join(_f(v) for v in locked["max_deviation_deg"]) + " |", ""]
        oracle = d.get("feedforward_oracle")
        if oracle:
            lines += ["The best these servos can do (feed-forward oracle): at the instant the 300 g lands, every servo "
                      f"is sent to the goals a {oracle['hold_s']:.0f} s hold under that load ended at; it moves at its "
                      "profile limits. No feedback law answers sooner or knows the load better:", "",
                      "| feed-forward oracle | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|",
                      f"| max over {oracle['watch_s']:.0f} s (deg) | "
                      + " | ".join(_f(v) for v in oracle["max_deviation_deg"]) + " |", ""]
            if oracle.get("hold_mode", "ACTIVE") != "ACTIVE":
                lines += [f"**Not a bound on this run**: the oracle's hold under the load ended in "
                          f"{oracle['hold_mode']} ({', '.join(oracle.get('hold_causes', [])) or 'no cause recorded'}), "
                          f"{max(oracle['held_under_load_deg']):.1f} deg from the goal, so the goals it sends are not "
                          "the loaded goals.", ""]
            quantum = oracle.get("slip_quantum_deg")
            if quantum:
                segs = [f"segment {i + 1}" for i in range(len(quantum["loaded"]))]
                lines += ["The twin's positioning resolution (`ArmMechanics.slip_quantum_rad`): a stuck segment breaks "
                          "away when the moment on it reaches its friction band D and slides on until its springs "
                          "have shed (1 - kinetic ratio) D, so no command moves it by less than this jump. The band "
                          "grows with the tendon load, so the payload coarsens it. A residual below half a jump is "
                          "the luck of where the last slip landed; as a phi error it is divided by theta_d:", "",
                          "| slip quantum | " + " | ".join(segs) + " |", "|---" * (len(segs) + 1) + "|",
                          "| holding q_d, no payload (deg of curvature) | "
                          + " | ".join(_f(v) for v in quantum["unloaded"]) + " |",
                          f"| holding q_d under {oracle['mass_kg'] * 1e3:.0f} g (deg of curvature) | "
                          + " | ".join(_f(v) for v in quantum["loaded"]) + " |",
                          "| the same, as a phi error at theta_d (deg) | "
                          + " | ".join("-" if v is None else _f(v) for v in quantum["loaded_as_phi"]) + " |", ""]
        lines += ["Every phase of trial 1 (max deviation / recovery s / residual, worst variable):", "",
                  "| phase | max dev (deg) | worst var | recovery (s) | residual (deg) |", "|---|---|---|---|---|"]
        for p in d["per_trial"][0]["phases"]:
            j = max(range(len(names)), key=lambda k, p=p: p["max_deviation_deg"][k])
            rec = p["recovery_s"]
            worst_rec = "never" if any(v is None for v in rec) else _f(max(rec), 1)
            lines.append(f"| {p['label']} | {_f(p['max_deviation_deg'][j])} | {names[j]} | {worst_rec} | "
                         f"{_f(max(p['residual_deg']))} |")
        lines += ["", "Definitions: deviation = |truth - q_d| per variable (phi wrapped); max deviation = its "
                  "largest value from the phase's start to its end; recovery = time from the phase's start until "
                  "the deviation stays within 1 deg to the end of the phase (0 = never left the band, 'never' = "
                  "still outside at the end); residual = RMS deviation over the phase's last 5 s.", ""]
    return lines


def _angles(values) -> str:
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"


def _differences(plant_model: str = "pcc") -> list[str]:
    """What makes the twin's figures differ from the paper's, for the twin's mechanics ``plant_model``."""
    if plant_model == "beads":
        twin = ["- The twin is a bead chain in MuJoCo (`model = \"beads\"`): rigid links on elastic hinges, tendons "
                "through every link with capstan friction, weight, buoyancy, drag and added mass. Its shapes are not "
                "PCC arcs, so a PCC estimate of the tip errs by tens of millimetres under the arm's wet weight, as "
                "on the paper's arm; the 'estimate vs true tip' rows give it. `--ablate` runs the same with the wet "
                "weight, the bead friction, the drag and the non-PCC shape each switched off in turn, and says "
                "how much of each figure each makes (the section 'Each effect switched off in turn').",
                "- Both laws integrate (the paper's adds `gamma J_l (q_d - q)` to the tendon lengths every cycle), "
                "so both settle where their estimate meets the goal; the true tip then misses the target by the "
                "estimate's own error.",
                "- Under a payload both laws answer only as the arm sags: the load shows in the IMUs and in the "
                "tensions as the arm bends and stretches its tendons (on the default plant, 6000 N/m: 60 N more on a "
                "tendon is 10 mm of stretch the servos must reel in, at their profile velocity). The feed-forward "
                "oracle (the servos sent to the loaded goals as the load lands) bounds what any law can do on this "
                "arm."]
    else:
        twin = ["- The twin is PCC by construction (each segment is a constant-curvature arc); the real arm is not "
                "(bead stick-slip, shear, twist), which inflates the paper's tip errors and its phi3 errors where "
                "segment 3 bends out of the plane of segments 1-2 (postures 7-8).",
                "- The twin's friction, tendon stretch and routing are parameters (see the plant file). Both laws "
                "integrate (the paper's adds `gamma J_l (q_d - q)` to the tendon lengths every cycle), so both "
                "settle where the IMU estimate meets the goal, within a stick-slip jump of the beads (the slip "
                "quantum under 'Disturbance mitigation'); the paper's law gets there slower and stops farther off. "
                "On a twin that is exactly PCC both end 1-3 mm from the goal at the tip on the default plant, so the "
                "twin cannot show the paper's 26 / 15 mm for its law, nor a 3x lower error for ours."]
    return ["## Where and why the twin differs from the paper", "",
            "- Ground truth: the paper measures the tip from video against a 100 mm grid (Kinovea) and has no "
            "ground truth of phi and theta at all; its posture RMSE is the IMU estimate against q_d. Ours uses "
            "the twin's exact configuration, so estimator errors (IMU noise, mounting, drift) count against us. "
            "The estimate-vs-goal figures are the paper-comparable ones.",
            *twin,
            "- Payload: the twin's 200/300 g masses are point loads at the tip with buoyancy of steel; the "
            "paper's hang from a line and swing.",
            "- Pushes: the paper pushes with a rod by hand; ours are seeded point forces of 1-2 N for 1 s at "
            "random arc positions (0.3-1.0 m) and directions.", ""]


def write_markdown(report: dict, figures: list[Path], out_dir: Path, wall_s: float | None) -> Path:
    path = out_dir / "report.md"
    path.write_text(markdown(report, figures, wall_s))
    return path
