"""``topside console``: serve the operator console for one arm on a local web port.

    topside console [--port 8080] [--host 127.0.0.1] [--config topside.toml] --connect tcp/HOST:7447 --arm-id arm0

Then open http://127.0.0.1:8080 in a browser. The page has no authentication: binding anything but a
loopback address lets anyone on that network command the arm, and the console says so. Until it is hooked
into ``topside``, ``python -m console.cli ...`` runs it alone.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import sys
import tomllib
from typing import TYPE_CHECKING

from console.colors import TensionLimits
from pcc import ArmGeometry, GeometryError
from protocol.cli_args import add_transport_arguments, transport_from_args
from protocol.runtime import stop_on_signals, wait_until_stopped

if TYPE_CHECKING:
    from console.app import ConsoleConfig

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8080, help="web port (default 8080)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1; anything else lets that network command the arm)")
    parser.add_argument("--scene-hz", type=float, default=25.0, metavar="HZ",
                        help="3-D view update rate (default 25; lower it on a slow link or machine)")
    parser.add_argument("--config", metavar="FILE",
                        help="the topside TOML: its [geometry] draws the arm, its [limits] colour the tensions "
                             "(default: the paper's arm and the topside's default limits)")
    add_transport_arguments(parser)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``console`` to the ``topside`` subparsers."""
    p = subparsers.add_parser("console", help="serve the operator console (a web page) for one arm",
                              description=__doc__.splitlines()[0])
    add_arguments(p)
    p.set_defaults(func=run_console)
    return p


def is_loopback(host: str) -> bool:
    """Example: ``is_loopback("127.0.0.1")`` -> True, ``is_loopback("0.0.0.0")`` -> False."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def config_from_args(args: argparse.Namespace) -> ConsoleConfig:
    """The console's configuration; raises ``ValueError`` naming the file and key that is wrong."""
    from console.app import ConsoleConfig  # viser: only when the console runs, so `topside --help` stays quick

    geometry, limits, theta_max_deg = ArmGeometry.paper(), TensionLimits(), 90.0
    if args.config:
        try:
            with open(args.config, "rb") as f:
                data = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{args.config}: {exc}") from None
        try:
            if "geometry" in data:
                geometry = ArmGeometry.from_dict(data["geometry"])
            table = data.get("limits", {})
            limits = TensionLimits.from_table(table)
            theta_max_deg = float(table.get("theta_max_deg", theta_max_deg))
        except (GeometryError, ValueError, TypeError) as exc:
            raise ValueError(f"{args.config}: {exc}") from None
    if not 1.0 <= args.scene_hz <= 60.0:
        raise ValueError(f"--scene-hz must be within 1-60 Hz, got {args.scene_hz:g}")
    return ConsoleConfig(arm_id=args.arm_id, host=args.host, port=args.port, geometry=geometry, limits=limits,
                         theta_max_deg=theta_max_deg, scene_hz=args.scene_hz)


def run_console(args: argparse.Namespace) -> int:
    from console.app import Console

    try:
        config = config_from_args(args)
    except ValueError as exc:
        print(f"topside console: {exc}", file=sys.stderr)
        return 2
    if not is_loopback(config.host):
        print(f"topside console: WARNING: serving on {config.host}: the page has no authentication, so anyone on "
              "that network can open it and command the arm", file=sys.stderr, flush=True)
    console = Console(config, lambda: transport_from_args(args))
    with stop_on_signals() as stop:
        try:
            console.start()
        except OSError as exc:
            print(f"topside console: cannot serve on {config.host}:{config.port}: {exc}", file=sys.stderr)
            console.close()
            return 3
        taken = f" (port {config.port} is taken)" if console.port != config.port else ""
        print(f"topside console: arm {config.arm_id} on {console.url}{taken}", flush=True)
        try:
            wait_until_stopped(stop)
        finally:
            console.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="topside console", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return run_console(args)


if __name__ == "__main__":
    raise SystemExit(main())
