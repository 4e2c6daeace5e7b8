"""The lab's ``topside`` commands: demo, experiment, bench, soak.

:func:`add_parsers` adds them to the ``topside`` dispatcher (``cli.topside``); each command imports its
module only when it runs, so ``topside --help`` stays quick.
"""

from __future__ import annotations

import argparse


def cmd_demo(args: argparse.Namespace) -> int:
    from lab.demo import run_demo

    return run_demo(args)


def cmd_experiment(args: argparse.Namespace) -> int:
    from lab.experiments.cli import run_experiment_command

    return run_experiment_command(args)


def cmd_bench(args: argparse.Namespace) -> int:
    from lab.bench.all import run_bench_command

    return run_bench_command(args)


def cmd_soak(args: argparse.Namespace) -> int:
    from lab.soak import run_soak_command

    return run_soak_command(args)


def add_parsers(sub) -> None:
    """Add demo, experiment, bench and soak to the ``topside`` subparsers ``sub``."""
    from lab.experiments.cli import add_experiment_arguments

    p = sub.add_parser("demo", help="the twin, the subsea node and topside over Zenoh on 127.0.0.1, Table I")
    p.add_argument("--dwell", type=float, default=8.0, help="seconds per posture (default 8)")
    p.add_argument("--out", default="demo-out", help="output folder")
    p.add_argument("--controller", choices=("paper", "improved"), default="improved")
    p.add_argument("--plant", metavar="FILE", help="twin plant file (default: the paper's arm)")
    p.add_argument("--console-port", type=int, default=8080, metavar="PORT",
                   help="serve the operator console on 127.0.0.1:PORT while the demo runs (default 8080)")
    p.add_argument("--no-console", action="store_true", help="no operator console")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("experiment", help="the paper's experiments on the twin (posture, task, disturbance)")
    add_experiment_arguments(p)
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("bench", help="every benchmark, one table")
    p.add_argument("--quick", action="store_true", help="under a minute")
    p.add_argument("--smoke", action="store_true", help="check that every benchmark runs (figures not worth reading)")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("soak", help="the split system under random faults for a long time")
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="soak-out")
    p.add_argument("--config", metavar="FILE", help="topside TOML the soaked topside runs with (default: the defaults)")
    p.add_argument("--plant", metavar="FILE", help="the twin's plant file, e.g. deploy/plants/beads.toml (default: "
                   "the twin's default plant)")
    p.add_argument("--calibrate", action="store_true", help="run topside calibrate (postures and compass swings) once "
                   "the arm is ACTIVE, before the first goal, as an operator does before a shift")
    p.set_defaults(func=cmd_soak)
