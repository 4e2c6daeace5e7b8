"""The operator's commands of ``topside``: run the node, command the arm, watch it.

    topside run --config FILE [--sim]          the control node (hardware, or the twin's emulators)
    topside zero | mode MODE | goto ... | stiffness N N N | status

Every command that talks to the arm takes Zenoh's options (--connect, --listen, --zenoh-config,
--arm-id). Degrees and metres at this edge; radians inside. :func:`add_parsers` adds them to the
``topside`` dispatcher (``cli.topside``), which adds the lab's and the recorder's commands beside them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import sys
import threading
import time

from protocol import ArmState, Event, ModeCommand, ProtocolError, Setpoint, StiffnessCommand, decode, keys
from protocol.cli_args import add_transport_arguments, transport_from_args
from protocol.runtime import stop_on_signals
from protocol.transport import Publisher

log = logging.getLogger("topside")


# -- run -----------------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    from firmware_bridge.errors import DeviceError
    from firmware_bridge.labjack import LoadCells, load_ljm
    from firmware_bridge.servo_bus import ServoBus
    from topside.config import ConfigError, load_config
    from topside.node import TopsideNode
    from topside.runner import TopsideRunner

    try:
        config = load_config(args.config)
        overrides = {}
        if args.controller:
            overrides["control"] = {"controller": args.controller}
        if args.rate:
            overrides.setdefault("control", {})["rate_hz"] = float(args.rate)
        if args.auto_zero:
            overrides["safety"] = {"auto_zero": True}
        if args.calibration:
            overrides.setdefault("safety", {})["calibration_file"] = args.calibration
        if args.arm_id != "arm0" or config.arm_id == "arm0":
            config = config.replace(arm_id=args.arm_id)
        config = config.replace(**overrides).validate() if overrides else config
        from topside.calibrate import apply_saved_model

        config = apply_saved_model(config)  # a fit of `topside calibrate` saved beside the zero
    except ConfigError as exc:
        print(f"topside: configuration error: {exc}", file=sys.stderr)
        return 2
    z = config.zenoh
    transport = transport_from_args(args, lease_ms=z.lease_ms, connect=z.connect, listen=z.listen,
                                    config_file=z.config, mode=z.mode if z.mode != "peer" else None)
    feed = None
    try:
        port = args.servo_port or config.servo.port
        servos = ServoBus(port, config.servo.ids, baudrate=config.servo.baudrate)
        cells = config.load_cells
        calibration = cells.calibration_file or [(cells.gain_N_per_V, cells.offset_V)] * len(cells.channels)
        if args.sim:
            from firmware_bridge.ljm_emulator import LjmEmulator
            from topside.sim_devices import SimLoadCellFeed

            feed = SimLoadCellFeed(transport, config.arm_id, len(cells.channels))
            feed.start()
            ljm = LjmEmulator(feed)
        else:
            try:
                ljm = load_ljm()
            except DeviceError as exc:
                print(f"topside: {exc}", file=sys.stderr)
                return 3
        load_cells = LoadCells(ljm, cells.channels, calibration, identifier=cells.identifier)
        node = TopsideNode(config, transport, servos, load_cells)
        runner = TopsideRunner(node)
        with stop_on_signals() as stop:
            node.start()
            _steady_runtime(args.rt_priority)
            print(f"topside: arm {config.arm_id}, controller {config.control.controller}, servos on {port}"
                  f"{' (twin)' if args.sim else ''}", flush=True)
            watcher = threading.Thread(target=lambda: (stop.wait(), runner.stop()), daemon=True)
            watcher.start()
            runner.run(args.duration)
        summary = runner.summary()
        log.info("topside stopped: %s", summary)
        if args.stats_json:
            with open(args.stats_json, "w") as f:
                json.dump(summary, f, indent=2)
        node.close()
        with contextlib.suppress(DeviceError):
            servos.close()
        with contextlib.suppress(DeviceError):
            load_cells.close()
    finally:
        if feed is not None:
            feed.close()
        transport.close()
    return 0


def _steady_runtime(rt_priority: int) -> None:
    """Keep the control loop's period steady: move everything allocated at start-up out of the garbage
    collector's reach (:func:`topside.runner.freeze_heap`), and with ``--rt-priority`` run under SCHED_FIFO so
    other processes on the PC cannot delay a cycle (needs CAP_SYS_NICE: systemd ``CPUSchedulingPolicy=fifo``)."""
    import os

    from topside.runner import freeze_heap

    freeze_heap()
    if rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        except (PermissionError, OSError) as exc:
            log.warning("cannot run under SCHED_FIFO priority %d (%s); going on with normal scheduling",
                        rt_priority, exc)


# -- operator commands -------------------------------------------------------------------------------------
def _operator(args: argparse.Namespace):
    transport = transport_from_args(args)
    return transport, Publisher(transport, "operator")


def _wait_for_subscriber(transport, arm_id: str, timeout_s: float = 3.0) -> bool:
    """Zenoh declarations propagate asynchronously: wait until the topside's token is visible."""
    seen = threading.Event()
    handle = transport.watch_liveliness(keys.alive(arm_id, "topside"), lambda key, alive: alive and seen.set())
    ok = seen.wait(timeout_s)
    handle.close()
    time.sleep(0.05)
    return ok


def _send(args: argparse.Namespace, key: str, message) -> int:
    transport, pub = _operator(args)
    try:
        if not _wait_for_subscriber(transport, args.arm_id, args.timeout):
            print(f"topside: no topside node for arm {args.arm_id} is visible", file=sys.stderr)
            return 4
        events: list[Event] = []
        handle = transport.subscribe(keys.event(args.arm_id), lambda s: _collect_event(s, events))
        sent = pub.send(key, message)
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            time.sleep(0.02)
        handle.close()
        for ev in events:
            print(f"[{ev.level}] {ev.code}: {ev.text}")
        print(f"sent {type(sent).__name__} seq {sent.seq} on {key}")
        return 0
    finally:
        transport.close()


def _collect_event(sample, events: list) -> None:
    try:
        message = decode(sample.payload)
    except ProtocolError:
        return
    if isinstance(message, Event):
        events.append(message)


def cmd_mode(args: argparse.Namespace) -> int:
    return _send(args, keys.cmd_mode(args.arm_id), ModeCommand(mode=args.request, reason=args.reason or ""))


def cmd_zero(args: argparse.Namespace) -> int:
    args.request = "zero"
    return cmd_mode(args)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Ask the running topside to calibrate (ACTIVE arm: it drives the postures itself) and wait for the fit."""
    from topside.calibrate import CALIBRATE_DONE

    transport, pub = _operator(args)
    try:
        if not _wait_for_subscriber(transport, args.arm_id, args.timeout):
            print(f"topside: no topside node for arm {args.arm_id} is visible", file=sys.stderr)
            return 4
        done = threading.Event()
        found: list[Event] = []

        def on_event(sample) -> None:
            before = len(found)
            _collect_event(sample, found)
            for ev in found[before:]:  # at once: the compass swing's request is for the operator, now
                print(f"[{ev.level}] {ev.code}: {ev.text}", flush=True)
            if found and found[-1].code in CALIBRATE_DONE:
                done.set()

        handle = transport.subscribe(keys.event(args.arm_id), on_event)
        pub.send(keys.cmd_mode(args.arm_id), ModeCommand(mode="calibrate", reason=args.reason or ""))
        done.wait(args.wait)
        handle.close()
        return 0 if any(ev.code == "calibrated" for ev in found) else 1
    finally:
        transport.close()


def cmd_goto(args: argparse.Namespace) -> int:
    if args.xyz is not None:
        sp = Setpoint(id=args.id, kind="task", t_d_m=[float(v) for v in args.xyz])
    else:
        values = [float(v) for v in args.deg]
        if len(values) % 2:
            print("topside goto: --deg takes (phi, theta) pairs in degrees", file=sys.stderr)
            return 2
        if not all(math.isfinite(v) for v in values):
            print("topside goto: angles must be finite", file=sys.stderr)
            return 2
        sp = Setpoint(id=args.id, kind="config", q_d=[math.radians(v) for v in values])
    return _send(args, keys.cmd_setpoint(args.arm_id), sp)


def cmd_stiffness(args: argparse.Namespace) -> int:
    return _send(args, keys.cmd_stiffness(args.arm_id),
                 StiffnessCommand(pretension_N=[float(v) for v in args.pretension_N]))


def cmd_status(args: argparse.Namespace) -> int:
    transport = transport_from_args(args)
    latest: dict[str, object] = {}
    lock = threading.Lock()
    recent: list[str] = []

    def on_state(sample):
        try:
            message = decode(sample.payload)
        except ProtocolError:
            return
        with lock:
            if isinstance(message, ArmState):
                latest["state"] = message
                latest["at"] = time.monotonic()
            elif isinstance(message, Event):
                recent.append(f"[{message.level}] {message.code}: {message.text}")
                del recent[:-6]

    transport.subscribe(keys.state(args.arm_id), on_state)
    transport.subscribe(keys.event(args.arm_id), on_state)
    try:
        with stop_on_signals() as stop:
            deadline = time.monotonic() + (args.duration or math.inf)
            while not stop.is_set() and time.monotonic() < deadline:
                with lock:
                    screen = render_status(latest.get("state"), latest.get("at"), recent)
                if args.once:
                    if latest.get("state") is not None or time.monotonic() > deadline - (args.duration or 0) + 3:
                        print(screen)
                        return 0 if latest.get("state") is not None else 4
                else:
                    sys.stdout.write("\x1b[H\x1b[2J" + screen + "\n")
                    sys.stdout.flush()
                stop.wait(0.2)
    finally:
        transport.close()
    return 0


def render_status(state: ArmState | None, at: float | None, events: list[str]) -> str:
    """One screen: mode, q vs q_d per segment in degrees, tip, tensions, faults, recent events."""
    if state is None:
        return "waiting for ArmState ..."
    age_ms = (time.monotonic() - at) * 1e3 if at else float("nan")
    lines = [f"mode {state.mode:<8} controller {state.controller:<9} set-point {state.setpoint_id:<6} "
             f"imu seq {state.imu_seq}  (state {age_ms:.0f} ms old)"]
    lines.append(f"{'segment':<8}{'phi':>8}{'phi_d':>8}{'theta':>8}{'theta_d':>9}   (deg)")
    for i in range(len(state.q) // 2):
        p, t = math.degrees(state.q[2 * i]), math.degrees(state.q[2 * i + 1])
        pd, td = math.degrees(state.q_d[2 * i]), math.degrees(state.q_d[2 * i + 1])
        lines.append(f"{i + 1:<8}{p:>8.1f}{pd:>8.1f}{t:>8.1f}{td:>9.1f}")
    if state.tip_xyz_m:
        tip = " ".join(f"{v * 1e3:7.1f}" for v in state.tip_xyz_m)
        goal = " ".join(f"{v * 1e3:7.1f}" for v in state.tip_d_xyz_m)
        lines.append(f"tip (mm)   {tip}   goal {goal}")
    if state.tensions_N:
        lines.append("tension N  " + " ".join(f"{v:5.1f}" for v in state.tensions_N))
    lines.append("faults     " + ("; ".join(state.faults) if state.faults else "none"))
    lines.extend(events)
    return "\n".join(lines)


def add_parsers(sub) -> None:
    """Add run, mode, zero, goto, stiffness and status to the ``topside`` subparsers ``sub``."""
    p = sub.add_parser("run", help="run the topside control node")
    p.add_argument("--config", metavar="FILE", help="topside TOML configuration (default: the paper's arm)")
    p.add_argument("--sim", action="store_true", help="use the twin's emulators (servo pty, load cells on Zenoh)")
    p.add_argument("--servo-port", metavar="PATH", help="servo serial port (overrides the configuration)")
    p.add_argument("--controller", choices=("paper", "improved"), help="control law (overrides the configuration)")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (overrides the configuration)")
    p.add_argument("--auto-zero", action="store_true", help="zero on the first valid data and run (twin only!); "
                   "with a --calibration file already there, take it back instead")
    p.add_argument("--calibration", metavar="FILE", help="save the zero to FILE and take it back on start, so a "
                   "restarted topside holds the arm where it stands (overrides safety.calibration_file)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--stats-json", metavar="FILE", help="write timing figures at exit")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the control loop under SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE)")
    add_transport_arguments(p)
    p.set_defaults(func=cmd_run)

    def operator_parser(name: str, help_text: str):
        q = sub.add_parser(name, help=help_text)
        add_transport_arguments(q)
        q.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the topside node")
        return q

    p = operator_parser("mode", "request a mode: run, hold, stop, relax or zero")
    p.add_argument("request", metavar="MODE", choices=("run", "hold", "stop", "relax", "zero"),
                   help="run, hold, stop, relax or zero")
    p.add_argument("--reason", help="text carried in the command and its event")
    p.set_defaults(func=cmd_mode)

    p = operator_parser("zero", "zero the arm (it must be straight): record IMU mountings and tendon lengths")
    p.add_argument("--reason")
    p.set_defaults(func=cmd_zero)

    p = operator_parser("calibrate", "drive the calibration postures (arm ACTIVE), fit the nominal model, save it "
                        "beside the zero")
    p.add_argument("--reason")
    p.add_argument("--wait", type=float, default=420.0, help="seconds to wait for the fit (default 420)")
    p.set_defaults(func=cmd_calibrate)

    p = operator_parser("goto", "send a set-point: --deg PHI1 THETA1 PHI2 THETA2 ... or --xyz X Y Z (metres)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--deg", nargs="+", metavar="ANGLE", help="configuration, degrees, (phi, theta) per segment")
    g.add_argument("--xyz", nargs=3, type=float, metavar=("X", "Y", "Z"), help="tip position, metres")
    p.add_argument("--id", type=int, default=int(time.time()) % 1_000_000, help="set-point id")
    p.set_defaults(func=cmd_goto)

    p = operator_parser("stiffness", "extra pretension per segment (co-contraction), newtons")
    p.add_argument("pretension_N", nargs="+", type=float)
    p.set_defaults(func=cmd_stiffness)

    p = sub.add_parser("status", help="a live one-screen view of the arm")
    add_transport_arguments(p)
    p.add_argument("--once", action="store_true", help="print one screen and exit")
    p.add_argument("--duration", type=float, help="exit after S seconds")
    p.set_defaults(func=cmd_status)
