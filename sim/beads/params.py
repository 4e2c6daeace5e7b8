"""Physical parameters of the bead-chain arm, each default with its source.

Sources: the paper is Walker et al., "Closed-Loop Control and Disturbance Mitigation of an Underwater
Multi-Segment Continuum Manipulator", Section II-A (beads, backbone, tendons); handbooks for materials and
hydrodynamics: NiTi from Duerig, Pelton & Stoeckel, "An overview of nitinol medical applications", Mater.
Sci. Eng. A 273-275 (1999) and the ASM Handbook (austenite 70-83 GPa, martensite 28-41 GPa, 6.45 g/cm^3);
PLA from NatureWorks' Ingeo 4043D data sheet (1.24 g/cm^3); epoxy potting resin 1.1-1.2 g/cm^3 (ASM
Engineered Materials Handbook vol. 2); UHMWPE braided line 0.97 g/cm^3; drag and added mass of a circular
cylinder from DNV-RP-C205 "Environmental conditions and environmental loads" (C_D about 1.0-1.2 in
sub-critical flow, C_A = 1.0) and Sumer & Fredsoe, "Hydrodynamics around cylindrical structures"; the
tangential (axial) drag of a cylinder on its wetted area, 0.01-0.03, from cable dynamics (e.g. the
OrcaFlex manual's line hydrodynamics).

Example: ``BeadArmParams().segment_bending_stiffness_Nm_per_rad`` -> about 0.68 N m/rad (NiTi 0.18 plus the
TPU hinges).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BeadArmParams", "G_M_S2"]

G_M_S2 = 9.80665  # standard gravity (CGPM 1901)
_PLA_DENSITY_KG_M3 = 1240.0  # NatureWorks Ingeo 4043D data sheet


@dataclass(frozen=True)
class BeadArmParams:
    """Everything ``sim.beads.arm.BeadArm`` needs (SI units). Defaults: the paper's arm.

    Beads and segments (paper, Section II-A): 3 segments of 1/3 m, 16 PLA beads per segment, 62 mm wide,
    10 g each; the last bead of each segment holds the IMU. Joints: ``links_per_segment`` rigid links per
    segment (16 would be one per bead), ``joints`` ``"alternating"`` (one hinge per link in orthogonal planes,
    as the beads) or ``"pairs"`` (two hinges per link: fewer links for the same bending freedom); by default
    the arm as built, one link per bead (16 per segment, alternating) at a 10 ms step.
    """

    # geometry (the plant's [geometry]; paper Section II)
    segments: int = 3
    segment_length_m: tuple[float, ...] = (1.0 / 3.0,) * 3
    tendons_per_segment: int = 4
    tendon_radius_m: float = 0.025  # eyelets 25 mm off the backbone in 62 mm beads
    proximal_routing_radius_m: float = 0.004  # distal tendons through the plug channel around the rod
    # chain
    # One link per bead, hinged in alternating planes, as built: within 0.12 % of the length of the equivalent
    # Cosserat rod (tests/test_beads_arm.py). 6 links of two orthogonal hinges ("pairs") come within 0.2 %, but
    # their hinges sit at each link's start and weigh a tip load 5-17 % more than PCC statics do (the chain as
    # built: 3-12 %; docs/EXPERIMENTS.md).
    links_per_segment: int = 16
    joints: str = "alternating"
    beads_per_segment: int = 16  # paper
    # beads (paper: 10 g PLA beads, 62 mm wide, 29.5 mm high)
    bead_mass_kg: float = 0.010
    bead_volume_m3: float = 0.010 / _PLA_DENSITY_KG_M3  # flooded bead: its PLA displaces water
    bead_width_m: float = 0.062
    imu_bead_mass_kg: float = 0.025  # estimate: bead, PLA holster and a BNO055 board potted in epoxy
    imu_potting_density_kg_m3: float = 1150.0  # epoxy resin (ASM EM Handbook vol. 2): the extra mass's density
    # backbone (paper: 2 mm NiTi rod the length of the arm)
    backbone_youngs_modulus_Pa: float = 75e9  # NiTi austenite (superelastic at room temperature; ASM)
    backbone_diameter_m: float = 0.002
    backbone_density_kg_m3: float = 6450.0  # NiTi (ASM)
    # Estimate per TPU hinge: segment stiffness 0.68 N m/rad, the mean of the PCC plant's estimates (0.9, 0.6,
    # 0.45). With 2.0 the upright arm's wet weight (1.14 N/m) would pass its self-buckling load 7.84 EI / L^3.
    hinge_stiffness_Nm_per_rad: float = 4.0
    bead_hinge_range_deg: float = 15.0  # estimate: each bead's tilt on its neighbour before the rims touch
    joint_damping_Nms_per_rad: float = 0.003  # estimate: TPU hysteresis, below the water's drag
    # tendons (paper: 4 per segment, each to one XM430 servo through a Bowden cable)
    tendon_diameter_m: float = 0.0005  # estimate: braided UHMWPE line
    tendon_density_kg_m3: float = 970.0  # UHMWPE
    tendon_stiffness_N_per_m: float = 6000.0  # the plant's series stiffness of one tendon path (sim.plant)
    # Axial stiffness EA of the line inside the arm, the spring between the bead friction and the anchor
    # (sim.beads.capstan). Estimate: 0.5 mm braid, 0.196 mm^2, at about half the 100-130 GPa of UHMWPE fibre
    # (DSM Dyneema SK75 data; a braid loses modulus to its helix angle and packing) -> 10 kN.
    tendon_line_EA_N: float = 10000.0
    tendon_friction_coefficient: float = 0.1  # polymer line on PLA eyelets, 0.1-0.2 (estimate)
    eyelet_wrap_rad: float = 0.01  # estimate: misalignment of each bead's eyelet, wrap even when straight
    # water (DNV-RP-C205; tank water)
    drag_coefficient_transverse: float = 1.2  # circular cylinder, sub-critical Re (DNV-RP-C205)
    drag_coefficient_axial: float = 0.02  # tangential, on the wetted area pi D (cable dynamics)
    added_mass_coefficient: float = 1.0  # circular cylinder (DNV-RP-C205)
    water_density_kg_m3: float = 1000.0
    # loads and integration
    gravity_dir_base: tuple[float, float, float] = (0.0, 0.0, -1.0)  # the arm stands up from the tank floor
    gravity_m_s2: float = G_M_S2
    payload_density_kg_m3: float = 7850.0  # steel
    timestep_s: float = 0.01  # one MuJoCo step per 100 Hz control period
    with_water: bool = True  # False: the same arm in air (no buoyancy, drag or added mass)

    def __post_init__(self):
        if self.joints not in ("alternating", "pairs"):
            raise ValueError(f"joints must be 'alternating' or 'pairs', got {self.joints!r}")
        if len(self.segment_length_m) != self.segments:
            raise ValueError(f"segment_length_m must have {self.segments} entries")
        if self.links_per_segment < 1:
            raise ValueError(f"links_per_segment must be >= 1, got {self.links_per_segment}")

    @property
    def backbone_second_moment_m4(self) -> float:
        return math.pi * self.backbone_diameter_m**4 / 64.0

    @property
    def bending_rigidity_Nm2(self) -> float:
        """Equivalent ``EI`` of backbone and hinges: the NiTi rod plus each TPU hinge spread over the spacing
        of hinges bending in the same plane (two bead pitches, the beads alternating)."""
        pitch = self.segment_length_m[0] / self.beads_per_segment
        rod = self.backbone_youngs_modulus_Pa * self.backbone_second_moment_m4
        return rod + self.hinge_stiffness_Nm_per_rad * 2.0 * pitch

    def tendon_spring_split_N_per_m(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(k_arm, k_drive)`` per segment's tendons, N/m: the line inside the arm, ``EA / length`` (the tendon
        of segment i runs through segments 1..i), never softer than twice the series stiffness ``k_t``, and
        the rest of the drive train, so that the two in series give ``k_t``."""
        kt = self.tendon_stiffness_N_per_m
        inside = [sum(self.segment_length_m[: i + 1]) for i in range(self.segments)]
        k_arm = tuple(max(self.tendon_line_EA_N / length, 2.0 * kt) for length in inside)
        k_drive = tuple(1.0 / (1.0 / kt - 1.0 / ka) for ka in k_arm)
        return k_arm, k_drive

    @property
    def segment_bending_stiffness_Nm_per_rad(self) -> float:
        """Moment per bending angle of one segment (``EI / L``), for comparison with the PCC plant."""
        return self.bending_rigidity_Nm2 / self.segment_length_m[0]
