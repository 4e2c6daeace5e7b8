"""arm-twin in real time as a separate process: Zenoh streams, the servo pty driven by the real ServoBus."""

import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import free_port, wait_for

from firmware_bridge.servo_bus import ServoBus, TendonMap
from protocol import SimCommand, SimImu, SimTruth, decode, keys, open_transport

ARM = "twin1"
IDS = list(range(1, 13))
EXE = Path(sys.executable).with_name("arm-twin")


def _read_line(stream, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    line = b""
    while not line.endswith(b"\n"):
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not select.select([stream], [], [], remaining)[0]:
            pytest.fail(f"arm-twin printed no line within {timeout_s} s (got {line!r})")
        chunk = os.read(stream.fileno(), 1)
        if not chunk:
            pytest.fail(f"arm-twin closed stdout (got {line!r})")
        line += chunk
    return line.decode()


@pytest.fixture
def twin_process(tmp_path):
    port = free_port()
    link = tmp_path / "servo"
    log = open(tmp_path / "arm-twin.log", "wb")
    proc = subprocess.Popen(
        [str(EXE), "--listen", f"tcp/127.0.0.1:{port}", "--pty-link", str(link), "--arm-id", ARM],
        stdout=subprocess.PIPE, stderr=log,
    )
    try:
        yield proc, port, link
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        log.close()


def test_arm_twin_serves_the_servo_pty_and_publishes_on_zenoh(twin_process):
    proc, port, link = twin_process
    line = _read_line(proc.stdout, 15.0)
    assert line.startswith("servo bus on /dev/pts/")
    pty_path = line.split()[-1]
    assert os.readlink(link) == pty_path

    got = {"imu": [], "truth": []}
    lock = threading.Lock()

    def on_sample(sample):
        message = decode(sample.payload)
        with lock:
            if isinstance(message, SimImu):
                got["imu"].append(message)
            elif isinstance(message, SimTruth):
                got["truth"].append(message)

    def latest() -> SimTruth:
        with lock:
            return got["truth"][-1]

    with open_transport(f"zenoh:?connect=tcp/127.0.0.1:{port}") as transport:
        transport.subscribe(keys.sim(ARM, "imu"), on_sample)
        transport.subscribe(keys.sim(ARM, "truth"), on_sample)
        wait_for(lambda: got["imu"] and got["truth"], 10.0, "SimImu and SimTruth")
        assert len(got["imu"][-1].quats) == 16  # 3 tip IMUs and the base IMU
        assert np.allclose(latest().q, 0.0)

        with ServoBus(str(link), IDS) as bus:
            bus.configure(profile_velocity_rad_s=3.0, profile_acceleration_rad_s2=0.0, current_limit_mA=1500.0)
            bus.torque(True)
            zero = [s.position_ticks for s in bus.read_state().values()]
            tendon_map = TendonMap(0.01, [1] * 12, zero)
            delta = np.zeros(12)
            delta[0] = -0.006  # reel in segment 1's tendon at 45 deg
            bus.write_goal_ticks(dict(zip(IDS, tendon_map.ticks_from_length_change(delta).tolist(), strict=True)))

            def bent():
                phi, theta = latest().q[0:2]
                return theta > 0.03 and abs(phi - math.pi / 4) < 0.05

            wait_for(bent, 10.0, "segment 1 bending toward the reeled-in tendon")

            def reeled():
                state = bus.read_state()
                paid = tendon_map.length_change_from_ticks([state[i].position_ticks for i in IDS])
                return abs(paid[0] + 0.006) < 1e-4

            wait_for(reeled, 5.0, "servo 1 at its goal")

            # The bead arm rings slowly about its bend (a 3 s mode, lightly damped at this amplitude): the tip
            # before the payload is its mean over 1 s.
            time.sleep(1.0)
            before = []
            wait_for(lambda: before.append(latest().tip_xyz_m) or len(before) >= 100, 5.0, "1 s of truth",
                     poll_s=0.01)
            tip0 = np.mean(before, axis=0)
            transport.publish(keys.sim(ARM, "cmd"), SimCommand(action="payload", params={"mass_kg": 0.3}))

            def sagged():
                tip = np.array(latest().tip_xyz_m)
                # Lockstep, the same pull and payload move the tip out by 330 mm and down by 110 mm: segments 2
                # and 3, their tendons at the zero, fold under the load.
                return tip[2] < tip0[2] - 0.05 and np.hypot(*tip[:2]) > np.hypot(*tip0[:2]) + 0.15

            wait_for(sagged, 10.0, "the tip sagging under 300 g")

    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5.0) == 0
    assert not os.path.lexists(link)
