"""The paper's arm as a ``ChainDesign``: link masses and volumes, joints, added mass, tendon routing.

Per link (``links_per_segment`` per segment, each standing for ``beads_per_segment / links_per_segment``
beads): the beads' PLA, the IMU holster's extra mass on each segment's last link, the NiTi backbone through
it and every tendon that passes it; volumes likewise, so that weight minus buoyancy follows from
densities. Added mass of the water a link carries across: ``C_a rho pi D^2 / 4`` per metre of a cylinder
of the bead width ``D`` (DNV-RP-C205), put in the link's mass and transverse inertia; MuJoCo's gravity is
off and ``sim.beads.arm`` applies weight and buoyancy itself, so the entrained water weighs nothing.

Tendon ``i * n_t + j`` (segment i, tendon j at angle ``sigma_j = (2 j + 1) pi / n_t``) runs from a site on
the base through one site per link, at mid-height: at ``tendon_radius_m`` in its own segment and at
``proximal_routing_radius_m`` through the segments before it, and ends at its segment's last link.

Joint armature: the explicit springs (joints, taut tendons) of a light link bound MuJoCo's time step; each
hinge gets the rotor inertia that keeps its own spring mode at ``omega h <= STABLE_OMEGA_H``. It is far
below the arm's inertia in its bending modes (``tests/test_beads_arm.py`` checks the period).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.beads.chain import joint_layout, joint_stiffness
from sim.beads.mjcf import ChainDesign, TendonPath
from sim.beads.params import BeadArmParams

__all__ = ["ArmLayout", "STABLE_OMEGA_H", "arm_design"]

STABLE_OMEGA_H = 0.7
"""``omega h`` kept by each hinge's armature (semi-implicit Euler is stable below 2)."""


@dataclass(frozen=True)
class ArmLayout:
    """What the runtime needs to know about the generated arm, per link (n_links,) and per tendon."""

    link_lengths_m: np.ndarray
    link_start_m: np.ndarray  # arc length of each link's proximal node
    link_segment: np.ndarray  # segment of each link
    holster_links: np.ndarray  # last link of each segment (n_segments,)
    dry_mass_kg: np.ndarray
    volume_m3: np.ndarray
    added_mass_kg: np.ndarray
    tendon_end_link: np.ndarray  # (n_tendons,)
    tendon_site_count: np.ndarray  # sites on each tendon's path (n_tendons,)


def _link_masses(p: BeadArmParams, lengths: np.ndarray, segment: np.ndarray, last_of_segment: np.ndarray):
    beads_per_link = p.beads_per_segment / p.links_per_segment
    rod_area = math.pi * p.backbone_diameter_m**2 / 4.0
    tendon_area = math.pi * p.tendon_diameter_m**2 / 4.0
    tendons_through = (p.segments - segment) * p.tendons_per_segment
    imu_extra = (p.imu_bead_mass_kg - p.bead_mass_kg) * last_of_segment
    mass = (beads_per_link * p.bead_mass_kg + imu_extra + p.backbone_density_kg_m3 * rod_area * lengths
            + tendons_through * p.tendon_density_kg_m3 * tendon_area * lengths)
    volume = (beads_per_link * p.bead_volume_m3 + imu_extra / p.imu_potting_density_kg_m3 + rod_area * lengths
              + tendons_through * tendon_area * lengths)
    return mass, volume


def arm_design(p: BeadArmParams) -> tuple[ChainDesign, ArmLayout]:
    """The generator's input for the arm ``p`` and the layout the runtime reads. Example: the default arm
    has 48 links, 48 hinges and 12 tendons of 17, 33 and 49 sites."""
    n_seg, per = p.segments, p.links_per_segment
    lengths = np.concatenate([np.full(per, length / per) for length in p.segment_length_m])
    n = lengths.size
    segment = np.repeat(np.arange(n_seg), per)
    last = np.zeros(n)
    last[per - 1::per] = 1.0
    starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    mass, volume = _link_masses(p, lengths, segment, last)
    radius = p.bead_width_m / 2.0
    added = (p.added_mass_coefficient * p.water_density_kg_m3 * math.pi * radius**2 * lengths
             if p.with_water else np.zeros(n))
    inertia = np.empty((n, 3))
    inertia[:, 0] = mass * (3.0 * radius**2 + lengths**2) / 12.0 + added * lengths**2 / 12.0
    inertia[:, 1] = inertia[:, 0]
    inertia[:, 2] = mass * radius**2 / 2.0

    joints = tuple(joint_layout(lengths, p.joints, torsion=False))
    stiffness = joint_stiffness(list(joints), p.bending_rigidity_Nm2, 0.0)
    # Taut tendons of the hinge's own segment add about 2 k_t r^2 (two tendons per bending plane). A tendon
    # stuck in the beads shows the arm its stiffer inner line (sim.beads.capstan; at most 5 k_t with the
    # default line): omega h stays below 1.4, inside semi-implicit Euler's bound of 2, and the armature, which
    # shifts the released arm's modes, stays that of the series stiffness.
    own_tendons = 2.0 * p.tendon_stiffness_N_per_m * p.tendon_radius_m**2
    armature = (stiffness + own_tendons) * (p.timestep_s / STABLE_OMEGA_H) ** 2

    n_t = p.tendons_per_segment
    tendons = []
    for i in range(n_seg):
        for j in range(n_t):
            sigma = (2 * j + 1) * math.pi / n_t
            c, s = math.cos(sigma), math.sin(sigma)
            base_r = p.tendon_radius_m if i == 0 else p.proximal_routing_radius_m
            sites = [(-1, (base_r * c, base_r * s, 0.0))]
            for k in range((i + 1) * per):
                r = p.tendon_radius_m if segment[k] == i else p.proximal_routing_radius_m
                sites.append((k, (r * c, r * s, lengths[k] / 2.0)))
            tendons.append(TendonPath(tuple(sites)))

    design = ChainDesign(
        link_lengths_m=lengths,
        link_mass_kg=mass + added,
        link_com_m=lengths / 2.0,
        link_inertia_kg_m2=inertia,
        joints=joints,
        joint_stiffness_Nm_per_rad=stiffness,
        joint_damping_Nms_per_rad=np.full(len(joints), p.joint_damping_Nms_per_rad),
        joint_armature_kg_m2=armature,
        joint_range_rad=_joint_range_rad(p),
        gravity_m_s2=(0.0, 0.0, 0.0),
        timestep_s=p.timestep_s,
        radius_m=radius,
        tendons=tuple(tendons),
        drive_stiffness_N_per_m=p.tendon_stiffness_N_per_m,
        payload_body=True,
        velocity_sensors=True,
    )
    layout = ArmLayout(
        link_lengths_m=lengths,
        link_start_m=starts,
        link_segment=segment,
        holster_links=np.arange(per - 1, n, per),
        dry_mass_kg=mass,
        volume_m3=volume,
        added_mass_kg=added,
        tendon_end_link=np.repeat((np.arange(n_seg) + 1) * per - 1, n_t),
        tendon_site_count=np.array([len(t.sites) for t in tendons]),
    )
    return design, layout


def _joint_range_rad(p) -> float:
    """Each model hinge's stop: the bead hinges it stands for (per bending plane, ``beads_per_segment / 2`` per
    segment) times one bead's range. Example: 16 beads, 6 links of x-y pairs, 15 deg -> 8 / 6 x 15 = 20 deg."""
    if p.bead_hinge_range_deg <= 0.0:
        return 0.0
    per_plane = p.links_per_segment if p.joints == "pairs" else max(p.links_per_segment / 2.0, 1.0)
    return math.radians(p.bead_hinge_range_deg * (p.beads_per_segment / 2.0) / per_plane)

