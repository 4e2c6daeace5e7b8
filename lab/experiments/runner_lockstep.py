"""Drive an experiment on the whole system in one process, in lockstep virtual time (lab.harness)."""

from __future__ import annotations

import logging

import numpy as np

from lab.experiments.schedule import ExperimentError, Recording
from lab.experiments.vehicle import starting_plant, tilt_to
from lab.harness import LockstepSystem
from sim.plant import Plant
from topside.calibrate import SWING_RATE_DEG_S
from topside.config import TopsideConfig

READY_TIMEOUT_S = 10.0
"""Virtual seconds allowed for zeroing and reaching ACTIVE."""
CALIBRATE_TIMEOUT_S = 480.0
"""Virtual seconds allowed for ``topside calibrate``'s postures and compass swings."""


def calibrate_in_lockstep(system: LockstepSystem) -> dict:
    """``topside calibrate`` on an ACTIVE lockstep system, as an operator runs it: the vehicle turned a full circle
    each time the topside asks for a compass swing; then 2 s more. Returns the fit (``{"failed": why}`` if there was
    none: the nominal model stays in force, as on the arm)."""
    system.mode("calibrate")
    model, waited = system.topside.commands.model, 0.0
    system.run_for(0.5)
    while model.running and waited < CALIBRATE_TIMEOUT_S:
        if model.swing_wanted:
            model.swing_wanted = False
            system.sim_command("vehicle_yaw", turn_deg=360.0, rate_deg_s=SWING_RATE_DEG_S)
        system.run_for(0.5)
        waited += 0.5
    result = model.result or {"failed": f"no fit within {waited:.0f} s"}
    if "failed" in result:
        logging.getLogger(__name__).warning("topside calibrate: %s", result["failed"])
    system.run_for(2.0)
    return result


class LockstepDriver:
    """The ``play`` driver interface over a ``LockstepSystem``. Context manager."""

    def __init__(self, controller: str, plant: Plant, config: TopsideConfig | None = None, *,
                 calibrate: bool = False, zero_level: bool = False) -> None:
        self.config = (config or TopsideConfig()).replace(control={"controller": controller})
        self.plant = plant
        self.calibrate = calibrate
        self.zero_level = zero_level
        """Zero with the vehicle level, then tilt it to the plant's attitude (lab/experiments/vehicle.py)."""
        self.calibration: dict | None = None
        """The fit of ``topside calibrate`` when run first (``calibrate=True``)."""
        self.system: LockstepSystem | None = None

    def start(self) -> LockstepDriver:
        self.system = LockstepSystem(self.config, starting_plant(self.plant, self.zero_level))
        waited = 0.0
        while self.system.topside.safety.mode != "ACTIVE":
            if waited >= READY_TIMEOUT_S:
                raise ExperimentError(f"the arm is {self.system.topside.safety.mode} after {waited:.0f} s "
                                      "of zeroing (expected ACTIVE)")
            self.system.run_for(0.5)
            waited += 0.5
        self.system.run_for(0.5)
        self.system.read_imus_at_control_rate()  # the topside's inputs unchanged, half the subsea work
        if self.zero_level:  # zeroed level: now the vehicle tilts to its working attitude
            tilt_to(self.plant, self.system.sim_command, self.system.run_for)
        if self.calibrate:  # as an operator would, before the experiment (its windows start afterwards)
            self.calibration = calibrate_in_lockstep(self.system)
        return self

    def clock_s(self) -> float:
        return self.system.clock_s

    def advance(self, duration_s: float) -> None:
        self.system.run_for(duration_s)

    def goto_config(self, q_d: np.ndarray) -> None:
        self.system.goto_config(q_d)

    def goto_task(self, xyz_m) -> None:
        self.system.goto_task(xyz_m)

    def sim_command(self, action: str, **params: float) -> None:
        self.system.sim_command(action, **params)

    def recording(self, start_s: float) -> Recording:
        a = self.system.trace.arrays()
        keep = a["t_s"] >= start_s
        return Recording(t_s=a["t_s"][keep] - start_s, q=a["q"][keep], q_true=a["q_true"][keep],
                         q_d=a["q_d"][keep], tip=a["tip"][keep], tip_true=a["tip_true"][keep],
                         payload_kg=a["payload_kg"][keep], tip_est=a["tip_est"][keep])

    def close(self) -> None:
        system, self.system = self.system, None
        if system is not None:
            system.close()

    def __enter__(self) -> LockstepDriver:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
