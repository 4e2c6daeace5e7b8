"""The split system as real processes over Zenoh on 127.0.0.1: router, arm-twin, subsea-node --sim,
topside run --sim. A set-point from a separate session is reached; killing the subsea node holds the
arm within the liveliness delay with an event; restarting it resumes control."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from conftest import wait_for

from lab.launch import SplitSystem
from protocol import ArmState, Event, ProtocolError, Setpoint, SimTruth, decode, keys
from protocol.transport import Publisher

pytestmark = pytest.mark.system

ARM = "sys1"


class Watch:
    """The latest ArmState and SimTruth, and every Event, from the system."""

    def __init__(self, transport):
        self.lock = threading.Lock()
        self.state: ArmState | None = None
        self.truth: SimTruth | None = None
        self.events: list[tuple[float, Event]] = []
        self.states: list[tuple[float, str]] = []
        transport.subscribe(keys.state(ARM), self._on)
        transport.subscribe(keys.event(ARM), self._on)
        transport.subscribe(keys.sim(ARM, "truth"), self._on)

    def _on(self, sample):
        try:
            message = decode(sample.payload)
        except ProtocolError:
            return
        now = time.monotonic()
        with self.lock:
            if isinstance(message, ArmState):
                self.state = message
                self.states.append((now, message.mode))
            elif isinstance(message, SimTruth):
                self.truth = message
            elif isinstance(message, Event):
                self.events.append((now, message))

    def mode(self) -> str | None:
        with self.lock:
            return None if self.state is None else self.state.mode

    def events_since(self, t0: float, code: str) -> list[tuple[float, Event]]:
        with self.lock:
            return [(t, e) for t, e in self.events if t >= t0 and e.code == code]


@pytest.fixture
def system(tmp_path):
    with SplitSystem(arm_id=ARM, workdir=tmp_path) as s:
        s.start()
        transport = s.client()
        try:
            yield s, transport, Watch(transport)
        finally:
            transport.close()
            codes = s.stop()
            for name in codes:
                assert "Traceback" not in s[name].output(), f"{name} raised:\n{s[name].output()[-3000:]}"
            assert codes["topside"] == 0, s["topside"].output()[-3000:]


def test_set_point_is_reached_and_a_killed_subsea_node_holds_then_resumes(system):
    s, transport, watch = system
    wait_for(lambda: watch.mode() == "ACTIVE", 30.0, "topside ACTIVE after auto-zero")
    operator = Publisher(transport, "operator")
    q_d = [math.radians(v) for v in (-90, 30, -90, 10, -90, 20)]
    operator.send(keys.cmd_setpoint(ARM), Setpoint(id=7, kind="config", q_d=q_d))

    def reached():
        st, truth = watch.state, watch.truth
        if st is None or truth is None or st.setpoint_id != 7:
            return False
        err = np.degrees(np.abs(np.asarray(truth.q) - np.asarray(q_d)))
        err[0::2] = (err[0::2] + 180) % 360 - 180
        return float(np.max(np.abs(err))) < 3.0

    wait_for(reached, 40.0, "the set-point reached on the twin's truth (within 3 deg)", poll_s=0.1)

    # Kill the subsea node: its socket closes, the liveliness token vanishes, topside holds.
    t_kill = time.monotonic()
    s["subsea"].kill()
    wait_for(lambda: watch.mode() == "HOLD", 5.0, "HOLD after the subsea node is killed")
    lost = wait_for(lambda: watch.events_since(t_kill, "subsea_lost") or watch.events_since(t_kill, "imu_stale"),
                    5.0, "the event naming the cause")
    detection_s = lost[0][0] - t_kill
    assert detection_s < 1.0, f"detected after {detection_s:.3f} s"
    # Holding: no new goal is written (the servos finish the last step, a few ms, then stand still).
    time.sleep(0.3)
    ticks_in_hold = watch.state.motor_ticks
    time.sleep(0.7)
    assert watch.mode() == "HOLD"
    assert np.max(np.abs(np.subtract(watch.state.motor_ticks, ticks_in_hold))) <= 2

    # Restart it: the cause clears, control resumes.
    s["subsea"].start()
    wait_for(lambda: watch.mode() == "ACTIVE", 20.0, "ACTIVE again after the subsea node restarts")
    wait_for(reached, 20.0, "the set-point held after resuming", poll_s=0.1)


@pytest.mark.slow
def test_operator_cli_commands_the_running_arm(system):
    """``topside goto``, ``status --once`` and ``mode`` as a user types them, against the running processes."""
    import subprocess
    import sys
    from pathlib import Path

    s, transport, watch = system
    wait_for(lambda: watch.mode() == "ACTIVE", 30.0, "topside ACTIVE after auto-zero")
    exe = str(Path(sys.executable).with_name("topside"))

    def topside(*argv):
        return subprocess.run([exe, *argv, "--arm-id", ARM, "--connect", s.endpoint], capture_output=True,
                              text=True, timeout=60)

    done = topside("goto", "--deg", "-90", "25", "-90", "10", "-90", "15", "--id", "41")
    assert done.returncode == 0, done.stderr
    assert "setpoint_accepted" in done.stdout
    wait_for(lambda: watch.state is not None and watch.state.setpoint_id == 41, 10.0, "the set-point in ArmState")
    rejected = topside("goto", "--xyz", "0", "0", "2", "--id", "42")
    assert "setpoint_rejected" in rejected.stdout and "unreachable" in rejected.stdout
    status = topside("status", "--once")
    assert status.returncode == 0 and "mode ACTIVE" in status.stdout and "tension N" in status.stdout
    held = topside("mode", "hold", "--reason", "test")
    assert held.returncode == 0
    wait_for(lambda: watch.mode() == "HOLD", 5.0, "HOLD on the operator's request")
    assert topside("mode", "run").returncode == 0
    wait_for(lambda: watch.mode() == "ACTIVE", 5.0, "ACTIVE again")
