"""Each effect of the bead twin switched off in turn (``topside experiment ... --ablate``).

Why do the figures on the bead twin differ from the paper's, or from the ideal PCC twin's? The same
experiments run again on four variants of the plant, each without one effect, and the report puts their
headline figures beside the plant's own:

- ``no_wet_weight``: every part of the arm neutrally buoyant (gravity's net effect on the arm off; a payload
  still sinks). The beads displace the backbone's and the tendons' wet weight too; the IMU holsters weigh
  what a bead weighs.
- ``no_bead_friction``: the tendons slide through the beads without friction
  (``[beads] tendon_friction_coefficient = 0``).
- ``no_drag``: no water drag on the links (both drag coefficients 0; buoyancy and added mass stay).
- ``pcc_shape``: the same plant file on the PCC twin (``model = "pcc"``): every segment an arc.

Example: ``[v.name for v in variants(Plant())]`` -> ``['no_wet_weight', 'no_bead_friction', 'no_drag', 'pcc_shape']``.
"""

from __future__ import annotations

import dataclasses
import math

from sim.beads.arm_model import arm_design
from sim.beads.from_plant import params_from_plant
from sim.plant import Plant


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    switched_off: str
    """The effect this variant lacks, as the report names it."""
    plant: Plant


def neutral_bead_volume_m3(plant: Plant) -> float:
    """The bead volume at which the whole arm of ``plant`` (beads, backbone, tendons; holsters weighing a
    bead) has no wet weight, from the twin's own mass model."""
    holsters_as_beads = dataclasses.replace(plant.beads, imu_bead_mass_kg=plant.beads.bead_mass_kg)
    p = params_from_plant(dataclasses.replace(plant, beads=holsters_as_beads))
    _, layout = arm_design(p)
    wet_kg = float(layout.dry_mass_kg.sum() - p.water_density_kg_m3 * layout.volume_m3.sum())
    beads = p.beads_per_segment * p.segments
    return p.bead_volume_m3 + wet_kg / (p.water_density_kg_m3 * beads)


def variants(plant: Plant) -> list[Variant]:
    """The four variants of a bead plant (see the module docstring). Raises ``ValueError`` for a PCC plant or
    an arm in air, which have nothing to switch off."""
    if plant.model != "beads":
        raise ValueError(f"--ablate needs a bead plant (model = \"beads\"), this one is model = {plant.model!r}")
    b = plant.beads
    if not b.water_density_kg_m3 > 0.0 or not math.isfinite(b.water_density_kg_m3):
        raise ValueError("--ablate needs the arm in water ([beads] water_density_kg_m3 > 0)")
    return [
        Variant("no_wet_weight", "the arm's wet weight (gravity's net effect)",
                dataclasses.replace(plant, beads=dataclasses.replace(
                    b, bead_volume_m3=neutral_bead_volume_m3(plant), imu_bead_mass_kg=b.bead_mass_kg))),
        Variant("no_bead_friction", "the tendons' friction on the beads",
                dataclasses.replace(plant, beads=dataclasses.replace(b, tendon_friction_coefficient=0.0))),
        Variant("no_drag", "water drag",
                dataclasses.replace(plant, beads=dataclasses.replace(
                    b, drag_coefficient_transverse=0.0, drag_coefficient_axial=0.0))),
        Variant("pcc_shape", "the non-PCC shape (the same plant on the PCC twin: arcs)",
                dataclasses.replace(plant, model="pcc")),
    ]


def headline(report: dict) -> dict[str, dict]:
    """Per controller, the figures the ablation table compares, from a report as ``run`` writes it."""
    runs = report["runs"] if "runs" in report else [report]
    out = {}
    for run in runs:
        row: dict = {}
        if "posture_worst" in run:
            row["posture_worst"] = run["posture_worst"]
            row["posture_within_paper"] = run.get("posture_within_paper")
        if "task" in run:
            t = run["task"]
            row["task_rmse_m"] = t["rmse_m"]
            row["estimate_vs_truth_rmse_m"] = t.get("estimate_vs_truth_rmse_m")
        if "disturbance" in run and run["disturbance"].get("kappa_max_deviation_deg"):
            row["kappa_max_deviation_deg"] = run["disturbance"]["kappa_max_deviation_deg"]
            row["kappa_residual_deg"] = run["disturbance"]["kappa_residual_deg"]
        out[run["controller"]] = row
    return out


def _norm_mm(xyz: dict | None) -> float | None:
    """The norm of a per-axis RMSE ``{"x": m, "y": m, "z": m}``, in mm."""
    return None if not xyz else 1e3 * math.sqrt(sum(v * v for v in xyz.values()))


def _change(base: float | None, value: float | None, unit: str, digits: int = 1) -> str | None:
    if base is None or value is None:
        return None
    if base > 0:
        pct = 100.0 * (value - base) / base
        return f"{base:.{digits}f} -> {value:.{digits}f} {unit} ({pct:+.0f} %)"
    return f"{base:.{digits}f} -> {value:.{digits}f} {unit}"


def reading(base: dict, row: dict) -> str:
    """One sentence: how the headline figures move when the effect is off (``base``, ``row``: one controller's
    ``headline`` entries of the plant and of the variant)."""
    parts = []
    task = _change(_norm_mm(base.get("task_rmse_m")), _norm_mm(row.get("task_rmse_m")), "mm")
    if task:
        parts.append(f"task RMSE (norm of x, y, z) {task}")
    est = _change(_norm_mm(base.get("estimate_vs_truth_rmse_m")), _norm_mm(row.get("estimate_vs_truth_rmse_m")), "mm")
    if est:
        parts.append(f"PCC tip estimate's error {est}")
    if "posture_worst" in base and "posture_worst" in row:
        parts.append("Table I worst " + _change(base["posture_worst"]["value_deg"], row["posture_worst"]["value_deg"],
                                                "deg"))
    if base.get("kappa_max_deviation_deg") and row.get("kappa_max_deviation_deg"):
        parts.append("300 g curvature max " + _change(max(base["kappa_max_deviation_deg"]),
                                                      max(row["kappa_max_deviation_deg"]), "deg"))
    return "; ".join(parts) if parts else "no common figures"


def markdown(ablation: dict) -> list[str]:
    """The report's section for ``ablation`` (``{"base": headline, "variants": [...]}``)."""
    base = ablation["base"]
    lines = ["## Each effect switched off in turn", "",
             "The same experiments, seeds, trials and dwell on variants of this plant, each without one effect "
             "(`lab/experiments/ablation.py`; each variant's own report is in `ablation/NAME/`). The change from this "
             "plant's figures says how much of them that effect makes.", ""]
    for controller, b in base.items():
        lines += [f"Controller `{controller}`:", "",
                  "| plant | switched off | Table I worst (deg) | within 5 deg | task x / y / z (mm) "
                  "| PCC tip vs truth x / y / z (mm) | 300 g curvature max (deg) |",
                  "|---|---|---|---|---|---|---|"]
        rows = [("this plant", "-", b)] + [(f"`{v['name']}`", v["switched_off"], v["headline"].get(controller, {}))
                                           for v in ablation["variants"]]
        for name, off, r in rows:
            lines.append(f"| {name} | {off} | {_worst(r)} | {_within(r)} | {_xyz(r.get('task_rmse_m'))} | "
                         f"{_xyz(r.get('estimate_vs_truth_rmse_m'))} | {_kappa(r)} |")
        lines += ["", "Reading, variant by variant (this plant -> without the effect):", ""]
        for v in ablation["variants"]:
            r = v["headline"].get(controller, {})
            lines.append(f"- without {v['switched_off']} (`{v['name']}`): {reading(b, r)}.")
        lines.append("")
    return lines


def _worst(r: dict) -> str:
    w = r.get("posture_worst")
    return "-" if not w else f"{w['value_deg']:.2f} ({w['variable']}{w['segment']}, posture {w['posture']})"


def _within(r: dict) -> str:
    n = r.get("posture_within_paper")
    return "-" if not n else f"{n['count']} of {n['of']}"


def _xyz(v: dict | None) -> str:
    return "-" if not v else " / ".join(f"{v[a] * 1e3:.1f}" for a in "xyz")


def _kappa(r: dict) -> str:
    k = r.get("kappa_max_deviation_deg")
    return "-" if not k else " / ".join(f"{v:.1f}" for v in k)
