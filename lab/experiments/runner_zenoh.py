"""Drive an experiment on the real split processes over Zenoh on 127.0.0.1, in real time.

    arm-twin --listen tcp/127.0.0.1:P --pty-link DIR/servo --plant DIR/plant.toml
    subsea-node --sim --connect tcp/127.0.0.1:P
    topside run --sim --servo-port DIR/servo --auto-zero --connect tcp/127.0.0.1:P --controller C

The topside runs on :func:`operator_config_file`: the given TOML (or the defaults) with what the twin's
operator knows of how the twin is built (``lab.harness.twin_operator_config``), as the lockstep runs do. With
``calibrate`` the driver asks the topside to calibrate once the arm is ACTIVE (the ``calibrate`` mode request, as
``topside calibrate`` sends it) and waits for the fit's event before the windows start. The
driver subscribes to ``ArmState`` (estimate and goal) and ``SimTruth`` (twin truth); each ArmState
is paired with the latest truth. The processes are stopped (SIGINT, then SIGKILL) on close, always.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from lab.experiments.schedule import ExperimentError, Recording
from lab.experiments.vehicle import starting_plant, tilt_to
from lab.launch import Managed, free_port
from lab.operator import CalibrationOperator
from protocol import (
    ArmState,
    Event,
    ModeCommand,
    ProtocolError,
    Setpoint,
    SimCommand,
    SimTruth,
    decode,
    keys,
    open_transport,
)
from protocol.transport import Publisher
from sim.plant import Plant, dump_default_toml, toml_value

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 40.0
"""Wall-clock seconds allowed for the processes to start, zero the arm and reach ACTIVE."""
CALIBRATE_TIMEOUT_S = 300.0
"""Wall-clock seconds allowed for ``topside calibrate``'s postures (real time on this driver)."""
STOP_TIMEOUT_S = 5.0
ARM_ID = "arm0"


def operator_config_file(config_file: str | Path | None, plant: Plant, folder: Path) -> Path:
    """Write ``folder/topside.toml``: ``config_file`` (every key kept; the defaults for None) with its
    ``[shape]`` model and IMU stations as ``lab.harness.twin_operator_config`` gives them for ``plant``."""
    from lab.harness import twin_operator_config
    from topside.config import load_config

    data: dict[str, Any] = {}
    if config_file is not None:
        with open(config_file, "rb") as f:
            data = tomllib.load(f)
    shape = twin_operator_config(load_config(config_file), plant).shape
    data["shape"] = {**data.get("shape", {}), "model": shape.model, "imu_from_end_m": list(shape.imu_from_end_m)}
    path = folder / "topside.toml"
    path.write_text(_toml(data))
    return path


def _toml(data: dict[str, Any], prefix: str = "") -> str:
    """A TOML document of nested tables of what ``sim.plant.toml_value`` writes."""
    lines = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
            lines += ["", f"[{name}]", _toml(v, name).rstrip("\n")]
    return "\n".join(lines) + "\n"


def _exe(name: str) -> str:
    """The console script next to this interpreter (the venv's), else the one on PATH."""
    candidate = Path(sys.executable).with_name(name)
    return str(candidate) if candidate.exists() else name


class ZenohDriver:
    """The ``play`` driver interface over three real processes. Context manager; close() idempotent.

    ``status(state: ArmState)`` is called about every ``advance`` step (for a live status line).
    """

    def __init__(self, controller: str, plant: Plant, *, log_dir: str | Path | None = None,
                 status=None, config_file: str | Path | None = None, console_port: int | None = None,
                 calibrate: bool = False, zero_level: bool = False) -> None:
        self.controller = controller
        self.calibrate = calibrate
        self.zero_level = zero_level
        """Zero with the vehicle level, then tilt it to the plant's attitude (lab/experiments/vehicle.py)."""
        self.calibration: dict | None = None
        """How ``topside calibrate`` ended when run first (``calibrate=True``): the event's code and text."""
        self._events: list[Event] = []
        self.console_port = console_port
        self.config_file = None if config_file is None else Path(config_file).resolve()
        self.plant = plant
        self.status = status
        self._log_dir_arg = log_dir
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.transport = None
        self.publisher: Publisher | None = None
        self._lock = threading.Lock()
        self._truth: SimTruth | None = None
        self.latest: ArmState | None = None
        self._rows: list[tuple] = []
        self._t0 = time.monotonic()
        self._setpoint_ids = iter(range(1, 1 << 31))
        self._wake = threading.Event()

    # -- lifecycle --------------------------------------------------------------------------------------
    def start(self) -> ZenohDriver:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def _start(self) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="arm-experiment-")
        work = Path(self._tmp.name)
        log_dir = Path(self._log_dir_arg) if self._log_dir_arg else work
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir = log_dir
        plant_file = work / "plant.toml"
        plant_file.write_text(dump_default_toml(starting_plant(self.plant, self.zero_level)))
        config_file = operator_config_file(self.config_file, self.plant, work)
        link = work / "servo"
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        self._spawn("arm-twin", [_exe("arm-twin"), "--listen", endpoint, "--pty-link", str(link),
                                 "--plant", str(plant_file), "--arm-id", ARM_ID, "--log-level", "WARNING"])
        self._wait(lambda: link.exists(), 15.0, "the twin's servo pty")
        self._spawn("subsea-node", [_exe("subsea-node"), "--sim", "--connect", endpoint, "--arm-id", ARM_ID,
                                    "--log-level", "WARNING"])
        self._spawn("topside", [_exe("topside"), "run", "--sim", "--servo-port", str(link), "--auto-zero",
                                "--connect", endpoint, "--arm-id", ARM_ID, "--controller", self.controller,
                                "--config", str(config_file)])
        if self.console_port is not None:
            self._spawn("console", [_exe("topside"), "console", "--port", str(self.console_port), "--connect",
                                    endpoint, "--arm-id", ARM_ID])
            print(f"\nconsole: http://127.0.0.1:{self.console_port} (open it in a browser while the run goes; "
                  f"if that port was taken, {self.log_dir / 'console.log'} names the one it got)", flush=True)
        self.transport = open_transport(f"zenoh:?connect={endpoint}")
        self.publisher = Publisher(self.transport, "experiment")
        self.transport.subscribe(keys.state(ARM_ID), self._on_sample)
        self.transport.subscribe(keys.sim(ARM_ID, "truth"), self._on_sample)
        self.transport.subscribe(keys.event(ARM_ID), self._on_sample)  # (long before a calibration asks for one)
        seen = threading.Event()
        self.transport.watch_liveliness(keys.alive(ARM_ID, "topside"), lambda key, alive: alive and seen.set())
        self._wait(seen.is_set, READY_TIMEOUT_S, "the topside node's liveliness token")
        self._wait(lambda: self.latest is not None and self.latest.mode == "ACTIVE" and self._truth is not None,
                   READY_TIMEOUT_S, "the arm to be zeroed and ACTIVE")
        if self.zero_level:  # zeroed level: now the vehicle tilts to its working attitude
            tilt_to(self.plant, self.sim_command, self.advance)
        if self.calibrate:
            self._calibrate()
        self._t0 = time.monotonic()

    def _calibrate(self) -> None:
        """``topside calibrate`` on the twin, as an operator would, before the windows (not counted in them)."""
        self.publisher.send(keys.cmd_mode(ARM_ID), ModeCommand(mode="calibrate", reason="experiment --calibrate"))

        def events() -> list[Event]:
            with self._lock:
                return list(self._events)

        operator = CalibrationOperator(events, self.sim_command)
        self._wait(operator.poll, CALIBRATE_TIMEOUT_S, "topside calibrate to end")
        event = operator.poll()
        self.calibration = {"event": event.code, "text": event.text}
        if event.code != "calibrated":  # as on the arm: the operator goes on with the nominal model
            log.warning("topside calibrate: %s: %s", event.code, event.text)
        self.advance(2.0)

    def _spawn(self, name: str, argv: list[str]) -> None:
        self.procs.append((name, Managed(name, argv, self.log_dir / f"{name}.log").start().proc))

    def _wait(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            self._check_alive()
            if time.monotonic() > deadline:
                raise ExperimentError(f"timed out after {timeout_s:.0f} s waiting for {what}"
                                      f"{self._log_tail()}")
            self._wake.wait(0.05)

    def _check_alive(self) -> None:
        for name, proc in self.procs:
            if proc.poll() is not None:
                raise ExperimentError(f"{name} exited with code {proc.returncode}{self._log_tail()}")

    def _log_tail(self) -> str:
        parts = []
        for name, _ in self.procs:
            path = self.log_dir / f"{name}.log"
            with contextlib.suppress(OSError):
                lines = path.read_text(errors="replace").strip().splitlines()[-5:]
                if lines:
                    parts.append(f"\n--- {name} ({path}):\n" + "\n".join(lines))
        return "".join(parts)

    def close(self) -> None:
        transport, self.transport = self.transport, None
        if transport is not None:
            with contextlib.suppress(Exception):
                transport.close()
        procs, self.procs = self.procs, []
        for _, proc in reversed(procs):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGINT)
        for _, proc in reversed(procs):
            try:
                proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(STOP_TIMEOUT_S)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> ZenohDriver:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- data -------------------------------------------------------------------------------------------
    def _on_sample(self, sample) -> None:
        try:
            message = decode(sample.payload)
        except ProtocolError:
            return
        now = time.monotonic()
        with self._lock:
            if isinstance(message, Event):
                self._events.append(message)
            elif isinstance(message, SimTruth):
                self._truth = message
            elif isinstance(message, ArmState):
                self.latest = message
                truth = self._truth
                n = len(message.q)
                if truth is None or n == 0 or len(message.q_d) != n or len(truth.q) != n \
                        or len(message.tip_xyz_m) != 3:
                    return
                self._rows.append((now, message.q, truth.q, message.q_d, message.tip_xyz_m, truth.tip_xyz_m,
                                   message.payload_kg))

    # -- the play() driver interface ------------------------------------------------------------------
    def clock_s(self) -> float:
        return time.monotonic() - self._t0

    def advance(self, duration_s: float) -> None:
        deadline = time.monotonic() + duration_s
        while True:
            self._check_alive()
            if self.status is not None and self.latest is not None:
                self.status(self.latest)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._wake.wait(min(0.2, remaining))

    def goto_config(self, q_d: np.ndarray) -> None:
        values = np.asarray(q_d, float).reshape(-1)
        self.publisher.send(keys.cmd_setpoint(ARM_ID), Setpoint(id=next(self._setpoint_ids), kind="config",
                                                                 q_d=[float(v) for v in values]))

    def goto_task(self, xyz_m) -> None:
        self.publisher.send(keys.cmd_setpoint(ARM_ID), Setpoint(id=next(self._setpoint_ids), kind="task",
                                                                 t_d_m=[float(v) for v in xyz_m]))

    def sim_command(self, action: str, **params: float) -> None:
        self.publisher.send(keys.sim(ARM_ID, "cmd"), SimCommand(action=action, params=params))

    def recording(self, start_s: float) -> Recording:
        with self._lock:
            rows = list(self._rows)
        t = np.array([r[0] - self._t0 for r in rows], float)
        keep = t >= start_s
        if not np.any(keep):
            raise ExperimentError("no ArmState with twin truth was received during the experiment")
        rows = [r for r, k in zip(rows, keep, strict=True) if k]

        def arr(i, shape):
            return np.array([r[i] for r in rows], float).reshape(len(rows), *shape)

        n = len(rows[0][1]) // 2
        return Recording(t_s=t[keep] - start_s, q=arr(1, (n, 2)), q_true=arr(2, (n, 2)), q_d=arr(3, (n, 2)),
                         tip=arr(4, (3,)), tip_true=arr(5, (3,)), payload_kg=arr(6, ()))


def format_status(state: ArmState, label: str = "") -> str:
    """One line: mode, window label, then phi/theta vs goal per segment in degrees."""
    parts = [f"{state.mode:<7}", f"{label:<12}"]
    for i in range(len(state.q) // 2):
        p, t = math.degrees(state.q[2 * i]), math.degrees(state.q[2 * i + 1])
        pd, td = math.degrees(state.q_d[2 * i]), math.degrees(state.q_d[2 * i + 1])
        parts.append(f"s{i + 1} phi {p:6.1f}/{pd:6.1f} theta {t:5.1f}/{td:5.1f}")
    return "  ".join(parts)
