"""Stability margins of the closed loop on the twin: a step response and a frequency sweep, in lockstep.

``topside`` holds the disturbance posture q_d on the lockstep system (lab.harness); then

- **step**: the goal of every segment moves by ``STEP_DEG`` of curvature along the payload's own pattern
  (``s = J_tip^T g``, normalised per segment), and back; overshoot (percent of the step) and the time until
  the curvature error stays within ``SETTLE_FRACTION`` of the step are read on the twin's truth.
- **sweep**: the loop is broken at the plant input. The controller's command ``u`` passes through a wrapper
  that adds ``d(t) = a sin(2 pi f t)`` along the tendon pattern of the payload direction, ``A s``, so the
  servos get ``u + d``. With ``U`` and ``U + D`` the Fourier coefficients at ``f`` of the two projections on
  that pattern (the command's change against the one before the sweep), the loop transfer function is
  ``L(j w) = -U / (U + D)``. The gain margin is ``1 / |L|`` where the phase of ``L`` crosses -180 deg, the
  phase margin ``180 + angle L`` where ``|L|`` crosses 1 (both interpolated on the swept grid, None where
  no crossing lies on it).

The loop is nonlinear (dead band, a saturating integrator, stick-slip), so the figures hold for the swept
amplitude (``SWEEP_AMPLITUDE_M`` of tendon length) about this posture.
"""

from __future__ import annotations

import math

import numpy as np

from lab.experiments.postures import disturbance_q
from pcc.geometry import from_kappa, to_kappa

STEP_DEG = 2.0
SETTLE_FRACTION = 0.1
STEP_WATCH_S = 15.0
SWEEP_HZ = (0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0, 1.4, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0)
"""Up to 10 Hz: the bead chain's tendon mode near 8 Hz is where a law with more gain or less filter lag rings
(docs/EXPERIMENTS.md, *What the loop allows*); the control rate (50 Hz) still samples 10 Hz 5 times a period."""
SWEEP_AMPLITUDE_M = 0.0005
SWEEP_PERIODS = 4
SWEEP_SETTLE_PERIODS = 1
SETTLE_S = 20.0


class _Injector:
    """The node's control law with ``d(t)`` added to its command (every other attribute passes through)."""

    def __init__(self, law, pattern_m: np.ndarray, clock) -> None:
        self.__dict__["_law"] = law
        self.__dict__["pattern_m"] = pattern_m
        self.__dict__["clock"] = clock
        self.__dict__["freq_hz"] = 0.0
        self.__dict__["amplitude_m"] = 0.0
        self.__dict__["log"] = []

    def __getattr__(self, name):
        return getattr(self._law, name)

    def __setattr__(self, name, value):
        if name in self.__dict__:
            self.__dict__[name] = value
        else:
            setattr(self._law, name, value)

    def update(self, q, q_d, l_cmd, tensions_N, dt_s):
        u = self._law.update(q, q_d, l_cmd, tensions_N, dt_s)
        t = self.clock()
        d = self.amplitude_m * math.sin(2.0 * math.pi * self.freq_hz * t)
        self.log.append((t, float(self.pattern_m @ u), d))
        return u + d * self.pattern_m


def _payload_pattern(geometry, q_d: np.ndarray) -> np.ndarray:
    """The curvature pattern (n, 2) of a tip weight at q_d, ``J_tip^T (0, 0, -1)``, each segment's row unit."""
    _, jac = geometry.tip_position_and_jacobian_kappa(to_kappa(q_d))
    s = (jac.T @ np.array([0.0, 0.0, -1.0])).reshape(-1, 2)
    return s / np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-12)


def step_response(system, q_d: np.ndarray) -> dict:
    """Goal step of ``STEP_DEG`` per segment along the payload pattern and back; overshoot and settling."""
    geometry = system.config.geometry
    k_d = to_kappa(q_d)
    step = math.radians(STEP_DEG) * _payload_pattern(geometry, q_d)
    out = {}
    for label, k_from, k_to in (("out", k_d, k_d + step), ("back", k_d + step, k_d)):
        system.goto_config(from_kappa(k_to))
        start = system.runner.now_s
        t, err, along = [], [], []
        while system.runner.now_s < start + STEP_WATCH_S - 1e-9:
            system.runner.step()
            k = to_kappa(system.twin.q)
            t.append(system.runner.now_s - start)
            err.append(np.linalg.norm(k - k_to, axis=1))
            along.append(np.sum((k - k_from) * (k_to - k_from), axis=1) / np.sum((k_to - k_from) ** 2, axis=1))
        t, err, along = np.array(t), np.degrees(np.array(err)), np.array(along)
        band = SETTLE_FRACTION * STEP_DEG
        settle = []
        for j in range(err.shape[1]):
            outside = np.flatnonzero(err[:, j] > band)
            settle.append(None if len(outside) and outside[-1] == len(t) - 1
                          else float(t[outside[-1] + 1]) if len(outside) else 0.0)
        out[label] = {"overshoot_pct": [float(v) for v in 100.0 * np.maximum(along.max(axis=0) - 1.0, 0.0)],
                      "settling_s": settle, "final_error_deg": [float(v) for v in err[-1]]}
    return out


def frequency_sweep(system, injector: _Injector) -> list[dict]:
    """``L(j w)`` per swept frequency (see the module docstring)."""
    rows = []
    for f in SWEEP_HZ:
        period = 1.0 / f
        injector.log.clear()
        injector.freq_hz, injector.amplitude_m = 0.0, 0.0
        system.run_for(0.2)
        base = np.mean([u for _, u, _ in injector.log]) if injector.log else 0.0
        injector.log.clear()
        injector.freq_hz, injector.amplitude_m = f, SWEEP_AMPLITUDE_M
        system.run_for((SWEEP_PERIODS + SWEEP_SETTLE_PERIODS) * period)
        injector.amplitude_m = 0.0
        log = np.array(injector.log)
        t, u, d = log[:, 0], log[:, 1] - base, log[:, 2]
        keep = t >= t[0] + SWEEP_SETTLE_PERIODS * period
        t, u, d = t[keep], u[keep], d[keep]
        phasor = np.exp(-2j * math.pi * f * t)
        cu, cd = np.sum(u * phasor), np.sum(d * phasor)
        loop = -cu / (cu + cd)
        rows.append({"freq_hz": f, "gain": float(abs(loop)), "phase_deg": float(np.degrees(np.angle(loop)))})
    return rows


def margins(rows: list[dict]) -> dict:
    """Gain margin (x and dB) and phase margin (deg) from the sweep rows, linearly interpolated between them.

    Every crossing on the grid is listed (``phase_crossovers``: where the phase passes -180 deg, with the gain
    margin there; ``gain_crossovers``: where ``|L|`` passes 1, with the phase margin there), and the binding
    ones head the result: the smallest gain margin and the smallest phase margin. A loop with a lightly damped
    mode far above its bandwidth (the bead chain's tendon mode near 8 Hz) can cross twice, and the second
    crossing is then the one that rings. The phase is read modulo 360 deg: ``x = angle(L) + 180`` wrapped to
    (-180, 180], so that a crossing is a sign change of ``x`` through 0 (not through +-180) and the phase margin
    is ``x`` (negative on the unstable side). Example: rows at 1 and 2 Hz with ``|L|`` 0.5 and 0.3 and phases
    -170 and -190 deg cross -180 at 1.5 Hz with ``|L|`` 0.4: gain margin 2.5."""
    gains = np.array([r["gain"] for r in rows], dtype=float)
    freqs = np.array([r["freq_hz"] for r in rows], dtype=float)
    x = _wrap_deg(np.array([r["phase_deg"] for r in rows], dtype=float) + 180.0)
    phase_cross, gain_cross = [], []
    for i in range(len(rows) - 1):
        step = _wrap_deg(x[i + 1] - x[i])  # the shorter way round from one point's phase to the next
        if x[i] == 0.0 or (x[i] < 0.0) != (x[i] + step < 0.0):
            w = 0.0 if step == 0.0 else -x[i] / step
            g = gains[i] + w * (gains[i + 1] - gains[i])
            phase_cross.append({"freq_hz": float(freqs[i] + w * (freqs[i + 1] - freqs[i])),
                                "gain_margin": float(1.0 / g) if g > 0.0 else None})
        if (gains[i] - 1.0) * (gains[i + 1] - 1.0) <= 0.0 and gains[i] != gains[i + 1]:
            w = (1.0 - gains[i]) / (gains[i + 1] - gains[i])
            gain_cross.append({"freq_hz": float(freqs[i] + w * (freqs[i + 1] - freqs[i])),
                               "phase_margin_deg": float(_wrap_deg(x[i] + w * step))})
    out = {"gain_margin": None, "gain_margin_db": None, "phase_crossover_hz": None,
           "phase_margin_deg": None, "gain_crossover_hz": None,
           "phase_crossovers": phase_cross, "gain_crossovers": gain_cross}
    finite = [c for c in phase_cross if c["gain_margin"] is not None]
    if finite:
        worst = min(finite, key=lambda c: c["gain_margin"])
        out.update(gain_margin=worst["gain_margin"], gain_margin_db=float(20.0 * math.log10(worst["gain_margin"])),
                   phase_crossover_hz=worst["freq_hz"])
    if gain_cross:
        worst = min(gain_cross, key=lambda c: c["phase_margin_deg"])
        out.update(phase_margin_deg=worst["phase_margin_deg"], gain_crossover_hz=worst["freq_hz"])
    return out


def _wrap_deg(angle):
    """Angles (deg) wrapped to (-180, 180]."""
    return 180.0 - np.mod(180.0 - np.asarray(angle, dtype=float), 360.0)


def measure_margins(plant, config_file: str | None = None, controller: str = "improved") -> dict:
    """Step response and sweep on ``plant`` holding the disturbance posture; see the module docstring."""
    from lab.harness import LockstepSystem
    from topside.config import load_config

    config = load_config(config_file).replace(control={"controller": controller})
    q_d = disturbance_q()
    with LockstepSystem(config, plant) as system:
        system.run_for(3.0)
        system.goto_config(q_d)
        system.run_for(SETTLE_S)
        step = step_response(system, q_d)
        system.run_for(5.0)
        node = system.topside
        pattern = (node.geometry.tendon_jacobian_kappa() @ _payload_pattern(node.geometry, q_d).reshape(-1))
        injector = _Injector(node.controller, pattern / np.linalg.norm(pattern), lambda: system.runner.now_s)
        node.controller = injector
        rows = frequency_sweep(system, injector)
    return {"step": step, "sweep": rows, "margins": margins(rows), "step_deg": STEP_DEG,
            "sweep_amplitude_m": SWEEP_AMPLITUDE_M}


def main(argv=None) -> int:
    """``python -m lab.experiments.margins [PLANT] [CONFIG]``: print the margins as JSON (PLANT "" for the default)."""
    import json
    import sys

    from sim.plant import Plant

    args = sys.argv[1:] if argv is None else argv
    plant = Plant.from_toml(args[0]) if args and args[0] else Plant()
    print(json.dumps(measure_margins(plant, args[1] if len(args) > 1 else None), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
