"""``topside soak``: the split system under random set-points, faults and hostile input for a long time.

Real processes on 127.0.0.1 (:class:`lab.launch.SplitSystem`: router, ``arm-twin``, ``subsea-node
--sim``, ``topside run --sim --auto-zero --calibration OUT/processes/calibration.json``: zeroed once at
the start, and a restarted topside takes that zero back where the arm stands) and a
:class:`recording.recorder.Recorder` on ``arm/**`` into ``OUT/soak.mcap``. With ``--calibrate`` the arm is first
calibrated as an operator does before a shift (``topside calibrate``: its postures, the vehicle turned a full circle
for each compass swing it asks for); the fit is saved beside the zero, so a restarted topside takes it back too, and
the soak's minutes start after it. One cycle: a random reachable
goal (configuration space: theta per segment uniform in 0..GOAL_THETA_MAX_DEG, phi uniform; or task
space: the tip of such a configuration, which the IK may reach by another one), wait for it, a
random idle time, then one fault drawn at random (seeded) from :data:`FAULTS`, held for a random
duration, cleared, and the return to the goal awaited. Faults run one at a time, so each detection and
recovery is attributed to one cause.

Invariants (a :class:`Checker` subscribed to state, event, sim/truth and imu, plus process polling):

``processes_alive``
    no process exits unless the soak stopped it; the topside exits with code 0 on SIGTERM.
``no_motion_while_imu_stale_or_invalid``
    while ArmState says mode != ACTIVE with an ``imu_stale`` or ``imu_invalid`` cause (and no
    ``servo_fault``: a rebooted servo is limp), the present positions, after HOLD_SETTLE_S for the last
    step to finish, stay within +-HOLD_TICKS_TOL of where they were then. One violation per episode.
``tension_below_tau_max``
    no true tendon tension (SimTruth) above ``tau_max_N`` of the topside configuration (130 N).
``no_slack_while_active``
    while ACTIVE, no intact tendon reads a true tension below SLACK_N for longer than SLACK_MAX_S
    (a cut tendon is exempt until SLACK_GRACE_S after its repair).
``fault_detected_in_time``
    every fault produces one of its expected Event codes (and, for hold faults, an ArmState in HOLD)
    within its detection limit (:data:`FAULTS`, ``limit_ms``), measured by the checker from the
    injection to the later of the two.
``returns_to_goal``
    after each fault is cleared the arm is ACTIVE again and its true tip within GOAL_TIP_TOL_M of the
    goal within RECOVER_S.
``recording_gaps_explained``
    every sequence gap in the recording lies inside a fault's window (injection - GAP_MARGIN_S to
    recovery + GAP_MARGIN_S); a restarted publisher is a new ``src``, not a gap. Exception, counted
    apart as ``congestion_drops``: a gap of at most STREAM_DROP_MAX samples on a best-effort stream
    (imu, state, sim/*: published with Zenoh's DROP congestion control, latest wins, by design). Gaps
    on reliable keys (commands, events) and longer stream gaps are always violations.

``OUT/summary.json`` and ``OUT/summary.md`` report the faults injected (per kind), the invariants
(``{"held", "violations"}``), the worst detection time per fault kind and the thresholds above.
Environment: ``SOAK_ARM_ID`` (default ``soak``), ``SOAK_MAX_FAULTS`` (stop after that many faults) and
``SOAK_KINDS`` (comma-separated fault kinds taken in turn instead of random draws).
"""

from __future__ import annotations

import json
import logging
import math
import os
import random
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np

from lab.launch import SplitSystem
from lab.operator import CalibrationOperator
from protocol import (
    ArmState,
    Event,
    ImuBatch,
    ModeCommand,
    ProtocolError,
    Setpoint,
    SimCommand,
    SimTruth,
    decode,
    encode,
    keys,
)
from protocol.transport import Publisher, is_stream_key
from recording.recorder import Recorder
from sim.plant import Plant, PlantError
from topside.calibrate import CALIBRATE_DONE
from topside.config import TopsideConfig, load_config

log = logging.getLogger(__name__)

HOLD_SETTLE_S = 0.3
HOLD_TICKS_TOL = 2
SLACK_N = 0.05
SLACK_MAX_S = 2.0
SLACK_GRACE_S = 5.0
GOAL_THETA_MAX_DEG = 35.0
GOAL_TIP_TOL_M = 0.03
GOAL_SETTLE_S = 0.3
ESTIMATE_EVERY = 25
"""Keep the estimate-vs-truth tip error of one ArmState in this many (2 Hz at 50 Hz control)."""
REACH_S = 25.0
RECOVER_S = 25.0
GAP_MARGIN_S = 2.0
START_S = 90.0
CALIBRATE_S = 400.0
"""Wall-clock seconds allowed for ``topside calibrate`` (``--calibrate``): its postures and two compass swings."""
FLOOD_HZ = 1000.0
STREAM_DROP_MAX = 5

INVARIANTS = ("processes_alive", "no_motion_while_imu_stale_or_invalid", "tension_below_tau_max",
              "no_slack_while_active", "fault_detected_in_time", "returns_to_goal", "recording_gaps_explained")


@dataclass(frozen=True)
class FaultKind:
    """A fault: the Event codes that report it, whether the arm must HOLD, the detection limit."""

    codes: tuple[str, ...]
    hold: bool
    limit_ms: float
    weight: float = 1.0
    what: str = ""


FAULTS: dict[str, FaultKind] = {
    "subsea_kill": FaultKind(("subsea_lost", "imu_stale"), True, 150.0, 1.0,
                             "SIGKILL the subsea node, restart it 1-3 s later"),
    "subsea_freeze": FaultKind(("imu_stale", "subsea_lost"), True, 1000.0, 1.0,
                               "SIGSTOP the subsea node 1.5-3 s (tether cut), then SIGCONT"),
    "imu_nack": FaultKind(("imu_invalid", "imu_stale"), True, 150.0, 1.0, "an IMU NACKs 0.5-2 s"),
    "imu_zeros": FaultKind(("imu_invalid",), True, 150.0, 1.0, "an IMU reads zeros 0.5-2 s"),
    "imu_reset": FaultKind(("imu_invalid", "imu_stale"), True, 150.0, 1.0, "a BNO055 power-on reset"),
    "servo_crc": FaultKind(("servo_fault",), True, 500.0, 1.0, "a servo corrupts its next 20 status CRCs"),
    "servo_overload": FaultKind(("servo_fault",), True, 500.0, 1.0, "a servo reports an overload error"),
    "loadcell_disconnect": FaultKind(("loadcell_fault",), True, 150.0, 1.0, "a load cell unplugged 0.5-2 s"),
    "tendon_break": FaultKind(("tendon_broken",), True, 3000.0, 0.7, "a tendon cut 2-4 s, then repaired"),
    "malformed_burst": FaultKind(("bad_command",), False, 500.0, 1.0, "random and truncated bytes on every key"),
    "hostile_burst": FaultKind(("bad_command", "replayed_message"), False, 500.0, 1.0,
                               "huge arrays, NaN, wrong version, wrong types, replays on every key"),
    "setpoint_flood": FaultKind(("setpoint_accepted",), False, 1000.0, 0.7,
                                "set-points at 1 kHz for 1-3 s (limit: last one adopted after the flood)"),
    "topside_restart": FaultKind(("calibration_loaded",), False, 30000.0, 0.4,
                                 "topside SIGTERM then started where the arm stands, its zero taken back from "
                                 "the calibration file, the goal sent again (limit: ACTIVE again)"),
}


@dataclass
class Invariant:
    violations: int = 0
    details: list[str] = field(default_factory=list)

    def fail(self, text: str) -> None:
        self.violations += 1
        if len(self.details) < 50:
            self.details.append(text)
        log.warning("invariant violated: %s", text)


class Checker:
    """Watches the system's topics and checks the continuous invariants (see the module docstring)."""

    def __init__(self, transport, arm_id: str, tau_max_N: float, n_tendons: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.arm_id = arm_id
        self.tau_max_N = tau_max_N
        self.clock = clock
        self.lock = threading.Lock()
        self.invariants = {name: Invariant() for name in INVARIANTS}
        self.state: ArmState | None = None
        self.state_src = ""
        self.truth: SimTruth | None = None
        self.events: list[tuple[float, Event]] = []
        self.holds: list[float] = []
        self.last_not_hold = -math.inf
        self.imu_payload: bytes | None = None
        self.max_tension_N = 0.0
        self.broken: dict[int, float] = {}
        """Tendon -> time until which it is exempt from the slack check (inf while cut)."""
        self._over = np.zeros(n_tendons, bool)
        self._slack_since = np.full(n_tendons, np.nan)
        self._slack_reported = np.zeros(n_tendons, bool)
        self._episode: tuple[str, float] | None = None
        self._episode_ref: list[int] | None = None
        self._episode_failed = False
        self.max_hold_drift_ticks = 0
        self.estimate_errors: dict[str, list[tuple[float, float]]] = {"shape": [], "pcc": []}
        """(time, |topside's tip estimate - twin's true tip| in m) while ACTIVE, one every ESTIMATE_EVERY states:
        under "shape" the shape estimate's tip (``ArmState.tip_est_xyz_m``, the one the improved law controls),
        under "pcc" the PCC one (``tip_xyz_m``)."""
        self._states = 0
        self._handles = [transport.subscribe(keys.state(arm_id), self._on),
                         transport.subscribe(keys.event(arm_id), self._on),
                         transport.subscribe(keys.sim(arm_id, "truth"), self._on),
                         transport.subscribe(keys.imu(arm_id), self._on)]

    def close(self) -> None:
        for handle in self._handles:
            handle.close()
        self._handles.clear()

    def _on(self, sample) -> None:
        try:
            message = decode(sample.payload)
        except ProtocolError:
            return
        now = self.clock()
        with self.lock:
            if isinstance(message, ArmState) and message.src.startswith("topside:"):
                self._on_state(now, message)
            elif isinstance(message, Event) and message.src.startswith("topside:"):
                self.events.append((now, message))
            elif isinstance(message, SimTruth) and message.src.startswith("twin:"):
                self._on_truth(now, message)
            elif isinstance(message, ImuBatch) and message.src.startswith("subsea"):
                self.imu_payload = sample.payload

    def _on_state(self, now: float, st: ArmState) -> None:
        if st.mode == "HOLD" and (self.state is None or self.state.mode != "HOLD" or self.state_src != st.src):
            self.holds.append(now)
        if st.mode != "HOLD":
            self.last_not_hold = now
        self.state, self.state_src = st, st.src
        self._states += 1
        if st.mode == "ACTIVE" and self.truth is not None and self._states % ESTIMATE_EVERY == 0:
            for name, tip in (("shape", st.tip_est_xyz_m), ("pcc", st.tip_xyz_m)):
                if len(tip) == 3:
                    error_m = float(np.linalg.norm(np.subtract(tip, self.truth.tip_xyz_m)))
                    self.estimate_errors[name].append((now, error_m))
        imu_bad = any(f.startswith(("imu_stale", "imu_invalid")) for f in st.faults)
        servo = any(f.startswith("servo_fault") for f in st.faults)
        if st.mode == "ACTIVE" or not imu_bad or servo or not st.motor_ticks:
            self._episode, self._episode_ref = None, None
            return
        if self._episode is None or self._episode[0] != st.src:
            self._episode, self._episode_ref, self._episode_failed = (st.src, now), None, False
            return
        if now - self._episode[1] < HOLD_SETTLE_S:
            return
        if self._episode_ref is None:
            self._episode_ref = list(st.motor_ticks)
            return
        drift = int(np.max(np.abs(np.subtract(st.motor_ticks, self._episode_ref))))
        self.max_hold_drift_ticks = max(self.max_hold_drift_ticks, drift)
        if drift > HOLD_TICKS_TOL and not self._episode_failed:
            self._episode_failed = True
            self.invariants["no_motion_while_imu_stale_or_invalid"].fail(
                f"motor ticks moved {drift} ticks in {st.mode} with {st.faults[:2]} "
                f"({now - self._episode[1]:.2f} s into the episode)")

    def _on_truth(self, now: float, truth: SimTruth) -> None:
        self.truth = truth
        tau = np.asarray(truth.tensions_N, dtype=float)
        if tau.size != self._over.size:
            return
        self.max_tension_N = max(self.max_tension_N, float(np.max(tau)))
        over = tau > self.tau_max_N
        for i in np.flatnonzero(over & ~self._over):
            self.invariants["tension_below_tau_max"].fail(f"tendon {i} true tension {tau[i]:.1f} N above "
                                                          f"tau_max {self.tau_max_N:g} N")
        self._over = over
        active = self.state is not None and self.state.mode == "ACTIVE"
        exempt = np.array([self.broken.get(i, -1.0) > now for i in range(tau.size)])
        slack = (tau < SLACK_N) & active & ~exempt
        self._slack_since[~slack] = np.nan
        self._slack_reported[~slack] = False
        self._slack_since[slack & np.isnan(self._slack_since)] = now
        long = slack & (now - np.nan_to_num(self._slack_since, nan=now) > SLACK_MAX_S) & ~self._slack_reported
        for i in np.flatnonzero(long):
            self._slack_reported[i] = True
            self.invariants["no_slack_while_active"].fail(f"tendon {i} slack ({tau[i]:.3f} N) for more than "
                                                          f"{SLACK_MAX_S:g} s while ACTIVE")

    # -- queries (soak thread) ---------------------------------------------------------------------------
    def mode(self) -> str | None:
        with self.lock:
            return None if self.state is None else self.state.mode

    def first_event(self, since: float, codes: tuple[str, ...]) -> float | None:
        with self.lock:
            return next((t for t, e in self.events if t >= since and e.code in codes), None)

    def events_since(self, since: float, codes: tuple[str, ...]) -> list[Event]:
        """The topside's Events with one of ``codes`` seen at or after ``since``, oldest first."""
        with self.lock:
            return [e for t, e in self.events if t >= since and e.code in codes]

    def first_hold(self, since: float) -> float | None:
        """When the arm entered HOLD after ``since``; ``since`` itself if it was holding already then (a
        fault that strikes an arm already held for another cause is detected by its event alone)."""
        with self.lock:
            entered = next((t for t in self.holds if t >= since), None)
            if entered is None and self.state is not None and self.state.mode == "HOLD" \
                    and self.last_not_hold < since:
                return since
            return entered

    def tip_error_m(self, goal_tip: np.ndarray) -> float:
        with self.lock:
            if self.truth is None:
                return math.inf
            return float(np.linalg.norm(np.asarray(self.truth.tip_xyz_m) - goal_tip))


class Soak:
    """One soak run; see the module docstring."""

    def __init__(self, *, minutes: float, seed: int, out: str | Path, arm_id: str = "soak",
                 max_faults: int | None = None, kinds: list[str] | None = None,
                 config_file: str | Path | None = None, plant_file: str | Path | None = None,
                 calibrate: bool = False) -> None:
        self.minutes = minutes
        self.calibrate = calibrate
        """Run ``topside calibrate`` once the arm is first ACTIVE, before the first goal (not in ``minutes``)."""
        self.calibration: dict | None = None
        """How that calibration ended: the event's code and text, and how long it took."""
        self._soak_start_s = -math.inf
        """When the first goal was sent (monotonic): the soak's own figures count from there."""
        self.seed = seed
        self.out = Path(out)
        self.arm_id = arm_id
        self.max_faults = max_faults
        self.kinds = kinds
        """If given, these fault kinds in turn instead of random draws."""
        self.rng = random.Random(seed)
        self.config_file = None if config_file is None else Path(config_file).resolve()
        """The topside TOML the topside runs with (its limits are the checker's); None: the defaults."""
        self.plant_file = None if plant_file is None else Path(plant_file).resolve()
        """The twin's plant file (its mechanics model among the rest); None: the twin's default plant."""
        self.config = load_config(self.config_file)
        self.geometry = self.config.geometry
        self.faults: list[dict] = []
        self.expected_down: set[str] = set()
        self._down_lock = threading.Lock()
        self.goal_q, self.goal_task = np.zeros((self.geometry.n_segments, 2)), False
        self.goal_tip = np.array(self.geometry.tip(self.goal_q)[:3, 3])
        self.goal_id = 0
        self.goals_sent = 0
        self.goals_reached = 0
        self._last_setpoint: bytes | None = None
        self._stop = threading.Event()

    def topside_args(self, calibration: Path) -> tuple[str, ...]:
        """What the soaked ``topside run`` is given beyond SplitSystem's own arguments."""
        config = ("--config", str(self.config_file)) if self.config_file is not None else ()
        return ("--calibration", str(calibration), *config)

    # -- run ---------------------------------------------------------------------------------------------
    def run(self) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        t_start = time.monotonic()
        # The topside keeps its zero in a file, as on the boat: a restarted one takes it back where the arm
        # stands instead of zeroing a bent arm.
        calibration = (self.out / "processes" / "calibration.json").resolve()
        calibration.unlink(missing_ok=True)
        with SplitSystem(arm_id=self.arm_id, workdir=self.out / "processes", plant=self.plant_file,
                         topside_args=self.topside_args(calibration)) as system:
            self.system = system
            system.start()
            rec_transport, transport = system.client(), system.client()
            recorder = Recorder(rec_transport, "arm/**", self.out / "soak.mcap").start()
            self.transport = transport
            self.operator = Publisher(transport, "operator")
            self.checker = Checker(transport, self.arm_id, self.config.limits.tau_max_N, self.geometry.n_tendons)
            poller = threading.Thread(target=self._poll_processes, name="soak-poll", daemon=True)
            poller.start()
            try:
                self._wait(lambda: self.checker.mode() == "ACTIVE", START_S, "ACTIVE after auto-zero")
                if self.calibrate:
                    self._calibrate()
                self._soak_start_s = time.monotonic()
                deadline = self._soak_start_s + self.minutes * 60.0
                while time.monotonic() < deadline and (self.max_faults is None or len(self.faults) < self.max_faults):
                    self._cycle()
            finally:
                self._stop.set()
                poller.join(2.0)
                self.checker.close()
                report = recorder.close()
                transport.close()
                rec_transport.close()
                codes = system.stop()
        wall_s = time.monotonic() - t_start
        self._check_gaps(report)
        for name, code in codes.items():
            if code not in (0, None):
                self.checker.invariants["processes_alive"].fail(f"{name} exited with {code} on the final stop")
        summary = self._summary(wall_s, report, codes)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        (self.out / "summary.md").write_text(markdown(summary))
        return summary

    def _calibrate(self) -> None:
        """``topside calibrate``, as an operator runs it before a shift: the ``calibrate`` mode request, the vehicle
        turned a full circle each time the topside asks for a compass swing, and the fit's end awaited. A fit that
        fails or is refused leaves the nominal model in force, as on the arm; the soak goes on either way."""
        t0 = time.monotonic()
        self.operator.send(keys.cmd_mode(self.arm_id), ModeCommand(mode="calibrate", reason="soak --calibrate"))
        operator = CalibrationOperator(lambda: self.checker.events_since(t0, ("calibrate_swing", *CALIBRATE_DONE)),
                                       self.sim_cmd)
        self._wait(lambda: operator.poll() is not None, CALIBRATE_S, "topside calibrate to end")
        done = operator.poll()
        self.calibration = {"event": done.code if done else None, "text": done.text if done else "timed out",
                            "seconds": round(time.monotonic() - t0, 1)}
        log.info("topside calibrate: %s", self.calibration)
        self._wait(lambda: self.checker.mode() == "ACTIVE", START_S, "ACTIVE after topside calibrate")

    def _wait(self, condition: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.005) -> float | None:
        """Time the condition became true (monotonic), or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            if condition():
                return time.monotonic()
            if time.monotonic() > deadline:
                if what:
                    log.warning("timed out after %.1f s waiting for %s", timeout_s, what)
                return None
            time.sleep(poll_s)

    def _poll_processes(self) -> None:
        while not self._stop.wait(0.1):
            for name, managed in self.system.processes.items():
                with self._down_lock:
                    if name in self.expected_down:
                        continue
                    if managed.proc is not None and not managed.alive():
                        code = managed.proc.returncode
                        self.checker.invariants["processes_alive"].fail(
                            f"{name} exited unexpectedly with {code}: {managed.output()[-400:]!r}")
                        managed.start()

    # -- goals -------------------------------------------------------------------------------------------
    def _random_q(self) -> np.ndarray:
        n = self.geometry.n_segments
        return np.array([[self.rng.uniform(-math.pi, math.pi), math.radians(self.rng.uniform(0, GOAL_THETA_MAX_DEG))]
                         for _ in range(n)])

    def send_goal(self, q: np.ndarray | None = None, *, task: bool = False) -> None:
        q = self._random_q() if q is None else q
        self.goal_q, self.goal_task = q, task
        tip = np.asarray(self.geometry.tip(q)[:3, 3], dtype=float)
        self.goal_id += 1
        if task:
            sp = Setpoint(id=self.goal_id, kind="task", t_d_m=tip.tolist())
        else:
            sp = Setpoint(id=self.goal_id, kind="config", q_d=q.reshape(-1).tolist())
        sent = self.operator.send(keys.cmd_setpoint(self.arm_id), sp)
        self._last_setpoint = encode(sent)
        self.goal_tip = tip
        self.goals_sent += 1

    def at_goal(self) -> bool:
        return self.checker.mode() == "ACTIVE" and self.checker.tip_error_m(self.goal_tip) < GOAL_TIP_TOL_M

    def wait_goal(self, timeout_s: float) -> bool:
        """At the goal and staying there GOAL_SETTLE_S."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._wait(self.at_goal, deadline - time.monotonic(), "the goal", 0.02) is None:
                return False
            if self._wait(lambda: not self.at_goal(), GOAL_SETTLE_S, "", 0.02) is None:
                return True
        return False

    # -- one cycle -----------------------------------------------------------------------------------------
    def _cycle(self) -> None:
        self.send_goal(task=self.rng.random() < 0.4)
        if self.wait_goal(REACH_S):
            self.goals_reached += 1
        time.sleep(self.rng.uniform(0.2, 2.0))  # the fault's random time
        if self.kinds:
            kind = self.kinds[len(self.faults) % len(self.kinds)]
        else:
            kinds = list(FAULTS)
            kind = self.rng.choices(kinds, weights=[FAULTS[k].weight for k in kinds])[0]
        record = {"kind": kind, "t_inject_ns": time.time_ns()}
        t0 = time.monotonic()
        getattr(self, f"_fault_{kind}")(record, t0)
        record.setdefault("detection_ms", None)
        self._check_detection(kind, record)
        t_clear = time.monotonic()
        recovered = self.wait_goal(RECOVER_S)
        record["recovered"] = recovered
        record["recovery_s"] = round(time.monotonic() - t_clear, 3) if recovered else None
        record["t_end_ns"] = time.time_ns()
        if not recovered:
            self.checker.invariants["returns_to_goal"].fail(
                f"{kind}: not back at the goal (ACTIVE, tip within {GOAL_TIP_TOL_M * 1e3:.0f} mm) within "
                f"{RECOVER_S:g} s (mode {self.checker.mode()}, tip error "
                f"{self.checker.tip_error_m(self.goal_tip) * 1e3:.0f} mm)")
        self.faults.append(record)
        log.info("fault %d %s: %s", len(self.faults), kind, record)

    def _detect(self, record: dict, t0: float, kind: str, timeout_s: float = 5.0) -> None:
        """Wait for the fault's event (and HOLD) after ``t0``; store the detection time."""
        spec = FAULTS[kind]
        t_event = self._wait(lambda: self.checker.first_event(t0, spec.codes) is not None, timeout_s, kind)
        t_event = self.checker.first_event(t0, spec.codes) if t_event is not None else None
        t_hold = self.checker.first_hold(t0) if spec.hold else t0
        if spec.hold and t_hold is None:
            found = self._wait(lambda: self.checker.first_hold(t0) is not None, 1.0, f"HOLD after {kind}")
            t_hold = self.checker.first_hold(t0) if found is not None else None
        if t_event is None or t_hold is None:
            record["detection_ms"] = None
            record["missing"] = ("event" if t_event is None else "") + (" HOLD" if t_hold is None else "")
            return
        record["detection_ms"] = round((max(t_event, t_hold) - t0) * 1e3, 1)

    def _check_detection(self, kind: str, record: dict) -> None:
        spec = FAULTS[kind]
        ms = record.get("detection_ms")
        if ms is None:
            self.checker.invariants["fault_detected_in_time"].fail(
                f"{kind}: no {'/'.join(spec.codes)} event{' or HOLD' if spec.hold else ''} seen "
                f"({record.get('missing', '')})")
        elif ms > spec.limit_ms:
            self.checker.invariants["fault_detected_in_time"].fail(
                f"{kind}: detected after {ms:.0f} ms (limit {spec.limit_ms:g} ms)")

    def sim_cmd(self, action: str, **params: float) -> None:
        self.operator.send(keys.sim(self.arm_id, "cmd"), SimCommand(action=action, params=params))

    def _imu_sensor(self) -> int:
        return self.rng.choice(self.config.imu_ids)

    # -- the faults (each injects at t0, detects, clears) ---------------------------------------------------
    def _fault_subsea_kill(self, record: dict, t0: float) -> None:
        with self._down_lock:
            self.expected_down.add("subsea")
        t0 = time.monotonic()
        self.system["subsea"].kill()
        self._detect(record, t0, "subsea_kill")
        time.sleep(self.rng.uniform(1.0, 3.0))
        self.system["subsea"].start()
        with self._down_lock:
            self.expected_down.discard("subsea")

    def _fault_subsea_freeze(self, record: dict, t0: float) -> None:
        freeze_s = self.rng.uniform(1.5, 3.0)
        record["freeze_s"] = round(freeze_s, 2)
        self.system["subsea"].signal(signal.SIGSTOP)
        t0 = time.monotonic()
        self._detect(record, t0, "subsea_freeze", timeout_s=freeze_s)
        found = self._wait(lambda: self.checker.first_event(t0, ("subsea_lost",)) is not None,
                           max(0.0, t0 + freeze_s - time.monotonic()), "lease expiry")
        record["lease_expiry_ms"] = round((self.checker.first_event(t0, ("subsea_lost",)) - t0) * 1e3, 1) \
            if found is not None else None
        self._wait(lambda: False, max(0.0, t0 + freeze_s - time.monotonic()), "", 0.05)
        self.system["subsea"].signal(signal.SIGCONT)

    def _imu_fault(self, record: dict, t0: float, action: str, clear_after: tuple[float, float]) -> None:
        sensor = self._imu_sensor()
        record["sensor"] = sensor
        t0 = time.monotonic()
        self.sim_cmd(action, sensor=sensor)
        self._detect(record, t0, action)
        time.sleep(self.rng.uniform(*clear_after))
        self.sim_cmd("imu_clear", sensor=sensor)

    def _fault_imu_nack(self, record: dict, t0: float) -> None:
        self._imu_fault(record, t0, "imu_nack", (0.3, 1.8))

    def _fault_imu_zeros(self, record: dict, t0: float) -> None:
        self._imu_fault(record, t0, "imu_zeros", (0.3, 1.8))

    def _fault_imu_reset(self, record: dict, t0: float) -> None:
        sensor = self._imu_sensor()
        record["sensor"] = sensor
        t0 = time.monotonic()
        self.sim_cmd("imu_reset", sensor=sensor)
        self._detect(record, t0, "imu_reset")

    def _servo_id(self) -> int:
        return self.rng.choice(self.config.servo.ids)

    def _fault_servo_crc(self, record: dict, t0: float) -> None:
        record["id"] = servo = self._servo_id()
        t0 = time.monotonic()
        self.sim_cmd("servo_crc", id=servo, count=20)
        self._detect(record, t0, "servo_crc")

    def _fault_servo_overload(self, record: dict, t0: float) -> None:
        record["id"] = servo = self._servo_id()
        t0 = time.monotonic()
        self.sim_cmd("servo_overload", id=servo)
        self._detect(record, t0, "servo_overload")

    def _fault_loadcell_disconnect(self, record: dict, t0: float) -> None:
        record["channel"] = channel = self.rng.randrange(self.geometry.n_tendons)
        t0 = time.monotonic()
        self.sim_cmd("loadcell_disconnect", channel=channel)
        self._detect(record, t0, "loadcell_disconnect")
        time.sleep(self.rng.uniform(0.3, 1.8))
        self.sim_cmd("loadcell_reconnect", channel=channel)

    def _fault_tendon_break(self, record: dict, t0: float) -> None:
        record["tendon"] = tendon = self.rng.randrange(self.geometry.n_tendons)
        with self.checker.lock:
            self.checker.broken[tendon] = math.inf
        t0 = time.monotonic()
        self.sim_cmd("tendon_break", tendon=tendon)
        self._detect(record, t0, "tendon_break", timeout_s=FAULTS["tendon_break"].limit_ms / 1e3 + 2.0)
        time.sleep(self.rng.uniform(0.5, 2.0))
        self.sim_cmd("tendon_repair", tendon=tendon)
        with self.checker.lock:
            self.checker.broken[tendon] = time.monotonic() + SLACK_GRACE_S
        # The operator acknowledges: 'run' re-arms control once the tendon carries tension again.
        time.sleep(0.2)
        self.operator.send(keys.cmd_mode(self.arm_id), ModeCommand(mode="run", reason="tendon repaired"))

    def _all_keys(self) -> list[str]:
        a = self.arm_id
        return [keys.cmd_setpoint(a), keys.cmd_mode(a), keys.cmd_stiffness(a), keys.cmd(a, "bogus"), keys.imu(a),
                keys.sim(a, "cmd"), keys.sim(a, "imu"), keys.sim(a, "load_cells"), keys.sim(a, "truth"),
                keys.state(a), keys.event(a)]

    def _fault_malformed_burst(self, record: dict, t0: float) -> None:
        valid = encode(Setpoint(id=1, kind="config", q_d=[0.0] * 6))
        sent = 0
        t0 = time.monotonic()
        for _ in range(self.rng.randint(3, 8)):
            for key in self._all_keys():
                choice = self.rng.randrange(4)
                if choice == 0:
                    data = self.rng.randbytes(self.rng.randint(0, 2000))
                elif choice == 1:
                    data = valid[: self.rng.randint(0, len(valid) - 1)]
                elif choice == 2:
                    data = msgpack.packb([1, 2, 3])
                else:
                    data = b"\xc1" * self.rng.randint(1, 64)  # never-used MessagePack byte
                self.transport.publish(key, data)
                sent += 1
        record["messages"] = sent
        self._detect(record, t0, "malformed_burst")

    def _hostile(self, key: str) -> list[bytes]:
        """Well-formed MessagePack that the schema must reject (or, for replays, the sequence check)."""
        src = "soak-hostile:0000"
        head = {"v": 1, "seq": self.rng.randint(1, 2**40), "t_ns": time.time_ns(), "src": src}
        nan = float("nan")
        out = [msgpack.packb({**head, "type": "Setpoint", "id": 1, "kind": "config", "q_d": [0.0] * 200_000}),
               msgpack.packb({**head, "type": "Setpoint", "id": 1, "kind": "config", "q_d": [nan] * 6}),
               msgpack.packb({**head, "v": 99, "type": "Setpoint", "id": 1, "kind": "config", "q_d": [0.0] * 6}),
               msgpack.packb({**head, "type": "ModeCommand", "mode": "explode"}),
               msgpack.packb({**head, "type": "StiffnessCommand", "pretension_N": [nan, 1e300, -5.0]}),
               msgpack.packb({**head, "type": "ImuBatch", "sensors": [{"id": 0, "w": nan}] * 3}),
               msgpack.packb({**head, "type": "ImuBatch", "sensors": [{"id": 0, "w": 1.0}] * 100_000}),
               msgpack.packb({**head, "type": "SimCommand", "action": "payload", "params": {"mass_kg": nan}}),
               msgpack.packb({**head, "type": "SimImu", "quats": [nan] * 12}),
               msgpack.packb({**head, "type": "SimLoadCells", "volts": [1e9] * 12}),
               msgpack.packb({**head, "type": "ArmState", "mode": "ACTIVE", "q": [nan] * 6}),
               msgpack.packb({**head, "type": "Event", "level": "info", "code": "x" * 10_000}),
               msgpack.packb({**head, "type": "NoSuchMessage"}),
               msgpack.packb({**head, "type": "Setpoint", "id": -1, "kind": "config", "q_d": "not a list"})]
        if key.endswith("/cmd/setpoint") and self._last_setpoint is not None:
            out.append(self._last_setpoint)  # a replay: same src, same seq
        if key.endswith("/imu") and not key.endswith("/sim/imu"):
            with self.checker.lock:
                if self.checker.imu_payload is not None:
                    out.append(self.checker.imu_payload)
        if key.endswith(("/cmd/mode", "/cmd/stiffness")):
            out.append(encode(Event(level="info", code="wrong_type", src=src)))  # valid, but not a command
        return out

    def _fault_hostile_burst(self, record: dict, t0: float) -> None:
        sent = 0
        t0 = time.monotonic()
        for _ in range(self.rng.randint(1, 3)):
            for key in self._all_keys():
                for data in self._hostile(key):
                    self.transport.publish(key, data)
                    sent += 1
        record["messages"] = sent
        self._detect(record, t0, "hostile_burst")
        record["replay_seen"] = self.checker.first_event(t0, ("replayed_message",)) is not None

    def _fault_setpoint_flood(self, record: dict, t0: float) -> None:
        duration_s = self.rng.uniform(1.0, 3.0)
        base = self._random_q()
        period = 1.0 / FLOOD_HZ
        sent = 0
        t_start = time.monotonic()
        next_t = t_start
        q = base
        while time.monotonic() - t_start < duration_s:
            q = base + np.array([[self.rng.uniform(-0.05, 0.05), 0.0] for _ in range(len(base))])
            self.send_goal(q)
            sent += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        t_end = time.monotonic()
        record["messages"] = sent
        record["rate_hz"] = round(sent / (t_end - t_start), 1)
        last = self.goal_id
        found = self._wait(lambda: self.checker.state is not None and self.checker.state.setpoint_id == last,
                           5.0, "the flood's last set-point adopted")
        if found is None or self.checker.first_event(t_start, ("setpoint_accepted",)) is None:
            record["detection_ms"] = None
            record["missing"] = "last set-point not adopted"
        else:
            record["detection_ms"] = round((found - t_end) * 1e3, 1)

    def _fault_topside_restart(self, record: dict, t0: float) -> None:
        with self._down_lock:
            self.expected_down.add("topside")
        code = self.system["topside"].stop()
        record["exit_code"] = code
        if code != 0:
            self.checker.invariants["processes_alive"].fail(f"topside exited with {code} on SIGTERM")
        t0 = time.monotonic()
        self.system["topside"].start()
        with self._down_lock:
            self.expected_down.discard("topside")
        old = self.checker.state_src
        found = self._wait(lambda: self.checker.state_src != old and self.checker.mode() == "ACTIVE",
                           FAULTS["topside_restart"].limit_ms / 1e3 + 10.0, "the restarted topside ACTIVE", 0.02)
        loaded = self.checker.first_event(t0, ("calibration_loaded",))
        if found is None or loaded is None:
            record["detection_ms"] = None
            record["missing"] = "not ACTIVE again" if found is None else "no calibration_loaded event"
        else:
            record["detection_ms"] = round((found - t0) * 1e3, 1)
        record["zeroed_again"] = self.checker.first_event(t0, ("zeroed",)) is not None
        # The new process holds where the arm stands; the operator gives it the goal again.
        self.send_goal(self.goal_q, task=self.goal_task)

    # -- after the run ---------------------------------------------------------------------------------------
    def _estimate_error_summary(self) -> dict:
        """How far the topside's tip estimates (the shape estimate's and the PCC one) are from the truth, and
        whether that grows over the run (a zero that drifts with the faults would show as a later median above
        the first). Counted from the first goal: a calibration's postures before it are not the soak's."""
        soak = {name: [e for e in errors if e[0] >= self._soak_start_s]
                for name, errors in self.checker.estimate_errors.items()}
        return {name: _error_figures(errors) for name, errors in soak.items() if errors}

    def _check_gaps(self, report) -> None:
        """A gap inside a fault's window is explained by it; a short gap on a best-effort stream outside
        every window is a congestion drop (counted, not a violation); anything else is a violation."""
        windows = [(f["t_inject_ns"] - GAP_MARGIN_S * 1e9, f.get("t_end_ns", f["t_inject_ns"]) + GAP_MARGIN_S * 1e9,
                    f["kind"]) for f in self.faults]
        self.gaps_explained: dict[str, int] = {}
        self.congestion_drops: dict[str, dict[str, int]] = {}
        for gap in report.gaps:
            cause = next((kind for lo, hi, kind in windows if lo <= gap.at_ns <= hi), None)
            if cause is not None:
                self.gaps_explained[cause] = self.gaps_explained.get(cause, 0) + 1
            elif is_stream_key(gap.key) and gap.missing <= STREAM_DROP_MAX:
                drops = self.congestion_drops.setdefault(gap.key, {"gaps": 0, "missing": 0})
                drops["gaps"] += 1
                drops["missing"] += gap.missing
            else:
                self.checker.invariants["recording_gaps_explained"].fail(
                    f"gap on {gap.key} src={gap.src}: seq {gap.from_seq} -> {gap.to_seq} outside any fault")

    def _summary(self, wall_s: float, report, codes) -> dict:
        per_kind: dict[str, int] = {}
        detection: dict[str, float | None] = {}
        for f in self.faults:
            per_kind[f["kind"]] = per_kind.get(f["kind"], 0) + 1
            ms = f.get("detection_ms")
            prev = detection.get(f["kind"], -1.0)
            detection[f["kind"]] = None if ms is None or prev is None else max(prev, ms)
        recovery = {}
        for f in self.faults:
            if f.get("recovery_s") is not None:
                recovery[f["kind"]] = max(recovery.get(f["kind"], 0.0), f["recovery_s"])
        lease = [f["lease_expiry_ms"] for f in self.faults if f.get("lease_expiry_ms") is not None]
        inv = self.checker.invariants
        return {
            "seed": self.seed, "minutes": self.minutes, "wall_time_s": round(wall_s, 1),
            "plant": None if self.plant_file is None else str(self.plant_file),
            "calibration": self.calibration,
            "faults_injected": {"count": len(self.faults), "per_kind": dict(sorted(per_kind.items()))},
            "invariants": {name: {"held": inv[name].violations == 0, "violations": inv[name].violations}
                           for name in INVARIANTS},
            "violation_details": {name: inv[name].details for name in INVARIANTS if inv[name].details},
            "detection_ms": dict(sorted(detection.items())),
            "detection_limit_ms": {k: v.limit_ms for k, v in FAULTS.items()},
            "worst_recovery_s": dict(sorted(recovery.items())),
            "worst_lease_expiry_ms": max(lease) if lease else None,
            "goals": {"sent": self.goals_sent, "reached_before_fault": self.goals_reached},
            "max_true_tension_N": round(self.checker.max_tension_N, 2),
            "max_hold_drift_ticks": self.checker.max_hold_drift_ticks,
            "estimate_tip_error_mm": self._estimate_error_summary(),
            "recording": {"path": str(self.out / "soak.mcap"), "messages": report.messages,
                          "gaps": len(report.gaps), "missing": report.missing, "malformed": report.malformed,
                          "duplicates": report.duplicates, "publisher_restarts": len(report.restarts),
                          "gaps_by_fault": self.gaps_explained, "congestion_drops": self.congestion_drops},
            "exit_codes": codes,
            "thresholds": thresholds(self.config),
            "topside_config": None if self.config_file is None else str(self.config_file),
            "faults": self.faults,
        }


ESTIMATE_NAMES = {"shape": "the shape estimate, which the improved law controls", "pcc": "PCC"}


def _error_figures(errors: list[tuple[float, float]]) -> dict:
    """Percentiles (mm) of (time, error in m) pairs, with the medians of the first and the last 5 minutes."""
    t = np.array([a for a, _ in errors])
    mm = np.array([b for _, b in errors]) * 1e3
    first, last = mm[t <= t[0] + 300.0], mm[t >= t[-1] - 300.0]
    return {"p50": round(float(np.median(mm)), 1), "p99": round(float(np.percentile(mm, 99)), 1),
            "max": round(float(mm.max()), 1), "p50_first_5_min": round(float(np.median(first)), 1),
            "p50_last_5_min": round(float(np.median(last)), 1), "samples": int(mm.size)}


def thresholds(config: TopsideConfig | None = None) -> dict[str, float]:
    config = config or TopsideConfig()
    return {"HOLD_SETTLE_S": HOLD_SETTLE_S, "HOLD_TICKS_TOL": HOLD_TICKS_TOL, "SLACK_N": SLACK_N,
            "SLACK_MAX_S": SLACK_MAX_S, "SLACK_GRACE_S": SLACK_GRACE_S, "GOAL_THETA_MAX_DEG": GOAL_THETA_MAX_DEG,
            "GOAL_TIP_TOL_M": GOAL_TIP_TOL_M, "GOAL_SETTLE_S": GOAL_SETTLE_S, "REACH_S": REACH_S,
            "RECOVER_S": RECOVER_S, "GAP_MARGIN_S": GAP_MARGIN_S, "FLOOD_HZ": FLOOD_HZ,
            "STREAM_DROP_MAX": STREAM_DROP_MAX,
            "tau_max_N": config.limits.tau_max_N,
            "imu_stale_s": config.safety.imu_stale_s}


def _calibration_line(calibration: dict | None) -> str:
    if calibration is None:
        return " Not calibrated (the nominal model, as zeroed)."
    return (f" Calibrated first (`topside calibrate`, {calibration['seconds']:.0f} s, not counted in the minutes): "
            f"{calibration['event'] or 'no end'}: {calibration['text']}")


def markdown(summary: dict) -> str:
    """The summary as Markdown tables."""
    plant = f"plant `{summary['plant']}`" if summary.get("plant") else "the twin's default plant"
    lines = [f"# Soak: seed {summary['seed']}, {summary['minutes']:g} min, wall time {summary['wall_time_s']:.0f} s",
             "", f"{summary['faults_injected']['count']} faults injected, on {plant}."
             + _calibration_line(summary.get("calibration")), "",
             "| fault | injected | worst detection (ms) | limit (ms) | worst recovery (s) | what |",
             "|---|---:|---:|---:|---:|---|"]
    per_kind = summary["faults_injected"]["per_kind"]
    for kind, spec in FAULTS.items():
        ms = summary["detection_ms"].get(kind)
        rec = summary["worst_recovery_s"].get(kind)
        lines.append(f"| {kind} | {per_kind.get(kind, 0)} | {'-' if ms is None else f'{ms:.0f}'} | "
                     f"{spec.limit_ms:g} | {'-' if rec is None else f'{rec:.1f}'} | {spec.what} |")
    lines += ["", "| invariant | held | violations |", "|---|---|---:|"]
    for name, v in summary["invariants"].items():
        lines.append(f"| {name} | {'yes' if v['held'] else 'NO'} | {v['violations']} |")
    lines += ["", "| threshold | value |", "|---|---:|"]
    lines += [f"| {k} | {v:g} |" for k, v in summary["thresholds"].items()]
    rec = summary["recording"]
    lines += ["", f"Recording {rec['path']}: {rec['messages']} messages, {rec['gaps']} gaps ({rec['missing']} "
              f"missing; by fault window {rec['gaps_by_fault']}; short drops on best-effort streams outside "
              f"any fault {rec['congestion_drops']}), {rec['malformed']} malformed, "
              f"{rec['duplicates']} duplicates, {rec['publisher_restarts']} publisher restarts.",
              f"Worst lease expiry of a frozen subsea node: {summary['worst_lease_expiry_ms']} ms. "
              f"Max true tension {summary['max_true_tension_N']} N; max drift in an IMU hold "
              f"{summary['max_hold_drift_ticks']} ticks.",
              *[f"Tip estimate ({ESTIMATE_NAMES[name]}) vs the twin's truth while ACTIVE (mm): {figures}."
                for name, figures in summary["estimate_tip_error_mm"].items()]]
    for name, details in summary["violation_details"].items():
        lines += ["", f"## {name}", *[f"- {d}" for d in details]]
    return "\n".join(lines) + "\n"


def run_soak_command(args) -> int:
    """``topside soak --minutes M --seed N --out DIR [--config FILE] [--plant FILE] [--calibrate]``: 0 when every
    invariant held,
    1 otherwise."""
    max_faults = os.environ.get("SOAK_MAX_FAULTS")
    kinds = [k for k in os.environ.get("SOAK_KINDS", "").split(",") if k]
    unknown = sorted(set(kinds) - set(FAULTS))
    if unknown:
        raise SystemExit(f"SOAK_KINDS: unknown fault kinds {unknown} (known: {', '.join(FAULTS)})")
    plant = getattr(args, "plant", None)
    if plant is not None:
        try:
            Plant.from_toml(plant)  # its errors here, in one line, rather than from a twin that never starts
        except PlantError as exc:
            raise SystemExit(f"topside soak: --plant: {exc}") from None
    soak = Soak(minutes=args.minutes, seed=args.seed, out=args.out, arm_id=os.environ.get("SOAK_ARM_ID", "soak"),
                max_faults=int(max_faults) if max_faults else None, kinds=kinds or None,
                config_file=getattr(args, "config", None), plant_file=plant,
                calibrate=getattr(args, "calibrate", False))
    summary = soak.run()
    print(markdown(summary))
    return 0 if all(v["held"] for v in summary["invariants"].values()) else 1
