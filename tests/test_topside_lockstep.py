"""The topside on the twin in lockstep: postures, task space, payload, and every fault on its own.

Each test runs the whole system (twin, emulators, subsea node, topside) in virtual time; errors are
measured on the twin's truth. Fault tests check the documented mode and event, that no process raises,
and that no motor moves blind (goal registers unchanged while not ACTIVE).
"""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest
from conftest import pcc_plant

from lab.harness import LockstepSystem
from pcc.geometry import canonical
from protocol import ModeCommand, Setpoint, encode, keys
from topside.config import TopsideConfig
from topside.controllers import degrees_to_q

TABLE_I = [((-90, -90, -90), (0, 40, 5)), ((-90, -90, -90), (40, 10, -5)), ((-90, -90, -90), (40, 10, 35)),
           ((-90, -90, -90), (40, 10, -40)), ((-45, -45, -45), (40, 10, -5)), ((-45, -45, -45), (40, 10, 35)),
           ((-45, -45, 0), (40, 10, 35)), ((-45, -45, -90), (40, 10, 35))]


def _kappa_error_deg(q, q_d) -> np.ndarray:
    k = np.stack([q[..., 1] * np.cos(q[..., 0]), q[..., 1] * np.sin(q[..., 0])], axis=-1)
    kd = np.stack([q_d[..., 1] * np.cos(q_d[..., 0]), q_d[..., 1] * np.sin(q_d[..., 0])], axis=-1)
    return np.degrees(np.linalg.norm(k - kd, axis=-1))


def _started(config: TopsideConfig | None = None) -> LockstepSystem:
    system = LockstepSystem(config, pcc_plant())
    system.run_for(3.0)
    assert system.topside.safety.mode == "ACTIVE", system.topside.safety.causes
    return system


def _goals(system: LockstepSystem) -> list[int]:
    return [system.servo_emulators.bus[i].value("goal_position") for i in system.config.servo.ids]


def _events(system: LockstepSystem, codes: set[str]) -> list:
    """Every Event published so far with one of these codes (the harness records the event key)."""
    return [e for e in system.events if e.code in codes]


@pytest.fixture
def system():
    s = _started()
    s.events = []
    s.transport.subscribe(keys.event(s.arm_id), lambda r: s.events.append(r.message()))
    yield s
    s.close()


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["improved", "paper"])
def test_every_table_i_posture_is_reached_and_held(controller):
    # 10 s per posture: the ramp (20 deg/s) and the settling take under 7 s; the last 3 s are judged.
    # Measured (seeded, deterministic): improved at most 0.27 deg, paper's law 0.57 deg.
    limit_deg = 0.6 if controller == "improved" else 1.2
    with _started(TopsideConfig().replace(control={"controller": controller})) as s:
        s.read_imus_at_control_rate()  # the experiments' exact shortcut (tested below): half the batches
        for phi, theta in TABLE_I:
            q_d = canonical(degrees_to_q(phi, theta))
            start = len(s.trace.t_s)
            s.goto_config(degrees_to_q(phi, theta))
            s.run_for(10.0)
            t = np.asarray(s.trace.t_s[start:])
            q_true = np.asarray(s.trace.q_true[start:])[t >= t[-1] - 3.0]
            err = _kappa_error_deg(q_true, q_d)
            assert s.topside.safety.mode == "ACTIVE"
            assert err.max() < limit_deg, f"{controller} posture {phi}/{theta}: {err.max(axis=0)} deg"


def test_a_task_space_target_is_reached(system):
    target = system.config.geometry.tip(canonical(degrees_to_q((-90, -90, -90), (30, 10, 20))))[:3, 3]
    system.goto_task(target)
    system.run_for(25.0)
    tip = np.asarray(system.trace.tip_true[-50:])
    assert np.linalg.norm(tip - target, axis=1).max() < 0.01
    assert system.topside.commands.goal.tip is not None


@pytest.mark.slow
def test_a_300_g_tip_load_is_rejected(system):
    q_d = degrees_to_q((-90, -90, -90), (40, 10, 35))
    system.goto_config(q_d)
    system.run_for(25.0)
    system.sim_command("payload", mass_kg=0.3)
    system.run_for(25.0)
    err = _kappa_error_deg(np.asarray(system.trace.q_true[-100:]), canonical(q_d))
    assert err.max() < 1.5
    assert system.topside.safety.mode == "ACTIVE"


def test_invalid_quaternion_holds_then_resumes(system):
    system.sim_command("imu_zeros", sensor=1)
    system.run_for(0.05)
    assert system.topside.safety.mode == "HOLD"
    assert "imu_invalid" in system.topside.safety.causes
    goals = _goals(system)
    system.run_for(1.0)
    assert _goals(system) == goals  # nothing driven blind
    system.sim_command("imu_clear", sensor=1)
    system.run_for(5.0)
    assert system.topside.safety.mode == "ACTIVE"
    assert _events(system, {"imu_invalid"}) and _events(system, {"imu_invalid_cleared"})


def test_stale_batches_hold_within_100_ms(system):
    system.paused.add("subsea")
    start = system.runner.now_s
    while system.topside.safety.mode == "ACTIVE":
        system.run_for(0.01)
        assert system.runner.now_s - start < 0.2
    assert system.runner.now_s - start <= 0.1  # the 80 ms watchdog plus at most one control period
    assert "imu_stale" in system.topside.safety.causes
    goals = _goals(system)  # the last goals written on the last valid data
    system.run_for(1.0)
    assert _goals(system) == goals
    system.paused.discard("subsea")
    system.run_for(1.0)
    assert system.topside.safety.mode == "ACTIVE"


def test_servo_overload_holds_reboots_and_resumes(system):
    system.sim_command("servo_overload", id=5)
    system.run_for(0.1)
    faults = _events(system, {"servo_fault"})
    assert faults and "id 5" in faults[0].text and "overload" in faults[0].text
    assert any(e.text.startswith("ACTIVE -> HOLD") for e in _events(system, {"mode"}))
    system.run_for(3.0)
    assert system.topside.safety.mode == "ACTIVE"
    assert _events(system, {"servo_recovery"})


def test_a_few_crc_errors_are_ridden_out_and_many_hold(system):
    system.sim_command("servo_crc", id=3, count=1)
    system.run_for(0.5)
    assert system.topside.safety.mode == "ACTIVE"
    system.sim_command("servo_crc", id=3, count=20)
    system.run_for(0.2)
    assert system.topside.safety.mode == "HOLD"
    assert "servo_fault" in system.topside.safety.causes
    system.run_for(2.0)
    assert system.topside.safety.mode == "ACTIVE"


def test_load_cell_disconnect_holds_until_reconnected(system):
    system.sim_command("loadcell_disconnect", channel=6)
    system.run_for(0.1)
    assert system.topside.safety.mode == "HOLD"
    assert "AIN6" in system.topside.safety.causes["loadcell_fault"]
    goals = _goals(system)
    system.run_for(1.0)
    assert _goals(system) == goals
    system.sim_command("loadcell_reconnect", channel=6)
    system.run_for(0.5)
    assert system.topside.safety.mode == "ACTIVE"


def test_a_broken_tendon_is_reported_and_holds(system):
    system.goto_config(degrees_to_q((0, 0, 0), (30, 0, 0)))
    system.run_for(10.0)
    system.sim_command("tendon_break", tendon=0)  # the tendon that holds this bend
    system.run_for(5.0)
    assert system.topside.safety.mode == "HOLD"
    assert "tendon_broken" in system.topside.safety.causes
    assert _events(system, {"tendon_broken"})


@pytest.mark.parametrize("bypass_deg", [0.0, 1.5])
def test_after_a_tendon_repair_control_resumes_without_slackening_the_others(bypass_deg):
    # Tendon 4 (segment 2) cut for 2 s at the disturbance posture: the arm sags while the motors hold. On
    # 'run', control takes up from the held lengths and the present configuration (Controller.resume).
    # Before that, another tendon of the arm went slack for 0.64 s after the resume (1.6 s with the error
    # filter's bypass at 1.5 deg, which passed the whole sag to the P term at once); now for 0.02-0.08 s.
    system = _started(TopsideConfig().replace(control={"error_bypass_deg": bypass_deg}))
    try:
        system.goto_config(degrees_to_q((-90, -90, -90), (40, 10, 35)))
        system.run_for(15.0)
        system.sim_command("tendon_break", tendon=4)
        for _ in range(30):  # reported within 3 s (the soak's bound): 2.0-2.1 s here
            system.run_for(0.1)
            if system.topside.safety.mode == "HOLD":
                break
        assert system.topside.safety.mode == "HOLD"
        system.sim_command("tendon_repair", tendon=4)
        system.run_for(0.2)
        system.operator.send(keys.cmd_mode(system.arm_id), ModeCommand(mode="run", reason="tendon repaired"))
        start = len(system.trace.t_s)
        system.run_for(8.0)  # back within 1.5 deg of every variable 7-8 s after (the integral at 1/s)
        assert system.topside.safety.mode == "ACTIVE"
        slack = np.asarray(system.trace.tensions[start:]) < 0.05
        slack[:, 4] = False  # the repaired tendon itself is taken up by the tension rule
        longest = max(max((len(run) for run in "".join("x" if v else " " for v in column).split()), default=0)
                      for column in slack.T)
        assert longest * system.topside.control_period_s < 0.4
        err = np.degrees(np.abs(np.asarray(system.trace.q_true[-1]) - np.asarray(system.trace.q_d[-1])))
        assert err.max() < 1.5
    finally:
        system.close()


def test_least_tension_balance_carries_the_bend_with_less_tendon_load():
    """Bent along one antagonist pair (phi = -45 deg is tendon 4's direction), the default balance loads the
    other pair as much as the pulling one; 'least_tension' leaves it at the pretension. The same posture is
    held either way (measured: segment 1's tensions sum to 42 N and 26 N)."""
    q_d = degrees_to_q((-45, -45, -45), (40, 10, 35))
    sums, errors = {}, {}
    for mode in ("pair_sums", "least_tension"):
        system = _started(TopsideConfig().replace(control={"tension_balance": mode}).validate())
        try:
            system.goto_config(q_d)
            system.run_for(15.0)
            tensions = np.asarray(system.topside.hardware.tensions).reshape(3, 4)
            sums[mode] = tensions.sum(axis=1)
            errors[mode] = _kappa_error_deg(np.asarray(system.twin.q), canonical(q_d))
            assert tensions.min() > 1.0  # no tendon slack
        finally:
            system.close()
    assert sums["least_tension"][0] < 0.75 * sums["pair_sums"][0]
    assert errors["least_tension"].max() < 0.5 and errors["pair_sums"].max() < 0.5


@pytest.mark.parametrize("name", ["setpoint", "mode", "stiffness"])
def test_malformed_bytes_on_every_command_key_are_reported_and_ignored(system, name):
    goal = system.topside.commands.goal.q.copy()
    key = keys.cmd(system.arm_id, name)
    for payload in (b"", b"\x00\xff garbage", msgpack.packb({"type": "Setpoint", "id": -1}),
                    encode(ModeCommand(mode="hold"))[:-3], msgpack.packb([1, 2, 3])):
        system.transport.publish(key, payload)
    system.run_for(0.1)
    assert system.topside.safety.mode == "ACTIVE"
    assert np.array_equal(system.topside.commands.goal.q, goal)
    assert _events(system, {"bad_command"})


def test_nan_out_of_range_and_unreachable_set_points_are_rejected(system):
    system.goto_config(degrees_to_q((-90, -90, -90), (20, 10, 10)))
    system.run_for(1.0)
    goal = system.topside.commands.goal.q.copy()
    key = keys.cmd_setpoint(system.arm_id)
    nan = msgpack.packb({"type": "Setpoint", "id": 90, "kind": "config", "q_d": [math.nan] * 6})
    system.transport.publish(key, nan)
    system.operator.send(key, Setpoint(id=91, kind="config", q_d=[0.0, math.radians(120)] * 3))
    system.operator.send(key, Setpoint(id=92, kind="config", q_d=[0.0, 0.1] * 2))
    system.operator.send(key, Setpoint(id=93, kind="task", t_d_m=[0.0, 0.0, 2.0]))
    system.run_for(0.5)
    assert np.array_equal(system.topside.commands.goal.q, goal)
    rejected = " ".join(e.text for e in _events(system, {"setpoint_rejected"}))
    assert "91" in rejected and "theta_max" in rejected
    assert "92" in rejected and "needs 6" in rejected
    assert "93" in rejected and "unreachable" in rejected
    assert _events(system, {"bad_command"})  # the NaN one fails the schema
    assert system.topside.safety.mode == "ACTIVE"


def test_replayed_commands_are_ignored(system):
    key = keys.cmd_setpoint(system.arm_id)
    first = system.operator.send(key, Setpoint(id=1, kind="config", q_d=[0.0, 0.2] * 3))
    system.run_for(0.1)
    system.operator.send(key, Setpoint(id=2, kind="config", q_d=[0.0, 0.3] * 3))
    system.run_for(0.1)
    system.transport.publish(key, encode(first))  # the same bytes again: a replay
    system.run_for(0.1)
    assert system.topside.commands.goal.setpoint_id == 2
    assert _events(system, {"replayed_message"})


def test_operator_hold_and_stop(system):
    system.mode("hold")
    system.run_for(0.1)
    assert system.topside.safety.mode == "HOLD"
    goals = _goals(system)
    system.run_for(1.0)
    assert _goals(system) == goals
    system.mode("run")
    system.run_for(0.1)
    assert system.topside.safety.mode == "ACTIVE"
    system.mode("stop")
    system.run_for(0.1)
    assert system.topside.safety.mode == "STOPPED"


def test_reading_the_imus_at_the_control_rate_leaves_what_the_topside_does_unchanged():
    """The experiments' shortcut (lab.harness.LockstepSystem.read_imus_at_control_rate): the same
    trace as 100 Hz reads, through a set-point and a 300 g payload, with half the subsea batches."""
    q_d = degrees_to_q((-90, -90, -90), (40, 10, 35))
    traces, batches = [], []
    for fast in (False, True):
        with _started() as s:
            if fast:
                s.read_imus_at_control_rate()
            seq0 = s.subsea.seq
            s.goto_config(q_d)
            s.run_for(3.0)
            s.sim_command("payload", mass_kg=0.3)
            s.run_for(2.0)
            traces.append(s.trace.arrays())
            batches.append(s.subsea.seq - seq0)
    assert batches == [500, 250]
    for name in ("q", "q_true", "q_d", "tip", "tip_true", "tensions"):
        assert np.array_equal(traces[0][name], traces[1][name]), name


def test_missed_deadlines_count_batches_never_used_and_goals_written_late():
    """Control at the IMU rate: every batch is used and written at once (0 ms in virtual time); a run of
    batches the subsea node never delivered, and a topside too slow for one, are missed deadlines."""
    from topside.runner import TopsideRunner

    system = _started(TopsideConfig().replace(control={"rate_hz": 100.0}).validate())
    try:
        runner = TopsideRunner(system.topside)
        before = runner.summary()
        assert before["missed_deadlines"] == 0 and before["late_writes"] == 0
        assert before["e2e_ms_max"] == 0.0  # read and written at the same virtual instant
        system.subsea.seq += 3  # three batches lost on the tether
        system.run_for(0.5)
        assert runner.summary()["batches_skipped"] == 3
        system.paused.add("topside")  # the topside misses one 10 ms tick: one batch superseded
        system.run_for(0.01)
        system.paused.discard("topside")
        system.run_for(0.5)
        after = runner.summary()
        assert after["batches_skipped"] == 4 and after["batches_superseded"] >= 1
        assert after["missed_deadlines"] == 4
        assert [n for _, _, n in after["missed_spans_s"]] == [3, 1]
    finally:
        system.close()


def test_a_restarted_topside_takes_its_saved_zero_back_and_holds_the_bent_arm(tmp_path):
    """Zeroing writes the calibration file; a new topside started on the bent arm takes it back (no new
    zero, which would take the bend for straight), holds where the arm stands without a jump, and
    reaches the next goal on the twin's truth."""
    path = tmp_path / "calibration.json"
    config = TopsideConfig().replace(safety={"calibration_file": str(path)}).validate()
    system = _started(config)
    try:
        assert path.exists()
        q_d = degrees_to_q((-90, -90, -90), (40, 10, 35))
        system.goto_config(q_d)
        system.run_for(15.0)
        bent_true = np.asarray(system.twin.q).copy()
        topside = system.restart_topside()  # auto_zero is on: with the file there it must not zero
        events = []
        system.transport.subscribe(keys.event(system.arm_id), lambda r: events.append(r.message().code))
        goals_before = np.asarray(_goals(system))
        system.run_for(0.3)
        assert "calibration_loaded" in events and "zeroed" not in events
        assert topside.safety.mode == "ACTIVE"
        # No jump of the spools (a fresh controller's first command moved them 300 ticks, the arm 4 deg).
        assert np.max(np.abs(np.asarray(_goals(system)) - goals_before)) < 40
        system.run_for(1.7)
        assert np.max(_kappa_error_deg(topside.q, bent_true)) < 1.0  # the estimate is the truth's
        drift = np.max(_kappa_error_deg(np.asarray(system.twin.q), bent_true))
        assert drift < 1.0, f"the arm moved {drift:.2f} deg on the restart"
        system.goto_config(degrees_to_q((-45, -45, -45), (40, 10, -5)))
        system.run_for(15.0)
        err = _kappa_error_deg(np.asarray(system.twin.q), degrees_to_q((-45, -45, -45), (40, 10, -5)))
        assert np.max(err) < 1.0
    finally:
        system.close()


def test_a_calibration_file_that_does_not_fit_is_rejected_with_the_reason(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_text('{"version": 1, "arm_id": "another", "n_segments": 3}')
    config = TopsideConfig().replace(safety={"calibration_file": str(path)}).validate()
    system = LockstepSystem(config, pcc_plant())
    events = []
    system.transport.subscribe(keys.event(system.arm_id), lambda r: events.append(r.message()))
    try:
        system.topside.zeroing.load()  # already tried in start(); again with the listener attached
        rejected = [e.text for e in events if e.code == "calibration_rejected"]
        assert rejected and "arm_id is 'another'" in rejected[0]
        system.run_for(3.0)  # auto_zero: zeroes instead, and overwrites the file
        assert system.topside.safety.mode == "ACTIVE"
        assert '"arm_id": "arm0"' in path.read_text().replace("\n", "")
    finally:
        system.close()


def test_the_saved_zero_follows_a_servo_reboot(tmp_path):
    """A REBOOT renumbers a servo's position by whole turns and the node shifts its zero; the file must
    shift with it, or a restarted topside finds that tendon a turn (63 mm) from its zero and refuses."""
    path = tmp_path / "calibration.json"
    config = TopsideConfig().replace(safety={"calibration_file": str(path)}).validate()
    system = _started(config)
    try:
        system.goto_config(degrees_to_q((-90, -90, -90), (40, 10, 35)))
        system.run_for(10.0)
        assert system.topside.hardware.motor_ticks[2] < 0  # servo 3 has reeled in below its power-on turn
        saved = json.loads(path.read_text())["tendon_zero_ticks"]
        system.sim_command("servo_overload", id=3)
        # Where the spools are stays continuous through the reboot and the renumbering (the broken-tendon check
        # reads it): off by a whole turn, a slack tendon 3 would have been reported broken.
        jump_m = 0.0
        for _ in range(400):
            system.run_for(0.01)
            hw = system.topside.hardware
            jump_m = max(jump_m, abs(float(hw.l_present[2] - hw.l_cmd[2])))
        assert jump_m < 0.01
        assert system.topside.safety.mode == "ACTIVE"
        shift = system.topside.hardware.tendon_map.zero_ticks - np.asarray(saved)
        assert shift.tolist() == [0, 0, 4096] + [0] * 9  # renumbered by one turn on the reboot
        saved_ticks = json.loads(path.read_text())["tendon_zero_ticks"]
        assert saved_ticks == system.topside.hardware.tendon_map.zero_ticks.tolist()
        events = []
        system.transport.subscribe(keys.event(system.arm_id), lambda r: events.append(r.message().code))
        topside = system.restart_topside()
        system.run_for(1.0)
        assert "calibration_loaded" in events and "calibration_rejected" not in events
        assert topside.safety.mode == "ACTIVE"
    finally:
        system.close()


def test_on_the_boat_a_restarted_topside_waits_in_ready_with_the_saved_zero(tmp_path):
    """Without auto_zero (the deployed service), a crash-restarted topside takes the zero back, holds the
    motors where they are and waits for an operator's run: no motion on its own."""
    path = tmp_path / "calibration.json"
    config = TopsideConfig().replace(safety={"calibration_file": str(path)}).validate()
    system = _started(config)
    try:
        system.goto_config(degrees_to_q((-45, -45, -45), (40, 10, 35)))
        system.run_for(10.0)
        goals, bent_true = _goals(system), np.asarray(system.twin.q).copy()
        topside = system.restart_topside(config.replace(safety={"auto_zero": False}))
        system.run_for(2.0)
        assert topside.safety.mode == "READY" and topside.safety.zeroed
        assert _goals(system) == goals
        system.mode("run")
        system.run_for(0.3)
        assert topside.safety.mode == "ACTIVE"
        assert np.max(np.abs(np.asarray(_goals(system)) - goals)) < 100  # 1.5 mm of tendon: no jump
        assert np.max(_kappa_error_deg(np.asarray(system.twin.q), bent_true)) < 0.5
        system.run_for(2.0)
        assert np.max(_kappa_error_deg(np.asarray(system.twin.q), bent_true)) < 1.0
    finally:
        system.close()


def test_a_non_finite_command_never_reaches_the_servos(system):
    # A controller that returns NaN (a law of one's own, a corner it did not foresee): the servos keep their
    # goals, an error event names it, and after 3 such cycles in a row the arm holds with cause control_fault
    # (not ACTIVE with frozen goals); a "run" retries, and control takes up again once the law gives numbers.
    system.goto_config(degrees_to_q((0, 0, 0), (20, 0, 0)))
    system.run_for(5.0)
    controller = system.topside.controller
    real_update = controller.update
    controller.update = lambda *a, **k: np.full_like(real_update(*a, **k), np.nan)
    goals = _goals(system)
    system.run_for(1.0)
    assert _goals(system) == goals
    assert system.topside.safety.mode == "HOLD" and "control_fault" in system.topside.safety.causes
    faults = _events(system, {"control_fault"})
    assert faults and "non-finite" in faults[0].text and "'improved'" in faults[0].text
    system.mode("run")  # still NaN: holds again within 3 cycles, goals unchanged
    system.run_for(0.5)
    assert system.topside.safety.mode == "HOLD" and _goals(system) == goals
    del controller.update  # the instance attribute goes: the class's own update again
    system.mode("run")
    system.run_for(0.3)
    assert system.topside.safety.mode == "ACTIVE"
    system.goto_config(degrees_to_q((0, 0, 0), (30, 0, 0)))
    system.run_for(8.0)
    assert _goals(system) != goals
    assert abs(np.degrees(system.twin.q[0, 1]) - 30.0) < 1.0
