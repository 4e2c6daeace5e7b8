"""``topside demo``: the twin, the subsea node and topside as three processes over Zenoh on 127.0.0.1,
running the Table I posture experiment with a short dwell, a live status line, then the RMSE table; the
operator console (``topside console``) serves the arm on http://127.0.0.1:8080 meanwhile.

Nothing to configure: free ports, a temporary pty, the default plant. The processes are stopped on exit,
also on Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lab.experiments.cli import run, summary_table
from lab.experiments.schedule import ExperimentError
from sim.plant import Plant, PlantError


def run_demo(args: argparse.Namespace) -> int:
    try:
        plant = Plant.from_toml(args.plant) if getattr(args, "plant", None) else Plant()
    except PlantError as exc:
        print(f"topside demo: {exc}", file=sys.stderr)
        return 2
    if args.dwell <= 5.0:
        print("topside demo: --dwell must be > 5 s (the steady state is the last 5 s)", file=sys.stderr)
        return 2
    out = Path(args.out)
    twin = {"beads": "the bead-chain twin", "pcc": "the arc-chain (PCC) twin"}[plant.model]
    print(f"topside demo: starting arm-twin ({twin}), subsea-node --sim and topside run --sim over Zenoh on 127.0.0.1; "
          f"Table I, {args.dwell:g} s per posture, controller {args.controller} (about "
          f"{8 * args.dwell / 60 + 0.3:.1f} min)", flush=True)
    try:
        console_port = None if getattr(args, "no_console", False) else getattr(args, "console_port", 8080)
        result = run("posture", args.controller, plant=plant, plant_name=getattr(args, "plant", None) or "default",
                     trials=1, dwell_s=args.dwell, seed=None, out=out, zenoh=True, progress=True,
                     console_port=console_port)
    except ExperimentError as exc:
        print(f"\ntopside demo: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ntopside demo: interrupted; the processes were stopped", file=sys.stderr)
        return 130
    print(summary_table(result["report"]))
    print("(short dwell: the paper holds each posture 45 s; run `topside experiment posture` for the full run)")
    print(f"report: {result['md']}")
    for p in result["figures"]:
        print(f"figure: {p}")
    return 0
