"""The digital twin: arm mechanics in water, its servos and its sensors, stepped in virtual time.

``Twin.step(dt_s)`` advances servos then mechanics; it is deterministic for a plant (its seed feeds the
one ``numpy.random.Generator`` behind every noise source, drawn only when a sensor is read). The twin
never reads the controller; the controller never reads the plant.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from pcc.geometry import from_kappa
from sim.beads.truth import arc_translation
from sim.mechanics import ArmMechanics, geometry_of, tip_rotations_scalar
from sim.plant import Plant
from sim.sensors import ImuModel, LoadCellModel
from sim.servos import SpoolServos

__all__ = ["Twin"]

log = logging.getLogger(__name__)


class Twin:
    """Lockstep twin of the arm. Example: ``Twin(Plant()).q`` -> zeros((3, 2)) (straight at rest)."""

    def __init__(self, plant: Plant | None = None, servos=None):
        self.plant = plant or Plant()
        self.geometry = geometry_of(self.plant)
        self.rng = np.random.default_rng(self.plant.seed)
        self.beads = self.plant.model == "beads"
        if self.beads:
            # Imported here: MuJoCo loads only for a plant that asks for the bead chain.
            from sim.beads.arm import BeadArm
            from sim.beads.from_plant import params_from_plant

            self.mechanics = BeadArm(params_from_plant(self.plant))
            self.mechanics.set_tip_payload(self.plant.mechanics.tip_payload_kg)
            self.mechanics.settle(self.mechanics.rest_length_m)  # start at rest under its own weight
        else:
            self.mechanics = ArmMechanics(self.plant, self.geometry)
        # Any object with payout_m() and advance(dt_s, tension_N); sim.devices swaps in the emulators.
        self.servos = servos if servos is not None else SpoolServos(self.plant.servo, self.geometry.n_tendons)
        self.imu = ImuModel(self.plant, self.rng)
        self.load_cells = LoadCellModel(self.plant, self.rng)
        self.time_s = 0.0
        self._tension = np.zeros(self.geometry.n_tendons)
        self.gravity_dir_base = _unit(self.plant.mechanics.gravity_dir_base, "gravity_dir_base")
        """Gravity's direction in the base frame now (the plant's, until ``tilt_vehicle``)."""
        self._tilt: tuple[np.ndarray, np.ndarray, float, float] | None = None

    @classmethod
    def from_toml(cls, path: str | Path) -> Twin:
        """A twin of the plant file at ``path`` (raises ``PlantError`` naming the key)."""
        return cls(Plant.from_toml(path))

    # -- time -----------------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance servos and arm by ``dt_s`` seconds of virtual time."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        if self._tilt is not None:
            self._tilt_step()
        self.servos.advance(dt_s, self._tension)
        free = self.mechanics.rest_length_m + self.servos.payout_m()
        self.mechanics.advance(dt_s, free, self.time_s)
        self.time_s += dt_s
        self._tension = self.mechanics.tensions_N()

    # -- truth ----------------------------------------------------------------------------------------
    @property
    def k(self) -> np.ndarray:
        """Curvature vectors (n, 2), a copy."""
        return self.mechanics.k.copy()

    @property
    def q(self) -> np.ndarray:
        """True configuration (n, 2), rows (phi, theta), canonical: on the bead chain, of each segment's tip
        holster relative to the previous one."""
        if self.beads:
            return self.mechanics.q
        return from_kappa(self.mechanics.k)

    def frames(self) -> np.ndarray:
        """True frames ``T_0^i`` (n+1, 4, 4)."""
        if self.beads:
            return self.mechanics.segment_frames()
        return self.geometry.frames_kappa(self.mechanics.k)

    def tip_xyz(self) -> np.ndarray:
        """True tip position in the base frame (m): on the bead chain, the far end of the last link."""
        if self.beads:
            return self.mechanics.tip_xyz()
        return self.geometry.tip_kappa(self.mechanics.k)[:3, 3].copy()

    def backbone_m(self, points_per_segment: int = 16) -> np.ndarray:
        """True backbone (n_nodes, 3), m, base frame, base to tip: every link node and the tip on the bead
        chain; on the PCC model ``points_per_segment`` points per arc and the tip."""
        if self.beads:
            return self.mechanics.backbone_m()
        frames = self.frames()
        lengths = self.mechanics.lengths_m
        q = self.q
        points = [frames[0, :3, 3]]
        for i in range(len(lengths)):
            phi, theta = q[i]
            for frac in np.arange(1, points_per_segment + 1) / points_per_segment:
                local = arc_translation(phi, frac * theta, frac * lengths[i])
                points.append(frames[i, :3, 3] + frames[i, :3, :3] @ local)
        return np.array(points)

    def tensions_N(self) -> np.ndarray:
        """True tendon tensions (n*n_t,), tendon index ``i * n_t + j``."""
        return self._tension.copy()

    # -- sensors --------------------------------------------------------------------------------------
    def _tip_rows(self) -> list[list[float]]:
        """Each segment tip's rotation in the base frame as 9 floats: the IMU holster link on the bead chain."""
        mech = self.mechanics
        if self.beads:
            return mech.tip_rotations().reshape(-1, 9).tolist()
        return tip_rotations_scalar(mech.k.ravel().tolist(), mech._lengths_list)

    def tilt_vehicle(self, gravity_dir_base, duration_s: float) -> None:
        """The vehicle tilts, from now and over ``duration_s``, until gravity runs along ``gravity_dir_base`` in
        the base frame (turned at a steady rate about the axis between the two directions): the arm's weight and
        buoyancy turn with it, and every IMU's reading (the base frame's attitude in the world; its heading stays).
        The operator's way to zero a soft arm: with the vehicle level, gravity along the arm, which then hangs
        straight, and pitched for the work afterwards. Example: ``tilt_vehicle((sin 37, 0, -cos 37), 20)``."""
        target = _unit(gravity_dir_base, "gravity_dir_base")
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"a vehicle tilt needs a duration >= 0 s, got {duration_s!r}")
        self._tilt = (self.gravity_dir_base.copy(), target, self.time_s, float(duration_s))
        self._tilt_step()

    def _tilt_step(self) -> None:
        start, target, t0_s, duration_s = self._tilt
        done = 1.0 if duration_s <= 0.0 else min(max((self.time_s - t0_s) / duration_s, 0.0), 1.0)
        angle = math.acos(min(max(float(start @ target), -1.0), 1.0))
        if angle < 1e-12 or done >= 1.0:
            g = target
        else:  # along the great circle from start to target
            g = (math.sin((1.0 - done) * angle) * start + math.sin(done * angle) * target) / math.sin(angle)
        self.gravity_dir_base = g / np.linalg.norm(g)
        self.mechanics.set_gravity_dir(self.gravity_dir_base)
        self.imu.set_gravity_dir(self.gravity_dir_base)
        if done >= 1.0:
            self._tilt = None

    def yaw_vehicle(self, turn_deg: float, rate_deg_s: float) -> None:
        """The vehicle turns by ``turn_deg`` about the vertical, from now, at ``rate_deg_s`` (the IMUs' headings
        with it; ``ImuModel.yaw_vehicle``)."""
        self.imu.yaw_vehicle(math.radians(turn_deg), math.radians(rate_deg_s), self.time_s)

    def imu_quaternions(self) -> np.ndarray:
        """What each tip BNO055 reports now, (n, 4) in (w, x, y, z) (mounted, drifted, distorted, noisy,
        quantised)."""
        return self.imu.quaternions_from_rows(self._tip_rows(), self.time_s)

    def imu_readings(self) -> np.ndarray:
        """Every BNO055's report, in sensor order: the n tip IMUs, then the base IMU if the plant has one."""
        return self.imu.quaternions_from_rows(self._tip_rows(), self.time_s, with_base=True)

    def load_cell_voltages(self) -> np.ndarray:
        """Load-cell voltages (n*n_t,)."""
        return self.load_cells.voltages(self._tension)

    def skip_sensor_sample(self) -> None:
        """What ``imu_readings()`` then ``load_cell_voltages()`` draw from the random stream, without
        computing the readings: a sample nobody reads leaves every later one as if it had been read."""
        self.imu.skip_sample(with_base=True)
        self.load_cells.skip_sample(len(self._tension))

    # -- actuators and disturbances -------------------------------------------------------------------
    def set_tendon_payout_m(self, payout_m) -> None:
        """Goal payouts of the internal servo model (m from the straight-arm zero, + lengthens)."""
        self.servos.set_goal_payout_m(payout_m)

    def set_tip_payload(self, mass_kg: float) -> None:
        """Hang ``mass_kg`` at the tip (0 removes it)."""
        self.mechanics.set_tip_payload(mass_kg)

    def add_point_force(self, s_m: float, force_xyz_N, t0_s: float, t1_s: float) -> None:
        """Push with ``force_xyz_N`` (base frame) at arc length ``s_m`` during ``[t0_s, t1_s)``."""
        self.mechanics.add_point_force(s_m, force_xyz_N, t0_s, t1_s)

    def clear_point_forces(self) -> None:
        """Remove every point force."""
        self.mechanics.clear_point_forces()

    def break_tendon(self, tendon: int, broken: bool = True) -> None:
        """Cut (``broken=False``: repair) tendon ``i * n_t + j``: it carries no tension while cut."""
        self.mechanics.break_tendon(tendon, broken)
        self._tension = self.mechanics.tensions_N()


def _unit(v, name: str) -> np.ndarray:
    """``v`` (3 finite values, not zero) as a unit vector; ValueError naming ``name`` otherwise."""
    a = np.asarray(v, dtype=float).reshape(-1)
    norm = float(np.linalg.norm(a)) if a.shape == (3,) and np.all(np.isfinite(a)) else 0.0
    if norm < 1e-9:
        raise ValueError(f"{name} must be 3 finite values, not all zero, got {v!r}")
    return a / norm
