"""The bead arm's parameters from a plant file: ``[beads]`` plus the keys it shares with the PCC model.

Shared keys keep their sections: ``[geometry]`` (segments, lengths, tendon radius and routing),
``[mechanics] gravity_dir_base``, ``tendon_stiffness_N_per_m`` and ``payload_density_kg_m3``. A
``[beads] water_density_kg_m3 = 0`` is the arm in air (no buoyancy, drag or added mass).
Example: ``params_from_plant(Plant()).links_per_segment`` -> ``16``.
"""

from __future__ import annotations

from sim.beads.params import BeadArmParams
from sim.plant import Plant

__all__ = ["params_from_plant"]


def params_from_plant(plant: Plant) -> BeadArmParams:
    """``BeadArmParams`` of ``plant`` (a validated plant file)."""
    g, m, b = plant.geometry, plant.mechanics, plant.beads
    return BeadArmParams(
        segments=g.segments,
        segment_length_m=tuple(g.segment_length_m),
        tendons_per_segment=g.tendons_per_segment,
        tendon_radius_m=g.tendon_radius_m,
        proximal_routing_radius_m=g.proximal_routing_radius_m,
        links_per_segment=b.links_per_segment,
        joints=b.joints,
        bead_mass_kg=b.bead_mass_kg,
        bead_volume_m3=b.bead_volume_m3,
        imu_bead_mass_kg=b.imu_bead_mass_kg,
        backbone_youngs_modulus_Pa=b.backbone_youngs_modulus_Pa,
        backbone_diameter_m=b.backbone_diameter_m,
        hinge_stiffness_Nm_per_rad=b.hinge_stiffness_Nm_per_rad,
        bead_hinge_range_deg=b.bead_hinge_range_deg,
        joint_damping_Nms_per_rad=b.joint_damping_Nms_per_rad,
        tendon_stiffness_N_per_m=m.tendon_stiffness_N_per_m,
        tendon_friction_coefficient=b.tendon_friction_coefficient,
        drag_coefficient_transverse=b.drag_coefficient_transverse,
        drag_coefficient_axial=b.drag_coefficient_axial,
        added_mass_coefficient=b.added_mass_coefficient,
        water_density_kg_m3=b.water_density_kg_m3,
        with_water=b.water_density_kg_m3 > 0.0,
        gravity_dir_base=tuple(m.gravity_dir_base),
        payload_density_kg_m3=m.payload_density_kg_m3,
        timestep_s=b.timestep_s,
    )
