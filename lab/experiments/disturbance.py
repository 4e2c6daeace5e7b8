"""Disturbance mitigation (paper Section IV-C): hold q_d under tip payloads, then seeded random pushes.

Sequence (each phase ``phase_s`` long): settle; attach 200 g at the tip; release; attach 300 g; release;
then ``pushes`` point forces of ``PUSH_FORCE_N`` for ``PUSH_S`` at random arc positions and directions.

Per phase and per variable (phi_i, theta_i on the twin's truth, error against q_d in degrees):
- max deviation: the largest |error| from the phase's start to its end;
- recovery time: from the phase's start until |error| stays within ``RECOVERED_DEG`` to the phase's end
  (0 if it never leaves the band; None if it is outside the band at the end of the phase);
- residual: the RMS error over the phase's last 5 s.
The headline figures (``max_deviation_deg``, ``recovery_s``, ``residual_deg``) are the worst over the two
300 g phases (attach and release), per variable; every phase is listed under ``phases``.

The same three figures on the curvature vector, per segment (``|k - k_d|`` in degrees, ``k = theta (cos phi,
sin phi)``: phi is ill-conditioned where theta_d is small): ``kappa_max_deviation_deg``, ``kappa_recovery_s``
and ``kappa_residual_deg``. After a push, ``push_kappa_recovery_s`` counts from the push's end (``PUSH_S``
after its phase starts), worst over the pushes and segments. ``payload_estimate_error_pct`` is the topside's
tip payload estimate ``PAYLOAD_CHECK_S`` after the 300 g lands against 300 g, in percent;
``payload_release_estimate_kg`` the estimate as long after its release.

Beside the law's figures, three baselines on the same plant (``topside experiment`` runs them with the run's zero
and, with ``--calibrate``, its calibration): the arm's own sag with the motors locked (``locked_motor_baseline``),
the servos sent to the loaded hold's goals as the load lands (``feedforward_oracle``: what any law can reach at
best), and the arm's own recovery from each trial's pushes with its servos held (``locked_push_baseline``,
``locked_push_kappa_recovery_s``: what the arm's stiffness and the water do without a law).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lab.experiments import metrics as m
from lab.experiments.postures import disturbance_q
from lab.experiments.schedule import Action, Recording, Window, sim_action

RECOVERED_DEG = 1.0
PUSH_FORCE_N = (1.0, 2.0)
"""Range of a push's magnitude: a hand-held rod, a few newtons at most."""
PUSH_S = 1.0
PUSH_ARC_M = (0.3, 1.0)
"""Range of the arc position of a push (from the base)."""
HEADLINE = ("payload 300 g", "release 300 g")
HEADLINE_KG = 0.3
PAYLOAD_CHECK_S = 2.0
"""The payload estimate is judged this long after the payload lands or leaves."""


MIN_PHASE_S = 6.0


def phase_length_s(dwell_s: float) -> float:
    """How long each phase of the run lasts at a dwell of ``dwell_s`` (a third of it, at least ``MIN_PHASE_S``)."""
    return max(dwell_s / 3.0, MIN_PHASE_S)


def windows(phase_s: float, seed: int, pushes: int = 4) -> list[Window]:
    q_d = tuple(disturbance_q().reshape(-1))
    rng = np.random.default_rng(seed)
    plan = [Window("settle", phase_s, (Action(0.0, "config", q_d),))]
    for mass_kg, label in ((0.2, "200 g"), (0.0, "release 200 g"), (0.3, "300 g"), (0.0, "release 300 g")):
        name = label if label.startswith("release") else f"payload {label}"
        plan.append(Window(name, phase_s, (sim_action(0.0, "payload", mass_kg=mass_kg),)))
    for k in range(pushes):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        force = direction * rng.uniform(*PUSH_FORCE_N)
        s_m = rng.uniform(*PUSH_ARC_M)
        plan.append(Window(f"push {k + 1}", phase_s, (sim_action(0.0, "point_force", s_m=float(s_m),
                           fx=float(force[0]), fy=float(force[1]), fz=float(force[2]), duration_s=PUSH_S),)))
    return plan


READY_S = 10.0
"""Virtual seconds a held system waits more for ACTIVE before it calibrates."""
LOCKED_MASS_KG = 0.3
LOCKED_SETTLE_S = 20.0
LOCKED_WATCH_S = 1.0


ORACLE_HOLD_S = 25.0
ORACLE_WATCH_S = 15.0
"""How long the oracle is watched after the landing: one phase of the default disturbance run (45 s dwell / 3), so
that its recovery and residual stand beside the law's."""


def _deviation_deg(system, q_d: np.ndarray) -> np.ndarray:
    """|truth - q_d| per variable (phi wrapped), degrees, flattened (phi1, theta1, ...)."""
    return np.degrees(np.abs(m.config_error(np.asarray(system.twin.q)[None], q_d[None])[0])).reshape(-1)


def held_system(plant, controller: str, config_file: str | None = None, zero_level: bool = False, *,
                 config=None, calibrate: bool = False):
    """A lockstep system holding q_d under control after ``LOCKED_SETTLE_S``, and ``q_d``; ``zero_level``: zeroed
    with the vehicle level, then tilted to the plant's attitude, and ``calibrate``: ``topside calibrate`` run
    then, as the experiments' driver does (so a baseline holds with the model the law's run had). ``config`` (a
    ``TopsideConfig``) in place of ``config_file``."""
    from lab.experiments.runner_lockstep import calibrate_in_lockstep
    from lab.experiments.vehicle import starting_plant, tilt_to
    from lab.harness import LockstepSystem
    from topside.config import load_config

    config = (config or load_config(config_file)).replace(control={"controller": controller})
    q_d = disturbance_q()
    system = LockstepSystem(config, starting_plant(plant, zero_level))
    try:
        system.run_for(3.0)
        if zero_level:
            tilt_to(plant, system.sim_command, system.run_for)
        if calibrate:
            if system.topside.safety.mode != "ACTIVE":
                system.run_for(READY_S)
            calibrate_in_lockstep(system)
        system.goto_config(q_d)
        system.run_for(LOCKED_SETTLE_S)
    except BaseException:
        system.close()
        raise
    return system, q_d


def _watch(system, q_d: np.ndarray, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """The deviation after every base step of the lockstep runner (the twin's 10 ms) for ``seconds``, with
    the time since the start of the watch, read from the runner's clock."""
    runner = system.runner
    start_s = runner.now_s
    t, dev = [], []
    while runner.now_s < start_s + seconds - 1e-9:
        runner.step()
        t.append(runner.now_s - start_s)
        dev.append(np.concatenate([_deviation_deg(system, q_d), _kappa_deviation_deg(system, q_d)]))
    dev = np.array(dev)
    n_var = 2 * len(q_d)
    return np.array(t), dev[:, :n_var], dev[:, n_var:]


def _kappa_deviation_deg(system, q_d: np.ndarray) -> np.ndarray:
    """|k_true - k_d| per segment, degrees."""
    return np.degrees(m.kappa_error(np.asarray(system.twin.q)[None], q_d[None])[0])


def locked_motor_baseline(plant, controller: str = "improved", mass_kg: float = LOCKED_MASS_KG,
                          config_file: str | None = None, zero_level: bool = False, calibrate: bool = False) -> dict:
    """The arm's own answer to the payload, what any controller starts from: hold q_d under
    control, then stop the topside (every servo holds its last goal) and attach ``mass_kg`` at the tip.
    Reports the deviation per variable after one control period (what the arm does before a controller
    can have acted on the first sample of the load) and over ``LOCKED_WATCH_S``, in lockstep."""
    system, q_d = held_system(plant, controller, config_file, zero_level, calibrate=calibrate)
    with system:
        period_s = 1.0 / system.config.control.rate_hz
        before = _deviation_deg(system, q_d)
        system.paused.add("topside")
        system.sim_command("payload", mass_kg=mass_kg)
        t, dev, kappa = _watch(system, q_d, LOCKED_WATCH_S)

    def at(seconds: float) -> list[float]:
        return dev[min(int(np.searchsorted(t, seconds - 1e-9)), len(t) - 1)].tolist()

    return {"mass_kg": mass_kg, "control_period_s": period_s, "watch_s": LOCKED_WATCH_S, "zeroed_level": zero_level,
            "calibrated": calibrate,
            "deviation_before_deg": before.tolist(),
            "deviation_after_one_control_period_deg": at(period_s),
            "deviation_at_ms": {str(ms): at(ms / 1e3) for ms in (10, 20, 50, 100)},
            "max_deviation_deg": dev.max(axis=0).tolist(),
            "kappa_max_deviation_deg": kappa.max(axis=0).tolist(),
            "what": "motors locked (topside stopped) while the payload is attached: the arm's own sag, which no "
                    "controller can undo within its first control period"}


def feedforward_oracle(plant, controller: str = "improved", mass_kg: float = LOCKED_MASS_KG,
                       config_file: str | None = None, zero_level: bool = False,
                       watch_s: float = ORACLE_WATCH_S, calibrate: bool = False) -> dict:
    """The best these servos can do against the payload: hold q_d with ``mass_kg`` attached for
    ``ORACLE_HOLD_S`` and keep the servo goals it ends at; release it and hold again; then stop the topside and,
    at the instant the mass is attached once more, send every servo straight to the kept goals (it moves at its
    profile limits). No feedback law can answer sooner than that, nor know the load better; its max deviation
    over ``watch_s`` (a phase of the run) is what a law could reach at best with these servos, in lockstep. Its
    recovery within ``RECOVERED_DEG`` and residual (RMS of the last 5 s) are measured as the law's are: what the
    arm does under the best step of its servo goals, no feedback to take out what friction holds it off by."""
    system, q_d = held_system(plant, controller, config_file, zero_level, calibrate=calibrate)
    with system:
        ids = list(system.config.servo.ids)
        quantum_unloaded = _slip_quantum_deg(system)
        system.sim_command("payload", mass_kg=mass_kg)
        system.run_for(ORACLE_HOLD_S)
        loaded = {i: system.servo_bus.read_register(i, "goal_position") for i in ids}
        held_loaded = _deviation_deg(system, q_d)
        # A hold that ended in HOLD (a safety cause) did not hold the load: its goals are no bound.
        hold_mode, hold_causes = system.topside.safety.mode, sorted(system.topside.safety.causes)
        quantum_loaded = _slip_quantum_deg(system)
        system.sim_command("payload", mass_kg=0.0)
        system.run_for(ORACLE_HOLD_S)
        system.paused.add("topside")
        system.sim_command("payload", mass_kg=mass_kg)
        system.servo_bus.write_goal_ticks(loaded)
        t, dev, kappa = _watch(system, q_d, watch_s)
    steady = m.steady_mask(t, float(t[-1]) + 1e-9)
    return {"mass_kg": mass_kg, "watch_s": watch_s, "hold_s": ORACLE_HOLD_S, "zeroed_level": zero_level,
            "calibrated": calibrate,
            "max_deviation_deg": dev.max(axis=0).tolist(),
            "kappa_max_deviation_deg": kappa.max(axis=0).tolist(),
            "kappa_recovery_s": _recovery(t, kappa, 0.0),
            "kappa_residual_deg": [float(v) for v in m.rms(kappa[steady])],
            "at_s": [float(t[j]) for j in dev.argmax(axis=0)],
            "held_under_load_deg": held_loaded.tolist(),
            "hold_mode": hold_mode, "hold_causes": hold_causes,
            "slip_quantum_deg": None if quantum_loaded is None else {
                "unloaded": quantum_unloaded, "loaded": quantum_loaded,
                "loaded_as_phi": _as_phi_deg(quantum_loaded, q_d[:, 1])},
            "what": "servos sent to the goals of a long hold under the same load at the instant it is attached: "
                    "the best any law can do with these servos"}


def locked_push_baseline(plant, controller: str = "improved", config_file: str | None = None,
                         zero_level: bool = False, watch_s: float = ORACLE_WATCH_S, trials: int = 1,
                         calibrate: bool = False) -> dict:
    """The arm's own answer to the run's pushes, its servos held: per trial (plant seed + trial, the pushes of that
    trial's run), hold q_d under control, stop the topside (every servo keeps its last goal) and give the arm the
    trial's pushes one after the other, each watched for ``watch_s`` (a phase of the run). Its recovery within
    ``RECOVERED_DEG`` from each push's end is measured as the law's is: what the arm's own stiffness and the water
    do with no law at all. A law that recovers sooner damps the arm; one that takes longer adds to its swing."""
    per_trial, deviation = [], []
    moved = False
    for trial in range(trials):
        seeded = dataclasses.replace(plant, seed=plant.seed + trial)
        pushes = [w for w in windows(watch_s, seeded.seed) if w.label.startswith("push")]
        system, q_d = held_system(seeded, controller, config_file, zero_level, calibrate=calibrate)
        with system:
            ids = list(system.config.servo.ids)
            system.paused.add("topside")
            goals = {i: system.servo_bus.read_register(i, "goal_position") for i in ids}
            rows = []
            for window in pushes:
                action = window.actions[0]
                system.sim_command(action.name, **dict(action.params))
                t, _, kappa = _watch(system, q_d, watch_s)
                after = t >= PUSH_S
                rows.append(_recovery(t[after], kappa[after], PUSH_S))
                deviation.append(kappa.max(axis=0))
            moved |= any(system.servo_bus.read_register(i, "goal_position") != goals[i] for i in ids)
        per_trial.append(rows)
    return {"watch_s": watch_s, "trials": trials, "push_s": PUSH_S, "zeroed_level": zero_level, "calibrated": calibrate,
            "kappa_recovery_s": per_trial,
            "push_kappa_recovery_s": _worst_time([v for rows in per_trial for row in rows for v in row]),
            "kappa_max_deviation_deg": np.max(deviation, axis=0).tolist() if deviation else [],
            "servo_goals_moved": bool(moved),
            "what": "servos held (topside stopped) through the same pushes: the arm's own recovery within 1 deg "
                    "after each push ends, per trial, push and segment"}


def _slip_quantum_deg(system) -> list[float] | None:
    """The twin's stick-slip jump per segment at its present state, degrees of curvature
    (``ArmMechanics.slip_quantum_rad``): the finest step a law can move a stuck segment by. None on a
    mechanics model without a lumped friction band per segment (the bead chain's friction is per tendon)."""
    twin = system.twin
    quantum = getattr(twin.mechanics, "slip_quantum_rad", None)
    return None if quantum is None else np.degrees(quantum(twin.time_s)).tolist()


def _as_phi_deg(curvature_deg: list[float], theta_d_rad: np.ndarray) -> list[float | None]:
    """A curvature error sideways to the bend, as the phi error it makes at ``theta_d`` (None where phi is not
    defined, below ``metrics.PHI_DEFINED_DEG``)."""
    return [math.degrees(math.radians(v) / abs(t)) if abs(t) >= math.radians(m.PHI_DEFINED_DEG) else None
            for v, t in zip(curvature_deg, theta_d_rad, strict=True)]


def variable_names(n_segments: int) -> list[str]:
    return [f"{v}{i + 1}" for i in range(n_segments) for v in ("phi", "theta")]


def measure(rec: Recording) -> dict:
    err = m.config_error(rec.q_true, rec.q_d).reshape(len(rec.t_s), -1)
    err_deg = np.degrees(err)
    kappa_deg = np.degrees(m.kappa_error(rec.q_true, rec.q_d))
    phases = []
    for label, start_s, end_s in rec.windows[1:]:
        mask = rec.window_slice(start_s, end_s)
        t, e, ek = rec.t_s[mask], np.abs(err_deg[mask]), kappa_deg[mask]
        steady = m.steady_mask(t, end_s)
        phase = {"label": label, "start_s": start_s,
                 "max_deviation_deg": [float(v) for v in e.max(axis=0)],
                 "recovery_s": _recovery(t, e, start_s),
                 "residual_deg": [float(v) for v in m.rms(err_deg[mask][steady])],
                 "kappa_max_deviation_deg": [float(v) for v in ek.max(axis=0)],
                 "kappa_recovery_s": _recovery(t, ek, start_s),
                 "kappa_residual_deg": [float(v) for v in m.rms(ek[steady])]}
        if label.startswith("push"):
            after = t >= start_s + PUSH_S
            phase["kappa_recovery_after_push_s"] = _recovery(t[after], ek[after], start_s + PUSH_S)
        phases.append(phase)
    head = [p for p in phases if p["label"] in HEADLINE]
    out = {"variables": variable_names(err.shape[1] // 2)}
    out.update(_worst_of(head, ("max_deviation_deg", "recovery_s", "residual_deg", "kappa_max_deviation_deg",
                                "kappa_recovery_s", "kappa_residual_deg")))
    pushes = [v for p in phases for v in p.get("kappa_recovery_after_push_s", [])]
    out["push_kappa_recovery_s"] = _worst_time(pushes) if pushes else None
    out["payload_estimate_kg"] = _estimate_after(rec, "payload 300 g")
    out["payload_release_estimate_kg"] = _estimate_after(rec, "release 300 g")
    est = out["payload_estimate_kg"]
    out["payload_estimate_error_pct"] = None if est is None else 100.0 * abs(est - HEADLINE_KG) / HEADLINE_KG
    out["phases"] = phases
    return out


def _recovery(t: np.ndarray, e: np.ndarray, start_s: float) -> list[float | None]:
    """Per column of ``e``: the time from ``start_s`` until it stays within ``RECOVERED_DEG`` to the end of
    ``t`` (0 if it never leaves the band, None if it is outside at the end)."""
    out = []
    for j in range(e.shape[1]):
        outside = np.flatnonzero(e[:, j] > RECOVERED_DEG)
        if len(outside) == 0:
            out.append(0.0)
        elif outside[-1] == len(t) - 1:
            out.append(None)
        else:
            out.append(float(t[outside[-1] + 1] - start_s))
    return out


def _estimate_after(rec: Recording, label: str) -> float | None:
    """The payload estimate ``PAYLOAD_CHECK_S`` into phase ``label`` (None if not recorded)."""
    span = next((w for w in rec.windows if w[0] == label), None)
    if rec.payload_kg is None or span is None or len(rec.payload_kg) != len(rec.t_s):
        return None
    j = min(int(np.searchsorted(rec.t_s, span[1] + PAYLOAD_CHECK_S - 1e-9)), len(rec.t_s) - 1)
    return float(rec.payload_kg[j])


def _worst_of(rows: list[dict], names: tuple[str, ...]) -> dict:
    """Per element, the worst over ``rows`` of each list in ``names`` (times: None wins; others: the max)."""
    out = {}
    for name in names:
        n = len(rows[0][name])
        if name.endswith("_s"):
            out[name] = [_worst_time([r[name][j] for r in rows]) for j in range(n)]
        else:
            out[name] = [max(r[name][j] for r in rows) for j in range(n)]
    return out


def _worst_time(values: list[float | None]) -> float | None:
    return None if any(v is None for v in values) else max(values)


def combine(trials: list[dict]) -> dict:
    """Worst over trials for the headline figures (deviation, recovery, residual, per variable and on the
    curvature vector per segment; push recovery; payload estimate error)."""
    out = {"variables": trials[0]["variables"]}
    out.update(_worst_of(trials, ("max_deviation_deg", "recovery_s", "residual_deg", "kappa_max_deviation_deg",
                                  "kappa_recovery_s", "kappa_residual_deg")))
    out["push_kappa_recovery_s"] = _worst_time([t["push_kappa_recovery_s"] for t in trials])
    errors = [t["payload_estimate_error_pct"] for t in trials]
    out["payload_estimate_error_pct"] = None if any(v is None for v in errors) else max(errors)
    releases = [t["payload_release_estimate_kg"] for t in trials]
    out["payload_release_estimate_kg"] = None if any(v is None for v in releases) else max(releases)
    out["combined_over_trials"] = "worst (largest) value over trials"
    out["per_trial"] = trials
    return out


def attach_baselines(dist: dict, baselines: dict) -> None:
    """Put the locked-motor, locked-push and oracle baselines into a run's ``disturbance`` object, with the oracle's
    curvature-vector figures beside the run's own (``oracle_kappa_max_deviation_deg``, ``oracle_kappa_recovery_s``,
    ``oracle_kappa_residual_deg``) and the held arm's recovery after the pushes beside the law's
    (``locked_push_kappa_recovery_s``, worst over its trials, pushes and segments)."""
    dist.update(baselines)
    pushes = baselines.get("locked_pushes")
    if pushes is not None:
        dist["locked_push_kappa_recovery_s"] = pushes["push_kappa_recovery_s"]
    oracle = baselines.get("feedforward_oracle")
    if oracle is not None:
        for name in ("kappa_max_deviation_deg", "kappa_recovery_s", "kappa_residual_deg"):
            if name in oracle:
                dist[f"oracle_{name}"] = oracle[name]
