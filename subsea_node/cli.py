"""Command line of ``subsea-node``: read the IMUs at the configured rate and publish them over Zenoh.

    subsea-node --config subsea.toml --connect tcp/192.168.2.1:7447
    subsea-node --sim --listen tcp/127.0.0.1:7448          # emulated sensors fed by a running arm-twin

Without ``--config`` the paper's layout is used (one mux at 0x70, three BNO055 at 0x28 on channels
0-2, I2C bus 1). Command-line Zenoh flags replace the ``[zenoh]`` table of the file. SIGINT and SIGTERM
stop the loop; the node, the bus and the Zenoh session are then closed explicitly, so the process exits.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from types import FrameType
from typing import Any

from protocol.cli_args import add_transport_arguments, transport_from_args
from protocol.runtime import RealTimeRunner
from subsea_node.config import MAX_RATE_HZ, ConfigError, SubseaConfig, load_config
from subsea_node.node import SubseaNode

log = logging.getLogger("subsea_node")

OVERRUN_LOG_INTERVAL_S = 5.0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="subsea-node",
        description="Read every BNO055 through the TCA9548A mux(es) each cycle and publish one ImuBatch "
                    "on arm/<id>/imu; hold the liveliness token arm/<id>/alive/subsea.",
    )
    parser.add_argument("--config", metavar="FILE",
                        help="node configuration (TOML, see subsea_node/example.toml); "
                             "default: the paper's layout")
    parser.add_argument("--sim", action="store_true",
                        help="emulated sensors fed by SimImu from a running arm-twin instead of the I2C bus")
    parser.add_argument("--rate", type=float, metavar="HZ", help="read rate in Hz (overrides rate_hz)")
    parser.add_argument("--stats-json", metavar="FILE",
                        help="write the read loop's timing figures (and the times of its overruns) at exit")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="logging threshold (default INFO)")
    add_transport_arguments(parser)
    parser.set_defaults(arm_id=None)  # so that the file's arm_id applies unless --arm-id is given
    return parser


def resolve_config(args: argparse.Namespace) -> SubseaConfig:
    """The file's configuration (or the paper's), with the command-line overrides applied."""
    config = load_config(args.config) if args.config else SubseaConfig.paper()
    changes: dict[str, Any] = {}
    if args.arm_id:
        changes["arm_id"] = args.arm_id
    if args.rate is not None:
        if not 0 < args.rate <= MAX_RATE_HZ:
            raise ConfigError(f"--rate: expected a value in (0, {MAX_RATE_HZ}], got {args.rate}")
        changes["rate_hz"] = args.rate
    return config.replace(**changes) if changes else config


def _merge_transport_flags(args: argparse.Namespace, config: SubseaConfig) -> None:
    """Fill Zenoh flags the user did not give from the file's ``[zenoh]`` table."""
    z = config.zenoh
    if not args.connect and not args.listen:
        args.connect, args.listen = list(z.connect), list(z.listen)
    if args.mode is None:
        args.mode = z.mode
    if args.zenoh_config is None:
        args.zenoh_config = z.config


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = resolve_config(args)
    except ConfigError as exc:
        print(f"subsea-node: {exc}", file=sys.stderr)
        return 2
    _merge_transport_flags(args, config)
    try:
        transport = transport_from_args(args, lease_ms=config.zenoh.lease_ms)
    except (ConnectionError, ValueError) as exc:
        print(f"subsea-node: {exc}", file=sys.stderr)
        return 1
    try:
        return _run(args, config, transport)
    finally:
        transport.close()


def _open_bus(args: argparse.Namespace, config: SubseaConfig, transport: Any) -> tuple[Any, Any]:
    """(bus, sim feed or None)."""
    if args.sim:
        from subsea_node.sim import SimImuBus

        sim = SimImuBus(config, transport)
        return sim.bus, sim
    import smbus2

    return smbus2.SMBus(config.i2c_bus), None


def _run(args: argparse.Namespace, config: SubseaConfig, transport: Any) -> int:
    try:
        bus, sim = _open_bus(args, config, transport)
    except OSError as exc:
        print(f"subsea-node: cannot open I2C bus {config.i2c_bus}: {exc}", file=sys.stderr)
        return 1
    node = SubseaNode(config, bus, transport)
    overruns = {"logged": 0, "at_s": float("-inf")}

    def tick(now_s: float) -> None:
        if sim is not None:
            sim.poll()
        node.tick(now_s)
        stats = runner.stats
        if stats.overruns > overruns["logged"] and now_s - overruns["at_s"] >= OVERRUN_LOG_INTERVAL_S:
            log.warning("%d overrun(s) of the %.1f ms period so far (worst %.2f ms late)", stats.overruns,
                        runner.period_s * 1e3, stats.max_lateness_s * 1e3)
            overruns["logged"], overruns["at_s"] = stats.overruns, now_s

    runner = RealTimeRunner(tick, config.rate_hz, name="subsea")

    def stop(signum: int, frame: FrameType | None) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        runner.stop()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if sim is not None:
            sim.start()
        node.start()
        log.info("reading %d sensor(s) at %.1f Hz on %s (arm %s, %s)", len(config.sensors), config.rate_hz,
                 "the emulated bus" if sim else f"/dev/i2c-{config.i2c_bus}", config.arm_id, transport.url)
        runner.run()
    finally:
        node.close()
        if sim is not None:
            sim.close()
        bus.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
        summary = runner.stats.summary()
        log.info("stopped after %d cycles: %d overrun(s), period p99 %.2f ms, compute p99 %.2f ms",
                 summary["ticks"], summary["overruns"], summary["period_ms_p99"], summary["compute_ms_p99"])
        if args.stats_json:
            summary["overrun_spans_s"] = runner.stats.overrun_spans_s
            with open(args.stats_json, "w") as f:
                json.dump(summary, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
