"""Measure the arm's first answer to a tip weight: the response ``load.landing_response`` of topside/landing.py.

On the lockstep system (lab.harness) the improved law holds the disturbance posture, its landing detector off;
``MASS_KG`` lands on the tip and the topside's own curvature estimate is recorded every control period for
``ROWS`` periods. Each segment's motion along the generalised moment the weight puts on it, per N of the
weight in water, is ``a_i(t)`` (``topside.landing.response_from_samples``); the mean over the plant seeds is
printed as the TOML line to put in ``[load]``. The twin is the only arm here; on a real arm the same is done
with a known test mass hung on the tip (docs/EXPERIMENTS.md).

    python -m lab.experiments.landing [--plant FILE] [--seeds 3] [--config FILE]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from lab.experiments.disturbance import held_system
from pcc.geometry import to_kappa
from topside.landing import BASELINE_SAMPLES, response_from_samples
from topside.load import G_M_S2, buoyancy_factor

MASS_KG = 0.3
ROWS = 15


def measure(plant, config, rows: int = ROWS, mass_kg: float = MASS_KG) -> np.ndarray:
    """``a_i(t)`` (rows, n) on one plant: the mean answer of the topside's estimate to ``mass_kg`` landing."""
    system, q_d = held_system(plant, "improved", config=config.replace(load={"landing_fit_s": 0.0}))
    with system:
        trace = system.trace
        start = len(trace.q)
        system.sim_command("payload", mass_kg=mass_kg)
        system.run_for((rows + 0.5) / system.config.control.rate_hz)
        k = np.array([to_kappa(q).reshape(-1) for q in trace.q[start - BASELINE_SAMPLES:start + rows]])
        gravity = system.topside.load.gravity  # the base IMU's, as the load observer took it this cycle
        geometry = system.config.geometry
    weight_N = mass_kg * G_M_S2 * buoyancy_factor(config.model.payload_density_kg_m3)
    per_N = (k[BASELINE_SAMPLES:] - k[:BASELINE_SAMPLES].mean(axis=0)) / weight_N
    return response_from_samples(geometry, to_kappa(q_d), gravity, per_N)


def main(argv=None) -> int:
    from sim.plant import Plant
    from topside.config import load_config

    parser = argparse.ArgumentParser(prog="python -m lab.experiments.landing", description=__doc__.split("\n")[0])
    parser.add_argument("--plant", default=None, help="the twin's plant file (default: the default plant)")
    parser.add_argument("--config", default=None, help="topside TOML (default: the defaults)")
    parser.add_argument("--seeds", type=int, default=3, help="plant seeds 0 .. N-1 averaged (default 3)")
    args = parser.parse_args(argv)
    base = Plant.from_toml(args.plant) if args.plant else Plant()
    config = load_config(args.config)
    runs = [measure(dataclasses.replace(base, seed=base.seed + s), config) for s in range(args.seeds)]
    mean = np.mean(runs, axis=0)
    for s, run in enumerate(runs):
        print(f"seed {base.seed + s}: a_i at 0.1 s {run[min(4, len(run) - 1)].round(3).tolist()} rad/(N m)")
    rows = ", ".join("[" + ", ".join(f"{v:.4g}" for v in row) + "]" for row in mean)
    print(f"landing_response = [{rows}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
