"""``topside experiment posture|task|disturbance|all``: the paper's Section IV on the twin, with a report.

Lockstep virtual time by default (deterministic for a seed; ``--jobs`` processes in parallel);
``--zenoh`` runs the same on the real split processes over Zenoh on 127.0.0.1 in real time.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

from lab.experiments import ablation, disturbance, report
from lab.experiments.progress import ProgressBar
from lab.experiments.runner import EXPERIMENTS, JobSpec, default_jobs, recording_of, run_jobs
from lab.experiments.runner_zenoh import format_status
from lab.experiments.schedule import ExperimentError
from lab.experiments.vehicle import tilted
from lab.yardstick import yardstick_s as measure_yardstick_s
from sim.plant import Plant, PlantError
from topside.config import ConfigError, load_config


def add_experiment_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=(*EXPERIMENTS, "all"), help="which experiment")
    parser.add_argument("--controller", choices=("paper", "improved", "both"), default="improved")
    parser.add_argument("--trials", type=int, default=3, help="trials per controller (default 3)")
    parser.add_argument("--dwell", type=float, default=45.0, help="seconds per set-point (default 45)")
    parser.add_argument("--plant", metavar="FILE", help="twin plant file (default: the paper's arm)")
    parser.add_argument("--seed", type=int, help="base seed; trial k uses seed + k (default: the plant's seed)")
    parser.add_argument("--out", default="experiment-out", help="output folder (default experiment-out)")
    parser.add_argument("--zenoh", action="store_true", help="real processes over Zenoh, real time")
    parser.add_argument("--config", metavar="FILE",
                        help="topside TOML the arm runs with (gains, control options; default: the defaults)")
    parser.add_argument("--jobs", type=int, default=default_jobs(),
                        help=f"parallel lockstep processes (default: cores, {default_jobs()} here)")
    parser.add_argument("--postures", metavar="LIST", help="Table I postures to run, e.g. 1,3 (default all)")
    parser.add_argument("--targets", type=int, metavar="N", help="run only the first N task targets")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--calibrate", action="store_true",
                        help="run topside calibrate on the twin after zeroing (not counted in any window)")
    parser.add_argument("--zero-in-place", action="store_true",
                        help="on a plant with tilted gravity, zero the arm where it stands, sagging (default: with "
                             "the vehicle level, then tilted to the plant's attitude, as the README tells an "
                             "operator; not counted in any window)")
    parser.add_argument("--ablate", action="store_true",
                        help="also run each effect of a bead plant switched off in turn (wet weight, bead friction, "
                             "drag, the non-PCC shape) and compare them in report.md; five runs' time")


def run_experiment_command(args: argparse.Namespace) -> int:
    try:
        plant = Plant.from_toml(args.plant) if args.plant else Plant()
    except PlantError as exc:
        print(f"topside experiment: {exc}", file=sys.stderr)
        return 2
    if args.ablate:
        if args.zenoh:
            print("topside experiment: --ablate runs in lockstep only (without --zenoh)", file=sys.stderr)
            return 2
        try:
            ablation.variants(plant)
        except ValueError as exc:
            print(f"topside experiment: {exc}", file=sys.stderr)
            return 2
    if args.config:
        try:
            load_config(args.config)
        except ConfigError as exc:
            print(f"topside experiment: {exc}", file=sys.stderr)
            return 2
    if args.trials < 1 or args.dwell <= 5.0:
        print("topside experiment: --trials must be >= 1 and --dwell > 5 s (the steady state is the last 5 s)",
              file=sys.stderr)
        return 2
    postures = None
    if args.postures:
        try:
            postures = tuple(int(v) - 1 for v in args.postures.split(","))
        except ValueError:
            postures = (-1,)
        if not all(0 <= p < 8 for p in postures):
            print("topside experiment: --postures takes Table I numbers 1-8, comma separated", file=sys.stderr)
            return 2
    if args.verbose == 0:
        import logging

        logging.getLogger().setLevel(logging.ERROR)
    try:
        result = run(args.which, args.controller, plant=plant, plant_name=args.plant or "default (sim.plant.Plant())",
                     trials=args.trials, dwell_s=args.dwell, seed=args.seed, out=Path(args.out),
                     zenoh=args.zenoh, jobs=args.jobs, postures=postures, targets=args.targets,
                     progress=not args.no_progress, config_file=args.config, calibrate=args.calibrate,
                     ablate=args.ablate, zero_level=tilted(plant) and not args.zero_in_place)
    except ExperimentError as exc:
        print(f"topside experiment: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ntopside experiment: interrupted", file=sys.stderr)
        return 130
    print(summary_table(result["report"]))
    print(f"report: {result['json']}  {result['md']}")
    for p in result["figures"]:
        print(f"figure: {p}")
    return 0


def run(which: str, controller: str, *, plant: Plant, plant_name: str, trials: int, dwell_s: float,
        seed: int | None, out: Path, zenoh: bool = False, jobs: int = 1, postures=None, targets=None,
        progress: bool = True, status=None, config_file: str | Path | None = None, calibrate: bool = False,
        console_port: int | None = None, ablate: bool = False, zero_level: bool = False) -> dict:
    """Run, measure, write report.json, report.md and the figures into ``out``; return the paths and report.
    ``ablate``: then the same on each variant of :mod:`lab.experiments.ablation`, in ``out/ablation/NAME``,
    compared in the report."""
    experiments = EXPERIMENTS if which == "all" else (which,)
    controllers = ("paper", "improved") if controller == "both" else (controller,)
    seed = plant.seed if seed is None else seed
    out.mkdir(parents=True, exist_ok=True)
    config_file = None if config_file is None else str(Path(config_file).resolve())
    specs = [JobSpec(e, c, k, plant, seed, dwell_s, zenoh, postures, targets,
                     str(out / "logs" / f"{c}-{e}-{k + 1}") if zenoh else None, config_file, calibrate,
                     console_port, zero_level)
             for c in controllers for k in range(trials) for e in experiments]
    bar = ProgressBar(1.0, enabled=progress)
    status_state = {"line": ""}

    def on_progress(done, total, text):
        bar.total = total
        bar.update(done, text, status_state["line"])

    def on_status(state, label):
        status_state["line"] = format_status(state, label)
        if status is not None:
            status(state, label)

    # With the disturbance experiment, the same payload on the same plant with the motors locked (what any
    # law starts from), the best these servos can do: sent to the loaded hold's goals as the load lands; and the
    # arm's own recovery from the same pushes with its servos held. Each holds the goal with the model the law's
    # run has: zeroed as it was and, with --calibrate, calibrated too.
    extras = {}
    if "disturbance" in experiments:
        from lab.experiments.disturbance import feedforward_oracle, locked_motor_baseline, locked_push_baseline

        seeded = dataclasses.replace(plant, seed=seed)
        held = {"config_file": config_file, "zero_level": zero_level, "calibrate": calibrate}
        watch_s = disturbance.phase_length_s(dwell_s)
        extras = {"locked_motors": functools.partial(locked_motor_baseline, seeded, **held),
                  "feedforward_oracle": functools.partial(feedforward_oracle, seeded, watch_s=watch_s, **held),
                  "locked_pushes": functools.partial(locked_push_baseline, seeded, watch_s=watch_s, trials=trials,
                                                     **held)}
    yardstick_s = measure_yardstick_s()
    start = time.monotonic()
    try:
        results = run_jobs(specs, 1 if zenoh else jobs, on_progress, on_status, extras)
    finally:
        bar.close()
    wall_s = time.monotonic() - start
    header = {"experiment": which, "plant": plant_name, "plant_model": plant.model,
              **({"topside_config": config_file} if config_file else {}),
              "seed": seed, "trials": trials, "dwell_s": dwell_s, "calibrated": calibrate, "zeroed_level": zero_level,
              "runner": "zenoh (real processes, real time)" if zenoh else "lockstep (virtual time)",
              "errors_measured_on": "twin truth q_true against q_d (the estimate's errors under 'estimate')",
              "wall_time_s": round(wall_s, 1), "machine_yardstick_s": round(yardstick_s, 4)}
    runs = {c: report.controller_report(results, c, header) for c in controllers}
    for r in runs.values():
        if extras:
            disturbance.attach_baselines(r["disturbance"], extras)
    if len(controllers) == 1:
        full = runs[controllers[0]]
    else:
        full = {**header, "controller": "both", "runs": list(runs.values()), "comparison": report.comparison(runs)}
    if ablate:
        full["ablation"] = {"base": ablation.headline(full), "variants": []}
        for v in ablation.variants(plant):
            sub = run(which, controller, plant=v.plant, plant_name=f"{plant_name}, {v.name}", trials=trials,
                      dwell_s=dwell_s, seed=seed, out=out / "ablation" / v.name, jobs=jobs, postures=postures,
                      targets=targets, progress=progress, config_file=config_file, calibrate=calibrate,
                      zero_level=zero_level)
            full["ablation"]["variants"].append({"name": v.name, "switched_off": v.switched_off,
                                                 "plant_model": v.plant.model, "wall_time_s": round(sub["wall_s"], 1),
                                                 "headline": ablation.headline(sub["report"])})
    figures = make_figures(results, runs, out, experiments)
    json_path = report.write_json(full, out)
    md_path = report.write_markdown(full, figures, out, wall_s)
    return {"report": full, "json": json_path, "md": md_path, "figures": figures, "wall_s": wall_s}


def make_figures(results, runs: dict, out: Path, experiments) -> list[Path]:
    from lab.experiments import plots  # matplotlib: only when figures are drawn, so `topside --help` stays quick

    figures = []
    for r in results:
        rec = recording_of(r)
        if rec is None:
            continue
        c, e = r.spec.controller, r.spec.experiment
        if e == "posture":
            figures.append(plots.config_history(rec, out / f"posture_{c}.png",
                                                f"Table I postures, controller {c}, trial 1"))
        elif e == "task":
            figures.append(plots.task_tracking(rec, [w.target_m for w in r.plan], out / f"task_{c}.png",
                                               f"Task-space tracking, controller {c}, trial 1"))
        else:
            figures.append(plots.disturbance_traces(rec, out / f"disturbance_{c}.png",
                                                    f"Disturbances, controller {c}, trial 1"))
    if "posture" in experiments:
        figures.append(plots.rmse_bars({c: run["postures"] for c, run in runs.items()}, out / "posture_rmse.png",
                                       "Posture RMSE (twin truth vs goal)"))
    return figures


def summary_table(rep: dict) -> str:
    """The RMSE table for the terminal."""
    runs = rep["runs"] if "runs" in rep else [rep]
    lines = []
    for run in runs:
        lines.append(f"controller {run['controller']}:")
        if "postures" in run:
            lines.append(f"  {'posture':<8}{'phi1':>7}{'phi2':>7}{'phi3':>7}{'theta1':>8}{'theta2':>8}{'theta3':>8}"
                         f"{'tip mm':>8}   RMSE deg, twin truth vs goal")
            for r in run["postures"]:
                vals = "".join(f"{'-' if v is None else f'{v:.2f}':>7}" for v in r["rmse_phi_deg"])
                vals += "".join(f"{v:>8.2f}" for v in r["rmse_theta_deg"])
                lines.append(f"  {r['index']:<8}{vals}{r['rmse_tip_m'] * 1e3:>8.1f}")
            w = run["posture_worst"]
            lines.append(f"  worst {w['variable']}{w['segment']} posture {w['posture']}: {w['value_deg']:.2f} deg")
        if "task" in run:
            t = run["task"]["rmse_m"]
            lines.append("  task RMSE (mm): " + "  ".join(f"{a} {t[a] * 1e3:.1f}" for a in "xyz"))
            for name, key in (("PCC", "estimate_vs_truth_rmse_m"), ("shape", "shape_estimate_vs_truth_rmse_m")):
                e = run["task"].get(key)
                if e:
                    axes = "  ".join(f"{a} {e[a] * 1e3:.1f}" for a in "xyz")
                    lines.append(f"  {name} tip estimate vs truth (mm): {axes}")
        if "disturbance" in run:
            d = run["disturbance"]
            lines.append(f"  300 g: max deviation {max(d['max_deviation_deg']):.2f} deg, residual "
                         f"{max(d['residual_deg']):.2f} deg")
    if rep.get("comparison"):
        lines.append("paper / improved: " + ", ".join(
            f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}" for k, v in rep["comparison"].items()))
    return "\n".join(lines)
