"""The MJCF generator: a ``ChainDesign`` (links, joints, tendons, drives) becomes a MuJoCo model string.

The model is always built here, in code, from one design; nothing edits the XML by hand. Conventions (MuJoCo
XML reference, mujoco.readthedocs.io/en/stable/XMLreference.html): SI units, radians; a fixed body ``base`` at
the world origin, the backbone along its +z; body ``link{k}`` has its frame at its proximal node, z along the
backbone, nested in ``link{k-1}``; its hinges (``j{k}{axis}``) sit at that node. Contacts are disabled (the
beads touch only through their hinges, which the joints model). With ``joint_range_rad`` each bending hinge
has a limit (the bead rims touching) and MuJoCo's constraint solver runs for those limits alone; without it
the solver is disabled too (the model then has no contacts, limits or equalities). With tendons: a site per
link on each tendon's path (``t{i}_{k}``); with ``spatial_tendons`` also a spatial tendon ``tendon{i}`` from
the base site to its last link and, if a drive stiffness is given, a pull-only position actuator ``drive{i}``
(force ``-k max(0, length - ctrl)``, ``ctrl`` the drive length). Without them the sites alone are written, for
a runtime that computes the tendons itself from the sites (``sim.beads.tendons``). With ``velocity_sensors`` a
``framelinvel`` sensor per link gives the velocity of its centre of mass (world frame) in ``sensordata``,
three values per link, computed by MuJoCo in ``mj_step1``. An optional massless body ``payload`` at the last
link's tip carries a payload (its mass is set at run time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.beads.chain import JointSpec

__all__ = ["ChainDesign", "TendonPath", "build_mjcf"]

# A pull-only drive may pull this hard at most (N): far above any tendon's break load, so never reached.
_DRIVE_FORCE_LIMIT_N = 1e6


@dataclass(frozen=True)
class TendonPath:
    """A tendon's route: ``sites`` lists ``(link, (x, y, z))`` from the base (link -1) outwards, positions in
    that link's frame (m)."""

    sites: tuple[tuple[int, tuple[float, float, float]], ...]


@dataclass(frozen=True)
class ChainDesign:
    """Everything the generator needs, per link and per joint (SI units).

    ``link_inertia_kg_m2`` rows are principal moments about the link's centre of mass (x, y, z in the link
    frame); ``link_com_m`` is the height of that centre above the link's proximal node.
    """

    link_lengths_m: np.ndarray
    link_mass_kg: np.ndarray
    link_com_m: np.ndarray
    link_inertia_kg_m2: np.ndarray
    joints: tuple[JointSpec, ...]
    joint_stiffness_Nm_per_rad: np.ndarray
    joint_damping_Nms_per_rad: np.ndarray
    joint_armature_kg_m2: np.ndarray
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    timestep_s: float = 0.002
    radius_m: float = 0.01
    tendons: tuple[TendonPath, ...] = field(default_factory=tuple)
    drive_stiffness_N_per_m: float = 0.0
    payload_body: bool = False
    spatial_tendons: bool = True
    velocity_sensors: bool = False
    joint_range_rad: float = 0.0
    """Each hinge's stop (rad, either way): the beads touching. 0: no stops (and no constraint solver)."""


def _vec(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in values)


def build_mjcf(design: ChainDesign, name: str = "bead_chain") -> str:
    """The MJCF text of ``design``. Example: ``mujoco.MjModel.from_xml_string(build_mjcf(d)).nbody`` is
    ``n_links + 2`` (world, base, links) or one more with a payload body."""
    n = len(design.link_lengths_m)
    sites_by_link: dict[int, list[str]] = {}
    for i, path in enumerate(design.tendons):
        for link, pos in path.sites:
            sites_by_link.setdefault(link, []).append(f'<site name="t{i}_{link + 1}" pos="{_vec(pos)}" size="0.002"/>')

    joints_by_link: dict[int, list[str]] = {}
    for joint, k, c, a in zip(design.joints, design.joint_stiffness_Nm_per_rad, design.joint_damping_Nms_per_rad,
                              design.joint_armature_kg_m2, strict=True):
        joints_by_link.setdefault(joint.link, []).append(
            f'<joint name="j{joint.link}{joint.axis}" type="hinge" axis="{_vec(joint.axis_vector)}" '
            f'stiffness="{k:.17g}" damping="{c:.17g}" armature="{a:.17g}"'
            + (f' range="{-design.joint_range_rad:.17g} {design.joint_range_rad:.17g}"'
               if design.joint_range_rad > 0.0 and joint.axis != "z" else "") + '/>')

    lines = [
        f'<mujoco model="{name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{design.timestep_s:.17g}" gravity="{_vec(design.gravity_m_s2)}" '
        'integrator="implicitfast">',
        '    <flag contact="disable"/>' if design.joint_range_rad > 0.0 else
        '    <flag contact="disable" constraint="disable"/>',
        '  </option>',
        '  <worldbody>',
        '    <body name="base" pos="0 0 0">',
    ]
    lines += [f"      {s}" for s in sites_by_link.get(-1, [])]
    indent = "      "
    for k in range(n):
        parent_len = 0.0 if k == 0 else float(design.link_lengths_m[k - 1])
        length = float(design.link_lengths_m[k])
        lines.append(f'{indent}<body name="link{k}" pos="0 0 {parent_len:.17g}">')
        inner = indent + "  "
        lines.append(f'{inner}<inertial pos="0 0 {float(design.link_com_m[k]):.17g}" '
                     f'mass="{float(design.link_mass_kg[k]):.17g}" '
                     f'diaginertia="{_vec(design.link_inertia_kg_m2[k])}"/>')
        lines += [f"{inner}{j}" for j in joints_by_link.get(k, [])]
        lines.append(f'{inner}<geom type="capsule" fromto="0 0 0 0 0 {length:.17g}" size="{design.radius_m:.17g}" '
                     'contype="0" conaffinity="0" mass="0"/>')
        lines += [f"{inner}{s}" for s in sites_by_link.get(k, [])]
        if k == n - 1 and design.payload_body:
            lines.append(f'{inner}<body name="payload" pos="0 0 {length:.17g}">')
            lines.append(f'{inner}  <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>')
            lines.append(f"{inner}</body>")
        indent = inner
    for k in range(n - 1, -1, -1):
        indent = "      " + "  " * k
        lines.append(f"{indent}</body>")
    lines += ["    </body>", "  </worldbody>"]
    if design.tendons and design.spatial_tendons:
        lines.append("  <tendon>")
        for i, path in enumerate(design.tendons):
            lines.append(f'    <spatial name="tendon{i}" width="0.001">')
            lines += [f'      <site site="t{i}_{link + 1}"/>' for link, _ in path.sites]
            lines.append("    </spatial>")
        lines.append("  </tendon>")
        if design.drive_stiffness_N_per_m > 0.0:
            lines.append("  <actuator>")
            for i in range(len(design.tendons)):
                lines.append(f'    <position name="drive{i}" tendon="tendon{i}" '
                             f'kp="{design.drive_stiffness_N_per_m:.17g}" '
                             f'forcerange="{-_DRIVE_FORCE_LIMIT_N:.17g} 0"/>')
            lines.append("  </actuator>")
    if design.velocity_sensors:
        lines.append("  <sensor>")
        lines += [f'    <framelinvel name="v{k}" objtype="body" objname="link{k}"/>' for k in range(n)]
        lines.append("  </sensor>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"
