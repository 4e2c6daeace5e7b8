"""The plant file of the digital twin: every physical parameter of the simulated arm, validated.

A plant file is TOML; every key is optional and defaults describe the paper's arm (Walker et al.,
Section II) where the paper gives a figure, and an engineering estimate, documented in
``dump_default_toml()``, where it does not. Unknown keys and out-of-range values raise ``PlantError``
naming the key (``mechanics.friction_moment_Nm[1]``).

Per-segment lists (``segment_length_m``, ``bending_stiffness_Nm_per_rad``, ...) that are not given take
the default value of the first segment for every segment, so ``[geometry] segments = 6`` alone is a
valid 6-segment arm.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

__all__ = ["Beads", "Geometry", "Imu", "LoadCell", "Mechanics", "Plant", "PlantError", "Servo", "dump_default_toml",
           "toml_value"]


class PlantError(ValueError):
    """A plant file or dict is invalid; the message names the offending key."""


@dataclass(frozen=True)
class Geometry:
    """Backbone and tendon routing (paper Section II-A/C)."""

    segments: int = 3
    segment_length_m: tuple[float, ...] = (1.0 / 3.0,) * 3
    tendon_radius_m: float = 0.025
    tendons_per_segment: int = 4
    proximal_routing_radius_m: float = 0.004


@dataclass(frozen=True)
class Mechanics:
    """Quasi-static, overdamped mechanics in water, per segment."""

    bending_stiffness_Nm_per_rad: tuple[float, ...] = (0.9, 0.6, 0.45)
    tendon_stiffness_N_per_m: float = 6000.0
    friction_moment_Nm: tuple[float, ...] = (0.03, 0.025, 0.02)
    friction_axial_coeff: float = 0.1
    kinetic_friction_ratio: float = 0.7
    stick_speed_rad_s: float = 0.005
    damping_time_s: float = 0.25
    inertia: bool = False
    segment_mass_kg: tuple[float, ...] = (0.2, 0.2, 0.2)
    added_mass_kg_per_m: float = 3.02
    drag_coefficient: float = 1.2
    drag_diameter_m: float = 0.062
    segment_wet_weight_N: tuple[float, ...] = (0.35, 0.35, 0.35)
    gravity_dir_base: tuple[float, float, float] = (0.0, 0.0, -1.0)
    mass_points_per_segment: int = 4
    tip_payload_kg: float = 0.0
    payload_density_kg_m3: float = 7850.0
    water_density_kg_m3: float = 1000.0


@dataclass(frozen=True)
class Beads:
    """The bead-chain mechanics (``model = "beads"``, sim.beads): links, joints, materials, water."""

    links_per_segment: int = 16
    joints: str = "alternating"
    bead_mass_kg: float = 0.010
    bead_volume_m3: float = 0.010 / 1240.0
    imu_bead_mass_kg: float = 0.025
    backbone_youngs_modulus_Pa: float = 75e9
    backbone_diameter_m: float = 0.002
    hinge_stiffness_Nm_per_rad: float = 4.0
    bead_hinge_range_deg: float = 15.0
    joint_damping_Nms_per_rad: float = 0.003
    tendon_friction_coefficient: float = 0.1
    drag_coefficient_transverse: float = 1.2
    drag_coefficient_axial: float = 0.02
    added_mass_coefficient: float = 1.0
    water_density_kg_m3: float = 1000.0
    timestep_s: float = 0.01


@dataclass(frozen=True)
class Imu:
    """BNO055 at each segment tip: mounting, noise, drift."""

    noise_deg: float = 0.3
    heading_drift_deg_per_min: float = 1.0
    mount_rpy_deg: tuple[tuple[float, float, float], ...] = (
        (0.0, 0.0, 90.0),
        (1.5, -1.0, 90.0),
        (-1.0, 2.0, 90.0),
    )
    base_heading_deg: float = 30.0
    base_imu: bool = True
    base_mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_hz: float = 100.0
    heading_distortion_deg: float | tuple[float, ...] = 3.0
    heading_distortion_phase_deg: float | tuple[float, ...] = 0.0


@dataclass(frozen=True)
class Servo:
    """XM430-W350 with a tendon spool."""

    spool_radius_m: float = 0.01
    max_velocity_rad_s: float = 4.8
    torque_limit_Nm: float = 3.0


@dataclass(frozen=True)
class LoadCell:
    """FC2231 compression load cell read by the LabJack."""

    gain_V_per_N: float = 0.036
    offset_V: float = 0.5
    noise_N: float = 0.05


@dataclass(frozen=True)
class Plant:
    """The whole plant file. Example: ``Plant().geometry.segments`` -> ``3``."""

    seed: int = 0
    model: str = "beads"
    geometry: Geometry = Geometry()
    mechanics: Mechanics = Mechanics()
    imu: Imu = Imu()
    servo: Servo = Servo()
    load_cell: LoadCell = LoadCell()
    beads: Beads = Beads()

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Plant:
        """Validate a parsed plant file. Raises ``PlantError`` naming the key."""
        return _build(data)

    @classmethod
    def from_toml(cls, path: str | Path) -> Plant:
        """Load and validate a plant file. Raises ``PlantError`` (with the path) on any error."""
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise PlantError(f"{path}: not valid TOML: {exc}") from None
        except OSError as exc:
            raise PlantError(f"{path}: cannot read plant file: {exc}") from None
        try:
            return _build(data)
        except PlantError as exc:
            raise PlantError(f"{path}: {exc}") from None

    @property
    def n_tendons(self) -> int:
        return self.geometry.segments * self.geometry.tendons_per_segment


# ----------------------------------------------------------------------------------------------------
# Schema: key -> (kind, bounds, documentation). Kinds: int, float, flist (per-segment floats), vec3,
# rpylist (per-segment 3-lists). Bounds are inclusive unless the name says "open".
# ----------------------------------------------------------------------------------------------------

_INF = math.inf

# (section, key, kind, lo, hi, lo_open, unit, reasoning)
_SCHEMA: list[tuple[str, str, str, float, float, bool, str, str]] = [
    ("", "seed", "int", 0, 2**63 - 1, False, "-", "seed of the one numpy Generator behind every noise source"),
    ("", "model", "choice", 0, 0, False, "-",
     "mechanics of the twin: 'pcc' (curvature-vector segments with stick-slip friction, sim.mechanics) or"
     " 'beads' (a MuJoCo chain of rigid beads on elastic hinges, tendons through every bead, sim.beads)"),
    ("geometry", "segments", "int", 1, 64, False, "-",
     "paper: 3 independently controllable segments"),
    ("geometry", "segment_length_m", "flist", 0.0, 5.0, True, "m",
     "paper: a 1 m arm in 3 segments -> 1/3 m each"),
    ("geometry", "tendon_radius_m", "float", 0.0, 0.5, True, "m",
     "beads are 62 mm wide; eyelets 25 mm off the backbone (same assumption as ArmGeometry.paper())"),
    ("geometry", "tendons_per_segment", "int", 3, 16, False, "-", "paper: 4 tendons per segment"),
    ("geometry", "proximal_routing_radius_m", "float", 0.0, 0.5, False, "m",
     "internal routing passes distal tendons through the bead plug around the 2 mm NiTi rod; a 4 mm"
     " offset of that channel couples them weakly into proximal segments (the nominal model assumes 0)"),
    ("mechanics", "bending_stiffness_Nm_per_rad", "flist", 0.0, 1e3, True, "N m/rad",
     "moment per bending angle of a whole segment: NiTi rod EI = 75 GPa * pi (2 mm)^4/64 = 0.059 N m^2,"
     " /L = 0.18 N m/rad, plus the compressible TPU hinges (an estimate: stiffer towards the base)"),
    ("mechanics", "tendon_stiffness_N_per_m", "float", 1.0, 1e7, False, "N/m",
     "series stiffness of one tendon path: ~2 m of braided line through a Bowden sheath, pulleys and the"
     " load-cell bracket; far softer than the line alone"),
    ("mechanics", "friction_moment_Nm", "flist", 0.0, 100.0, False, "N m",
     "bead-on-rail friction moment with no tendon load (dead band at zero tension)"),
    ("mechanics", "friction_axial_coeff", "float", 0.0, 10.0, False, "-",
     "dead band grows by coeff * tendon_radius * axial load (sum of tensions of this and distal segments):"
     " the TPU rails grip harder under tension (paper Section II-A)"),
    ("mechanics", "kinetic_friction_ratio", "float", 0.0, 1.0, True, "-",
     "sliding dead band / sticking dead band: stick-slip; < 1 makes the controller hunt (a jump of about"
     " (1 - ratio) x dead band / stiffness each time a segment breaks away)"),
    ("mechanics", "stick_speed_rad_s", "float", 0.0, 10.0, False, "rad/s",
     "a sliding segment sticks again once it bends slower than this (stiction re-engages)"),
    ("mechanics", "damping_time_s", "float", 0.0, 100.0, True, "s",
     "viscous loss in the TPU hinges, C = K * damping_time (quasi-static model: dk/dt = excess / C, the"
     " relaxation time of a free segment)"),
    ("mechanics", "inertia", "bool", 0.0, 1.0, False, "-",
     "true: second-order motion with the arm's and the entrained water's inertia and quadratic drag"
     " (sim.inertia; slower to simulate). false: the quasi-static model, whose arm has no inertia and so"
     " moves at once under a step load"),
    ("mechanics", "segment_mass_kg", "flist", 0.0, 100.0, False, "kg",
     "dry mass per segment: paper, 16 beads of 10 g, plus the NiTi rod, TPU hinges and plugs, IMU in resin"),
    ("mechanics", "added_mass_kg_per_m", "float", 0.0, 1000.0, False, "kg/m",
     "water moved with the arm per metre: a cylinder of the bead width, rho pi d^2 / 4 = 3.02 kg/m at 62 mm"),
    ("mechanics", "drag_coefficient", "float", 0.0, 10.0, False, "-",
     "quadratic drag of the beaded arm across the flow: 1.2 (a circular cylinder at Re 10^3-10^5)"),
    ("mechanics", "drag_diameter_m", "float", 0.0, 1.0, False, "m",
     "frontal width in the drag law: paper, 62 mm beads"),
    ("mechanics", "segment_wet_weight_N", "flist", -100.0, 100.0, False, "N",
     "weight minus buoyancy per segment: 16 PLA beads of 10 g (rho 1.24) -> 0.30 N, NiTi rod, resin"),
    ("mechanics", "gravity_dir_base", "vec3", -1.0, 1.0, False, "-",
     "unit vector of gravity in the base frame; (0, 0, -1): the arm stands up from the tank floor"),
    ("mechanics", "mass_points_per_segment", "int", 1, 64, False, "-",
     "lumped mass points per segment for weight (evenly spaced at (j + 1/2)/n of the arc)"),
    ("mechanics", "tip_payload_kg", "float", 0.0, 50.0, False, "kg",
     "payload hung at the tip at start (Twin.set_tip_payload changes it)"),
    ("mechanics", "payload_density_kg_m3", "float", 1.0, 1e5, False, "kg/m^3",
     "payload material (steel) for its buoyancy"),
    ("mechanics", "water_density_kg_m3", "float", 0.0, 2000.0, False, "kg/m^3", "tank water"),
    ("imu", "noise_deg", "float", 0.0, 45.0, False, "deg",
     "RMS angle of the white orientation noise per sample (BNO055 fusion jitter)"),
    ("imu", "heading_drift_deg_per_min", "float", -360.0, 360.0, False, "deg/min",
     "slow rotation of every IMU's world frame about world z (magnetometer heading drift)"),
    ("imu", "mount_rpy_deg", "rpylist", -360.0, 360.0, False, "deg",
     "roll, pitch, yaw of each IMU in its segment tip frame: holster turned 90 deg, plus assembly error"),
    ("imu", "base_heading_deg", "float", -360.0, 360.0, False, "deg",
     "heading of the arm base in the IMUs' world frame"),
    ("imu", "base_imu", "bool", 0.0, 1.0, False, "-",
     "a BNO055 on the base plate too (published after the tip IMUs): it drifts with the others, so the"
     " drift cancels, and it tells the topside where phi = 0 points in the IMUs' world frame"),
    ("imu", "base_mount_rpy_deg", "rpy", -360.0, 360.0, False, "deg",
     "roll, pitch, yaw of the base IMU on the base plate (the topside's configuration must know it)"),
    ("imu", "rate_hz", "float", 0.0, 1000.0, True, "Hz", "BNO055 fusion output rate (NDOF: 100 Hz)"),
    ("imu", "heading_distortion_deg", "sensors", 0.0, 45.0, False, "deg",
     "amplitude of each sensor's heading error A sin(heading + phase): residual hard-iron distortion of the"
     " magnetometer after calibration, a one-cycle error of a few degrees, 3 typical (Caruso, 'Applications of"
     " magnetic sensors for low cost compass systems', IEEE PLANS 2000; Gebre-Egziabher et al., J. Aerosp."
     " Eng. 2006); 0 turns it off. One number for every IMU, or a list per sensor: one entry per tip IMU (the"
     " base IMU then undistorted), or one more for the base IMU, last"),
    ("imu", "heading_distortion_phase_deg", "sensors", -360.0, 360.0, False, "deg",
     "phase of the heading distortion: the heading at which it crosses zero going up (one number, or a list"
     " per sensor as for heading_distortion_deg)"),
    ("servo", "spool_radius_m", "float", 0.0, 0.2, True, "m", "tendon spool on the XM430 horn"),
    ("servo", "max_velocity_rad_s", "float", 0.0, 100.0, True, "rad/s",
     "XM430-W350 no-load speed at 12 V: 46 rpm = 4.8 rad/s"),
    ("servo", "torque_limit_Nm", "float", 0.0, 20.0, True, "N m",
     "torque at the current limit (stall 4.1 N m at 12 V); above it the servo stalls and is back-driven"),
    ("load_cell", "gain_V_per_N", "float", 0.0, 100.0, True, "V/N",
     "FC2231 25 lbf amplified: 4 V span over 111 N"),
    ("load_cell", "offset_V", "float", -10.0, 10.0, False, "V", "FC2231 output at zero load"),
    ("load_cell", "noise_N", "float", 0.0, 100.0, False, "N", "white noise on each reading, in newtons"),
    ("beads", "links_per_segment", "int", 1, 64, False, "-",
     "rigid links per segment; paper: 16 beads per segment, one link each (within 0.12 % of the length of the"
     " equivalent Cosserat rod, tests/test_beads_arm.py); 6 links of 'pairs' stay within 0.2 %"),
    ("beads", "joints", "choice", 0, 0, False, "-",
     "'alternating': one hinge per link in alternating orthogonal planes (paper Fig. 1b: neighbouring beads"
     " hinge in orthogonal planes); 'pairs': two orthogonal hinges per link"),
    ("beads", "bead_mass_kg", "float", 0.0, 10.0, True, "kg", "paper: each PLA bead weighs 10 g"),
    ("beads", "bead_volume_m3", "float", 0.0, 1e-2, False, "m^3",
     "water a flooded bead displaces: its PLA, 10 g / 1.24 g/cm^3 (NatureWorks Ingeo 4043D data sheet)"),
    ("beads", "imu_bead_mass_kg", "float", 0.0, 10.0, True, "kg",
     "estimate: the segment's last bead with its PLA holster and a BNO055 board potted in epoxy (paper Sec. II-B)"),
    ("beads", "backbone_youngs_modulus_Pa", "float", 0.0, 1e12, True, "Pa",
     "NiTi, austenite (superelastic at room temperature): 70-83 GPa (ASM Handbook; Duerig et al. 1999)"),
    ("beads", "backbone_diameter_m", "float", 0.0, 0.05, True, "m", "paper: a 2 mm NiTi rod down the centre"),
    ("beads", "hinge_stiffness_Nm_per_rad", "float", 0.0, 1e3, False, "N m/rad",
     "estimate per TPU hinge between beads: with the NiTi rod a segment stiffness of 0.68 N m/rad, the mean of"
     " [mechanics] bending_stiffness_Nm_per_rad"),
    ("beads", "bead_hinge_range_deg", "float", 0.0, 90.0, False, "deg",
     "estimate: how far one bead tilts on its neighbour before their rims touch, either way (the paper gives no"
     " range; 15 deg lets a segment of 8 hinges per plane bend 120 deg, three times its Table I bends); each"
     " model hinge stops at this times the bead hinges it stands for. 0: no stops (a chain of 62 mm beads"
     " without them snakes into a zig-zag under a 300 g load, measured: hinges at +-49 deg)"),
    ("beads", "joint_damping_Nms_per_rad", "float", 0.0, 1e3, False, "N m s/rad",
     "estimate: viscous loss in each TPU hinge, well below the water's drag on the arm"),
    ("beads", "tendon_friction_coefficient", "float", 0.0, 2.0, False, "-",
     "capstan friction of the line on the bead eyelets (polymer on PLA, 0.1-0.2): drive and arm tensions differ"
     " by exp(+-mu wrap) while a tendon moves, and it sticks in between"),
    ("beads", "drag_coefficient_transverse", "float", 0.0, 10.0, False, "-",
     "Morison drag across a link (circular cylinder, sub-critical Re: 1.0-1.2, DNV-RP-C205)"),
    ("beads", "drag_coefficient_axial", "float", 0.0, 10.0, False, "-",
     "tangential drag along a link on its wetted area pi D (0.01-0.03 in cable dynamics)"),
    ("beads", "added_mass_coefficient", "float", 0.0, 10.0, False, "-",
     "added mass of a circular cylinder across its axis (potential flow: 1.0, DNV-RP-C205)"),
    ("beads", "water_density_kg_m3", "float", 0.0, 2000.0, False, "kg/m^3",
     "tank water, for buoyancy, drag and added mass (0: the arm in air)"),
    ("beads", "timestep_s", "float", 0.0, 0.1, True, "s",
     "MuJoCo step (implicitfast); the hinges' armature is sized for it, so 5-10 ms are stable"),
]

# Allowed values of the "choice" keys.
_CHOICES = {("", "model"): ("pcc", "beads"), ("beads", "joints"): ("alternating", "pairs")}

_SECTIONS = {"geometry": Geometry, "mechanics": Mechanics, "imu": Imu, "servo": Servo, "load_cell": LoadCell,
             "beads": Beads}
_PER_SEGMENT_KINDS = ("flist", "rpylist")


def _name(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlantError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise PlantError(f"{name} must be finite, got {value!r}")
    return float(value)


def _bounded(value: float, name: str, lo: float, hi: float, lo_open: bool) -> float:
    low_bad = value <= lo if lo_open else value < lo
    if low_bad or value > hi:
        low = f"> {lo:g}" if lo_open else f">= {lo:g}"
        raise PlantError(f"{name} = {value!r} is out of range (must be {low} and <= {hi:g})")
    return value


def _build(data: dict[str, Any]) -> Plant:
    if not isinstance(data, dict):
        raise PlantError(f"a plant file must be a table, got {type(data).__name__}")
    top_allowed = {"seed", "model", *_SECTIONS}
    for key in data:
        if key not in top_allowed:
            raise PlantError(f"unknown key {key!r} (allowed at top level: {sorted(top_allowed)})")
    for section in _SECTIONS:
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise PlantError(f"[{section}] must be a table, got {table!r}")
        allowed = {key for sec, key, *_ in _SCHEMA if sec == section}
        for key in table:
            if key not in allowed:
                raise PlantError(f"unknown key '{section}.{key}' (allowed in [{section}]: {sorted(allowed)})")

    geometry_table = data.get("geometry", {})
    n_segments = Geometry.segments
    if "segments" in geometry_table:
        n_segments = int(_check("geometry", "segments", geometry_table["segments"]))

    values: dict[str, dict[str, Any]] = {section: {} for section in _SECTIONS}
    top: dict[str, Any] = {}
    for section, key, kind, *_ in _SCHEMA:
        table = data if section == "" else data.get(section, {})
        if key not in table:
            if kind in _PER_SEGMENT_KINDS and section:
                default = getattr(_SECTIONS[section](), key)
                if len(default) != n_segments:
                    values[section][key] = tuple(default[i % len(default)] if kind == "rpylist" else default[0]
                                                 for i in range(n_segments))
            continue
        checked = _check(section, key, table[key], n_segments)
        if section == "":
            top[key] = checked
        else:
            values[section][key] = checked
    values["geometry"]["segments"] = n_segments
    sections = {section: cls(**values[section]) for section, cls in _SECTIONS.items()}
    return Plant(**top, **sections)


def _check(section: str, key: str, value: Any, n_segments: int = 0) -> Any:
    spec = next(s for s in _SCHEMA if s[0] == section and s[1] == key)
    _, _, kind, lo, hi, lo_open, _, _ = spec
    name = _name(section, key)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise PlantError(f"{name} must be an integer, got {value!r}")
        _bounded(float(value), name, lo, hi, lo_open)
        return int(value)
    if kind == "float":
        return _bounded(_number(value, name), name, lo, hi, lo_open)
    if kind == "flist":
        if not isinstance(value, list):
            raise PlantError(f"{name} must be a list of {n_segments} numbers, got {value!r}")
        if len(value) != n_segments:
            raise PlantError(f"{name} must have {n_segments} entries (geometry.segments), got {len(value)}")
        return tuple(_bounded(_number(v, f"{name}[{i}]"), f"{name}[{i}]", lo, hi, lo_open)
                     for i, v in enumerate(value))
    if kind == "sensors":
        if not isinstance(value, list):
            return _bounded(_number(value, name), name, lo, hi, lo_open)
        if len(value) not in (n_segments, n_segments + 1):
            raise PlantError(f"{name} must be a number or a list of {n_segments} (one per tip IMU) or "
                             f"{n_segments + 1} (then the base IMU) numbers, got {len(value)} entries")
        return tuple(_bounded(_number(v, f"{name}[{i}]"), f"{name}[{i}]", lo, hi, lo_open)
                     for i, v in enumerate(value))
    if kind == "choice":
        allowed = _CHOICES[(section, key)]
        if value not in allowed:
            raise PlantError(f"{name} must be one of {list(allowed)}, got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise PlantError(f"{name} must be true or false, got {value!r}")
        return value
    if kind == "rpy":
        if not isinstance(value, list) or len(value) != 3:
            raise PlantError(f"{name} must be a list of 3 numbers [roll, pitch, yaw], got {value!r}")
        return tuple(_bounded(_number(v, f"{name}[{j}]"), f"{name}[{j}]", lo, hi, lo_open) for j, v in enumerate(value))
    if kind == "vec3":
        if not isinstance(value, list) or len(value) != 3:
            raise PlantError(f"{name} must be a list of 3 numbers, got {value!r}")
        vec = [_number(v, f"{name}[{i}]") for i, v in enumerate(value)]
        norm = math.sqrt(sum(v * v for v in vec))
        if abs(norm - 1.0) > 1e-3:
            raise PlantError(f"{name} must be a unit vector (|v| = 1 within 1e-3), got |v| = {norm:.6g}")
        return tuple(v / norm for v in vec)
    if kind == "rpylist":
        if not isinstance(value, list) or len(value) != n_segments:
            raise PlantError(f"{name} must be a list of {n_segments} [roll, pitch, yaw] lists")
        out = []
        for i, rpy in enumerate(value):
            if not isinstance(rpy, list) or len(rpy) != 3:
                raise PlantError(f"{name}[{i}] must be a list of 3 numbers, got {rpy!r}")
            out.append(tuple(_bounded(_number(v, f"{name}[{i}][{j}]"), f"{name}[{i}][{j}]", lo, hi, lo_open)
                             for j, v in enumerate(rpy)))
        return tuple(out)
    raise AssertionError(kind)


def toml_value(value: Any) -> str:
    """A TOML value of a string, boolean, number or (nested) list of them. Example: ``toml_value([1, 2.5])`` ->
    ``'[1, 2.5]'``."""
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dump_default_toml(plant: Plant | None = None) -> str:
    """The complete plant file (every key, units and reasoning in comments); defaults unless ``plant``.

    Example: ``Plant.from_dict(tomllib.loads(dump_default_toml())) == Plant()`` -> ``True``.
    """
    plant = plant or Plant()
    lines = [
        "# Plant file of the subsea-continuum digital twin (arm-twin --plant FILE).",
        "# Every key is optional; these are the defaults, describing the paper's arm (Walker et al.).",
        "# Units are in each key's name and comment. Unknown keys and out-of-range values are errors.",
        "",
    ]
    current = None
    for section, key, _kind, _lo, _hi, _open, unit, why in _SCHEMA:
        if section != current:
            if section:
                lines += ["", f"[{section}]"]
            current = section
        value = getattr(plant, key) if section == "" else getattr(getattr(plant, section), key)
        lines.append(f"# [{unit}] {why}")
        lines.append(f"{key} = {toml_value(value)}")
    return "\n".join(lines) + "\n"


def _field_names(cls: type) -> list[str]:
    return [f.name for f in fields(cls)]


# The schema and the dataclasses must describe the same keys.
for _section, _cls in _SECTIONS.items():
    assert sorted(_field_names(_cls)) == sorted(k for s, k, *_ in _SCHEMA if s == _section), _section
