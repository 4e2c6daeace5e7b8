"""The whole system in one process, in lockstep virtual time: twin, device emulators, both nodes.

    twin --quaternions--> BNO055 emulators --I2C--> subsea node --ImuBatch (loop://)--> topside node
    topside node --dynamixel-sdk (LoopbackPort)--> XM430 emulators --payout--> twin
    twin --voltages--> LJM emulator --ljm calls--> topside node

Every byte between the nodes is encoded and decoded as on the tether; the drivers run the real
dynamixel-sdk packet code and real smbus2 message objects; only the clock is virtual. Deterministic
for a plant seed. Experiments and lockstep tests build on this.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from firmware_bridge.labjack import LoadCells
from firmware_bridge.ljm_emulator import LjmEmulator
from firmware_bridge.loopback_port import LoopbackPort
from firmware_bridge.servo_bus import ServoBus
from protocol import ModeCommand, Setpoint, SimCommand, StiffnessCommand, keys, open_transport
from protocol.runtime import LockstepRunner
from protocol.transport import Publisher
from sim.devices import attach_servos
from sim.node import TwinNode
from sim.plant import Plant
from sim.twin import Twin
from subsea_node.config import SubseaConfig
from subsea_node.node import SubseaNode
from subsea_node.sim import SimImuBus
from topside.config import SafetyConfig, ShapeConfig, TopsideConfig
from topside.node import TopsideNode
from topside.sim_devices import SimLoadCellFeed

_names = itertools.count()

TWIN_RATE_HZ = 100.0
IMU_RATE_HZ = 100.0


@dataclass
class Trace:
    """What the harness records every control cycle (virtual time)."""

    t_s: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    q_true: list[np.ndarray] = field(default_factory=list)
    q_d: list[np.ndarray] = field(default_factory=list)
    tip: list[np.ndarray] = field(default_factory=list)
    tip_true: list[np.ndarray] = field(default_factory=list)
    tensions: list[np.ndarray] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    payload_kg: list[float] = field(default_factory=list)
    """The topside's load observer: the tip payload estimate (kg)."""
    tip_est: list[np.ndarray] = field(default_factory=list)
    """The topside's shape estimate of the tip (beyond PCC, topside/shape.py)."""

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(getattr(self, name)) for name in
                ("t_s", "q", "q_true", "q_d", "tip", "tip_true", "tensions", "payload_kg", "tip_est")}


def twin_operator_config(config: TopsideConfig, plant: Plant) -> TopsideConfig:
    """What the twin's operator tells its topside about how the twin is built, as one would from an arm's
    drawing (never its plant file's mechanics). The PCC twin is PCC by construction, its IMUs at the segment
    ends: the rod prior and IMU stations would be wrong there. On the bead twin each tip IMU is its segment's
    last link, and each hinge stands for the rod around it (half a link either side; the last one to the tip):
    segment i bends from half a link before IMU i-1's link to half a link before IMU i's, so the stations
    (``shape.imu_from_end_m``) are half a link, and 0 for the last segment, unless the config sets its own."""
    if plant.model == "pcc":
        return config.replace(shape={"model": "pcc", "imu_from_end_m": (0.0,) * plant.geometry.segments})
    default = ShapeConfig().imu_from_end_m[0]
    if any(value != default for value in config.shape.imu_from_end_m):
        return config
    half_links = [0.5 * length / plant.beads.links_per_segment for length in plant.geometry.segment_length_m]
    return config.replace(shape={"imu_from_end_m": (*half_links[:-1], 0.0)})


class LockstepSystem:
    """Twin + emulators + subsea node + topside node on a private ``loop://`` bus.

    The twin publishes its sensor data on ``arm/<id>/sim/**`` exactly as ``arm-twin`` does over Zenoh, the
    subsea node reads it through its emulated I2C bus, and the topside reads its load cells through the
    LJM emulator fed by the same messages: the lockstep run exercises the deployment code paths.
    """

    def __init__(self, config: TopsideConfig | None = None, plant: Plant | None = None, *,
                 auto_zero: bool = True) -> None:
        config = config or TopsideConfig()
        if auto_zero:
            config = config.replace(safety=SafetyConfig(**{**config.safety.__dict__, "auto_zero": True}))
        self.plant = plant or Plant()
        config = twin_operator_config(config, self.plant)
        self.config = config
        self.arm_id = config.arm_id
        self.clock_s = 0.0
        self.transport = open_transport(f"loop://lockstep{next(_names)}")
        self.twin = Twin(self.plant)
        self.servo_emulators = attach_servos(self.twin, config.servo.ids, config.servo.directions)
        self.twin_node = TwinNode(self.twin, self.transport, self.arm_id, rate_hz=TWIN_RATE_HZ).start()
        clock = self._clock
        subsea_config = SubseaConfig(arm_id=self.arm_id)
        self.imu_bus = SimImuBus(subsea_config, self.transport, clock=clock)
        self.imu_bus.start()
        self.subsea = SubseaNode(subsea_config, self.imu_bus.bus, self.transport, clock=clock,
                                 clock_ns=self._clock_ns)
        cells = config.load_cells
        self.load_cell_feed = SimLoadCellFeed(self.transport, self.arm_id, len(cells.channels), clock=clock)
        self.load_cell_feed.start()
        self.ljm = LjmEmulator(self.load_cell_feed)
        self.servo_bus = ServoBus(LoopbackPort(self.servo_emulators.bus), config.servo.ids,
                                  baudrate=config.servo.baudrate)
        calibration = [(cells.gain_N_per_V, cells.offset_V)] * len(cells.channels)
        self.load_cells = LoadCells(self.ljm, cells.channels, calibration)
        self.topside = TopsideNode(config, self.transport, self.servo_bus, self.load_cells, clock_ns=self._clock_ns)
        self.operator = Publisher(self.transport, "operator", clock_ns=self._clock_ns)
        self.runner = LockstepRunner(1.0 / TWIN_RATE_HZ)
        self.runner.add(self._twin_step, 1.0 / TWIN_RATE_HZ)
        self.runner.add(self._imu_step, 1.0 / IMU_RATE_HZ)
        self.runner.add(self._control_step, 1.0 / config.control.rate_hz)
        self.trace = Trace()
        self._sample_at_control_rate = False
        self.paused: set[str] = set()
        """Steps to skip ("twin", "subsea", "topside"): a frozen process, in virtual time."""
        self._setpoint_ids = itertools.count(1)
        self.twin_node.tick(0.0)
        self.subsea.start()
        self.topside.start()

    def _clock(self) -> float:
        return self.clock_s

    def _clock_ns(self) -> int:
        return int(round(self.clock_s * 1e9))

    # -- steps ------------------------------------------------------------------------------------
    def _twin_step(self, now_s: float) -> None:
        self.clock_s = now_s
        if "twin" not in self.paused:
            # Reading at the control rate, the sensors are read only on control ticks: the samples between
            # them would be superseded unread, so they are not made (their noise is drawn all the same).
            publish = not self._sample_at_control_rate or self.runner.due_now(self._control_step)
            self.twin_node.tick(now_s, publish=publish)

    def _imu_step(self, now_s: float) -> None:
        if "subsea" in self.paused:
            return
        self.imu_bus.poll()
        self.subsea.tick(now_s)

    def _control_step(self, now_s: float) -> None:
        if "topside" in self.paused:
            return
        self.topside.tick(now_s)
        t = self.topside
        tr = self.trace
        tr.t_s.append(now_s)
        tr.q.append(t.q.copy())
        tr.q_true.append(self.twin.q)
        tr.q_d.append(t.commands.goal.q.copy())
        tr.tip.append(t.tip_xyz_m if t.q_valid else self.config.geometry.tip(t.q)[:3, 3])
        tr.tip_true.append(self.twin.tip_xyz())
        shape = t.commands.model.shape
        tr.tip_est.append(shape.tip_xyz_m.copy() if shape.valid else tr.tip[-1])
        tr.tensions.append(self.twin.tensions_N())
        tr.mode.append(t.safety.mode)
        tr.payload_kg.append(t.load.estimate.payload_kg)

    def sim_command(self, action: str, **params: float) -> None:
        """A disturbance or fault for the twin or the IMU emulators (see sim.node and subsea_node.sim)."""
        self.operator.send(keys.sim(self.arm_id, "cmd"), SimCommand(action=action, params=params))

    def read_imus_at_control_rate(self) -> None:
        """From now on the subsea node reads its sensors once per control period, just before the topside's
        tick, instead of at 100 Hz.

        For experiments, which only need what the topside sees. At 100 Hz, the batch read between two
        control ticks is superseded by the next one before the topside uses it. So the topside's inputs are
        unchanged (the experiment reports are bit-identical). What changes is on the subsea side: its
        per-read counters (stuck cycles, the CALIB_STAT period) count reads at half the rate, and the topside's
        ``batches_skipped`` stops counting the superseded batches. The twin, too, then makes its sensor
        samples (IMU quaternions, load-cell volts) on the control ticks only, drawing the noise of the ones in
        between so that the random stream is unchanged. Call it once the arm is ACTIVE: during zeroing, the
        sensors' boot waits end on the 10 ms grid.
        """
        self.runner.retime(self._imu_step, 1.0 / self.config.control.rate_hz, like=self._control_step)
        self._sample_at_control_rate = True

    # -- operator ---------------------------------------------------------------------------------
    def run_for(self, duration_s: float) -> None:
        self.runner.run_for(duration_s)

    def goto_config(self, q_d: np.ndarray) -> int:
        sp_id = next(self._setpoint_ids)
        self.operator.send(keys.cmd_setpoint(self.arm_id),
                           Setpoint(id=sp_id, kind="config", q_d=np.asarray(q_d, float).reshape(-1).tolist()))
        return sp_id

    def goto_task(self, xyz_m) -> int:
        sp_id = next(self._setpoint_ids)
        self.operator.send(keys.cmd_setpoint(self.arm_id),
                           Setpoint(id=sp_id, kind="task", t_d_m=[float(v) for v in xyz_m]))
        return sp_id

    def mode(self, mode: str, reason: str = "") -> None:
        self.operator.send(keys.cmd_mode(self.arm_id), ModeCommand(mode=mode, reason=reason))

    def stiffness(self, pretension_N) -> None:
        self.operator.send(keys.cmd_stiffness(self.arm_id),
                           StiffnessCommand(pretension_N=[float(v) for v in pretension_N]))

    def restart_topside(self, config: TopsideConfig | None = None) -> TopsideNode:
        """A new topside process in place of the running one (which is closed, like one killed by
        SIGTERM): fresh servo and load-cell connections, the twin and the subsea side running on."""
        self.topside.close()
        config = config or self.config
        cells = config.load_cells
        self.servo_bus = ServoBus(LoopbackPort(self.servo_emulators.bus), config.servo.ids,
                                  baudrate=config.servo.baudrate)
        calibration = [(cells.gain_N_per_V, cells.offset_V)] * len(cells.channels)
        self.load_cells = LoadCells(self.ljm, cells.channels, calibration)
        self.topside = TopsideNode(config, self.transport, self.servo_bus, self.load_cells, clock_ns=self._clock_ns)
        self.topside.start()
        return self.topside

    def close(self) -> None:
        self.topside.close()
        self.subsea.close()
        self.imu_bus.close()
        self.load_cell_feed.close()
        self.twin_node.close()
        self.transport.close()

    def __enter__(self) -> LockstepSystem:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
