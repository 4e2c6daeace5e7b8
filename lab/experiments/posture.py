"""Configuration-space posture tracking (paper Section IV-A): Table I, each posture held ``dwell_s``.

Errors are measured on the twin's truth (``q_true``) against the goal; the PCC estimate's own error
(``q`` against the goal, and its tip against the true tip) is reported beside it.
"""

from __future__ import annotations

import numpy as np

from lab.experiments import metrics as m
from lab.experiments.postures import TABLE_I_DEG, table_i_q
from lab.experiments.schedule import Action, Recording, Window
from pcc.geometry import ArmGeometry


def windows(dwell_s: float, postures: list[int] | None = None) -> list[Window]:
    """One window per Table I posture (``postures``: 0-based indices, default all)."""
    chosen = range(len(TABLE_I_DEG)) if postures is None else postures
    goals = table_i_q()
    return [Window(f"posture {i + 1}", dwell_s, (Action(0.0, "config", tuple(goals[i].reshape(-1))),))
            for i in chosen]


def measure(rec: Recording, geometry: ArmGeometry) -> list[dict]:
    """Per posture window: RMSE of phi, theta (deg, per segment), curvature vector (deg), tip (m)."""
    out = []
    for label, _, end_s in rec.windows:
        index = int(label.split()[-1])
        phi_d_deg, theta_d_deg = TABLE_I_DEG[index - 1]
        mask = m.steady_mask(rec.t_s, end_s)
        q_true, q, q_d = rec.q_true[mask], rec.q[mask], rec.q_d[mask]
        err = m.config_error(q_true, q_d)
        err_est = m.config_error(q, q_d)
        phi_ok = np.abs(np.asarray(theta_d_deg)) >= m.PHI_DEFINED_DEG
        tip_d = m.tips(geometry, q_d)
        row = {
            "index": index,
            "phi_d_deg": list(phi_d_deg),
            "theta_d_deg": list(theta_d_deg),
            "rmse_phi_deg": _masked(m.deg(m.rms(err[:, :, 0])), phi_ok),
            "rmse_theta_deg": _floats(m.deg(m.rms(err[:, :, 1]))),
            "rmse_kappa_deg": _floats(m.deg(m.rms(m.kappa_error(q_true, q_d)))),
            "rmse_tip_m": float(m.rms(np.linalg.norm(rec.tip_true[mask] - tip_d, axis=1))),
            "estimate": {
                "rmse_phi_deg": _masked(m.deg(m.rms(err_est[:, :, 0])), phi_ok),
                "rmse_theta_deg": _floats(m.deg(m.rms(err_est[:, :, 1]))),
                "rmse_kappa_deg": _floats(m.deg(m.rms(m.kappa_error(q, q_d)))),
                "rmse_tip_vs_truth_m": float(m.rms(np.linalg.norm(rec.tip[mask] - rec.tip_true[mask], axis=1))),
            },
            "samples": int(mask.sum()),
        }
        out.append(row)
    return out


def _floats(a) -> list[float]:
    return [float(v) for v in a]


def _masked(a, ok) -> list[float | None]:
    return [float(v) if good else None for v, good in zip(a, ok, strict=True)]


def combine(trials: list[list[dict]]) -> list[dict]:
    """Average the per-trial posture rows; ``spread`` holds the std over trials of each figure."""
    rows = []
    for per_posture in zip(*trials, strict=True):
        first = per_posture[0]
        row = {k: first[k] for k in ("index", "phi_d_deg", "theta_d_deg")}
        spread = {}
        for key in ("rmse_phi_deg", "rmse_theta_deg", "rmse_kappa_deg", "rmse_tip_m"):
            row[key], spread[key] = _mean(per_posture, lambda r, key=key: r[key])
        est, est_spread = {}, {}
        for key in first["estimate"]:
            est[key], est_spread[key] = _mean(per_posture, lambda r, key=key: r["estimate"][key])
        row["spread"] = spread
        row["estimate"] = est
        row["estimate_spread"] = est_spread
        row["per_trial"] = [{k: r[k] for k in ("rmse_phi_deg", "rmse_theta_deg", "rmse_kappa_deg", "rmse_tip_m")}
                            for r in per_posture]
        rows.append(row)
    return rows


def _mean(rows, get):
    values = [get(r) for r in rows]
    scalar = not isinstance(values[0], list)
    mean, spread = m.mean_and_spread([[v] if scalar else v for v in values])
    return (mean[0], spread[0]) if scalar else (mean, spread)


def worst(rows: list[dict]) -> dict:
    """The largest mean RMSE over postures and segments (theta, phi where defined), and where."""
    best = {"value_deg": -1.0}
    for row in rows:
        for var in ("phi", "theta"):
            for seg, v in enumerate(row[f"rmse_{var}_deg"]):
                if v is not None and v > best["value_deg"]:
                    best = {"value_deg": v, "posture": row["index"], "segment": seg + 1, "variable": var}
    return best


def within(rows: list[dict], limit_deg: float) -> dict:
    """How many (posture, segment) cells have their mean theta RMSE, and phi RMSE where defined, within
    ``limit_deg``: the paper's "within 5 deg for most postures and segments". Example: ``{"count": 22, "of": 24}``."""
    cells = [(v_phi is None or v_phi <= limit_deg) and v_theta <= limit_deg
             for row in rows for v_phi, v_theta in zip(row["rmse_phi_deg"], row["rmse_theta_deg"], strict=True)]
    return {"limit_deg": limit_deg, "count": sum(cells), "of": len(cells)}

