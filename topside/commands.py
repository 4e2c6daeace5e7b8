"""The operator's commands as the topside takes them: set-points, modes, stiffness.

Each command arrives on ``arm/<id>/cmd/{setpoint,mode,stiffness}``. A message that does not decode, is not
the type its key takes, or is not newer than the last one from its publisher (a replay) is refused with a
warning event and changes nothing. A set-point is validated before it replaces the goal: a configuration
beyond ``theta_max`` or a tip target inverse kinematics cannot reach is rejected with the reason, and the
goal in force stays. A tip target is solved on the rod model for the improved law (PCC inverse kinematics
aimed off by the rod's correction, :meth:`topside.calibrate.ArmModelTracker.solve_ik`), on PCC for the
paper's. ``calibrate`` (while ACTIVE) starts the calibration postures (:mod:`topside.calibrate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pcc.geometry import canonical
from pcc.ik import solve_ik
from protocol import ModeCommand, ProtocolError, Received, Setpoint, StiffnessCommand, decode
from topside.calibrate import ArmModelTracker
from topside.config import TopsideConfig
from topside.events import Reporter

_KEY_TAKES = {"setpoint": Setpoint, "mode": ModeCommand, "stiffness": StiffnessCommand}


class ReplayGuard:
    """Rejects a replayed or reordered message: its ``seq`` must be above the last one from its publisher
    (``src``) on its key. Example: seq 5 then seq 5 again from the same src on the same key -> the second
    is refused."""

    def __init__(self, reporter: Reporter) -> None:
        self.reporter = reporter
        self._last_seq: dict[tuple[str, str], int] = {}

    def fresh(self, key: str, message) -> bool:
        ident = (key, message.src)
        last = self._last_seq.get(ident)
        if last is not None and message.seq <= last:
            self.reporter.event("warning", "replayed_message", f"{type(message).__name__} seq {message.seq} from "
                                f"{message.src!r} on {key} is not after {last}: ignored", code_key="replayed")
            return False
        self._last_seq[ident] = message.seq
        return True


@dataclass
class Goal:
    """What the arm is sent to: the configuration ``q`` (n, 2), the tip target (m) of a task-space
    set-point (None for a configuration set-point), and the id of the set-point in force."""

    q: np.ndarray
    tip: np.ndarray | None = None
    setpoint_id: int = 0
    relaxing: bool = field(default=False)
    """An operator ``relax`` is paying the tendons out."""
    _tip_of_q: tuple = field(default=(None, None), repr=False, compare=False)

    def tip_d(self, geometry) -> np.ndarray:
        """The tip the arm is sent to: the task target, or the tip of ``q`` (computed once per goal)."""
        if self.tip is not None:
            return self.tip
        q, tip = self._tip_of_q
        if q is None or not np.array_equal(q, self.q):
            tip = geometry.tip(self.q)[:3, 3]
            self._tip_of_q = (self.q.copy(), tip)
        return tip


class CommandHandler:
    """Applies commands to the goal, the safety machine and the control law (see the module docstring).
    ``zeroing`` is the node's :class:`topside.zeroing.ZeroProcedure`, ``supervisor`` its tension
    supervisor, ``controller`` its control law."""

    def __init__(self, config: TopsideConfig, reporter: Reporter, guard: ReplayGuard, zeroing, supervisor,
                 controller) -> None:
        self.config = config
        self.reporter = reporter
        self.guard = guard
        self.zeroing = zeroing
        self.supervisor = supervisor
        self.controller = controller
        self.goal = Goal(q=np.zeros((config.geometry.n_segments, 2)))
        self.model = ArmModelTracker(config, reporter)
        """The nominal model in force, the shape estimate and the calibration routine."""

    def handle(self, sample: Received, now_s: float, q_now: np.ndarray | None) -> str | None:
        """Apply one command; ``q_now`` is the present estimate (None if not valid), where inverse
        kinematics starts. Returns the reason of a mode request taken (the node then updates the mode)."""
        try:
            message = decode(sample.payload)
        except ProtocolError as exc:
            self.reporter.event("warning", "bad_command", f"on {sample.key}: {exc}", now_s=now_s)
            return None
        expected = _KEY_TAKES.get(sample.key.rsplit("/", 1)[-1])
        if expected is None or not isinstance(message, expected):
            self.reporter.event("warning", "bad_command", f"{type(message).__name__} on {sample.key} is not a "
                                "command this key takes", now_s=now_s)
            return None
        if not self.guard.fresh(sample.key, message):
            return None
        if isinstance(message, Setpoint):
            self._setpoint(message, now_s, q_now)
            return None
        if isinstance(message, ModeCommand):
            return self._mode(message, now_s)
        self._stiffness(message, now_s)
        return None

    # -- set-points ----------------------------------------------------------------------------------------
    def _reject(self, sp: Setpoint, why: str, now_s: float) -> None:
        self.reporter.event("warning", "setpoint_rejected", f"set-point {sp.id} rejected: {why}; keeping goal "
                            f"{self.goal.setpoint_id}", now_s=now_s)

    def _setpoint(self, sp: Setpoint, now_s: float, q_now: np.ndarray | None) -> None:
        n = self.config.geometry.n_segments
        theta_max = self.config.theta_max_rad
        if sp.kind == "config":
            if len(sp.q_d) != 2 * n:
                self._reject(sp, f"q_d has {len(sp.q_d)} values, this arm needs {2 * n} (phi, theta per segment)",
                             now_s)
                return
            q_d = canonical(np.asarray(sp.q_d, dtype=float).reshape(n, 2))
            worst = float(np.max(q_d[:, 1]))
            if worst > theta_max + 1e-9:
                seg = int(np.argmax(q_d[:, 1])) + 1
                self._reject(sp, f"theta of segment {seg} is {math.degrees(worst):.1f} deg, beyond theta_max "
                             f"{self.config.limits.theta_max_deg:g} deg", now_s)
                return
            self.goal.q, self.goal.tip = q_d, None
        else:
            target = np.asarray(sp.t_d_m, dtype=float)
            start = q_now if q_now is not None else self.goal.q
            if self.controller.name == "improved":
                result = self.model.solve_ik(target, start, theta_max)
            else:
                result = solve_ik(self.config.geometry, target, start, theta_max=theta_max)
            if not result.success:
                self._reject(sp, f"target {np.round(target, 4).tolist()} m unreachable ({result.reason}; closest "
                             f"{result.residual_m * 1e3:.1f} mm away)", now_s)
                return
            self.goal.q, self.goal.tip = canonical(result.q), target
        self.goal.setpoint_id = sp.id
        self.reporter.event("info", "setpoint_accepted", f"set-point {sp.id} ({sp.kind}) accepted", now_s=now_s)

    # -- modes ---------------------------------------------------------------------------------------------
    def _mode(self, cmd: ModeCommand, now_s: float) -> str | None:
        s = self.reporter.safety
        if cmd.mode == "run":
            s.clear_cause("operator_hold")
            if s.clear_cause("tendon_broken"):
                # The operator has mended the tendon: start watching it afresh, from where it is.
                self.supervisor.rearm()
            self.reporter.clear_cause("control_fault", now_s)
            self.goal.relaxing = False
            s.stopped = False
            if not s.zeroed:
                self.reporter.event("warning", "run_refused", "run refused: the arm is not zeroed", now_s=now_s)
                return None
            s.run_requested = True
        elif cmd.mode == "hold":
            s.set_cause("operator_hold", cmd.reason or "operator hold")
        elif cmd.mode == "stop":
            s.stop()
            self.goal.relaxing = False
        elif cmd.mode == "relax":
            s.set_cause("operator_hold", "relaxing: paying tendons out")
            self.goal.relaxing = True
        elif cmd.mode == "zero":
            self.zeroing.requested = True
        elif cmd.mode == "calibrate":
            self.model.request(now_s, self.controller.name)
        return f"operator {cmd.mode}" + (f": {cmd.reason}" if cmd.reason else "")

    def _stiffness(self, cmd: StiffnessCommand, now_s: float) -> None:
        n = self.config.geometry.n_segments
        if len(cmd.pretension_N) != n:
            self.reporter.event("warning", "stiffness_rejected", f"stiffness needs {n} values, got "
                                f"{len(cmd.pretension_N)}", now_s=now_s)
            return
        if self.controller.name != "improved":
            self.reporter.event("warning", "stiffness_rejected", "the paper controller has no pretension control",
                                now_s=now_s)
            return
        self.controller.set_stiffness(np.asarray(cmd.pretension_N))
        self.reporter.event("info", "stiffness", f"extra pretension per segment {list(cmd.pretension_N)} N",
                            now_s=now_s)
