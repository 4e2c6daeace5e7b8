"""The stability margins read from a frequency sweep (lab.experiments.margins.margins), checked against closed forms.

The sweep itself runs on the twin (``python -m lab.experiments.margins``); what is checked here is how the margins
are read from its rows: on the transfer function of an integrator with a lag and a delay, whose margins have a
closed form, and on a loop with a second crossing above its bandwidth, where the second one binds.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from lab.experiments.margins import margins


def _rows(loop, freqs_hz) -> list[dict]:
    values = [loop(2.0 * math.pi * f) for f in freqs_hz]
    return [{"freq_hz": float(f), "gain": float(abs(v)), "phase_deg": float(np.degrees(np.angle(v)))}
            for f, v in zip(freqs_hz, values, strict=True)]


def test_margins_of_an_integrator_with_lag_and_delay_match_the_closed_form():
    # L(jw) = K e^{-jwT} / (jw (1 + jw tau)): phase -90 - atan(w tau) - w T (deg), |L| = K / (w sqrt(1 + (w tau)^2)).
    gain, tau, delay = 2.0, 0.3, 0.05

    def loop(w):
        return gain * np.exp(-1j * w * delay) / (1j * w * (1.0 + 1j * w * tau))

    w_pc = brentq(lambda w: math.atan(w * tau) + w * delay - math.pi / 2.0, 1e-3, 100.0)
    w_gc = brentq(lambda w: gain / (w * math.hypot(1.0, w * tau)) - 1.0, 1e-3, 100.0)
    gm = w_pc * math.hypot(1.0, w_pc * tau) / gain
    pm = 90.0 - math.degrees(math.atan(w_gc * tau) + w_gc * delay)

    got = margins(_rows(loop, np.geomspace(0.05, 30.0, 500)))
    assert math.isclose(got["gain_margin"], gm, rel_tol=2e-3)
    assert math.isclose(got["gain_margin_db"], 20.0 * math.log10(gm), rel_tol=2e-3)
    assert math.isclose(got["phase_crossover_hz"], w_pc / (2.0 * math.pi), rel_tol=2e-3)
    assert math.isclose(got["gain_crossover_hz"], w_gc / (2.0 * math.pi), rel_tol=2e-3)
    assert math.isclose(got["phase_margin_deg"], pm, abs_tol=0.1)
    # With the delay the phase keeps falling past -540 deg: every pass of -180 (mod 360) is a crossing, and the first
    # one, with the most gain, binds.
    assert len(got["phase_crossovers"]) > 1
    assert got["gain_margin"] == min(c["gain_margin"] for c in got["phase_crossovers"])


def test_a_lightly_damped_mode_above_the_bandwidth_sets_the_margin_when_it_crosses_with_more_gain():
    # A slow loop (an integrator with lag and delay, its phase crossing near 0.4 Hz with a wide margin) plus a
    # resonance at 8 Hz behind a 30 ms delay: the resonance crosses -180 deg with |L| above 1, so it binds, the way
    # the bead chain's tendon mode binds a law with less filter lag (docs/EXPERIMENTS.md, *What the loop allows*).
    def loop(w):
        slow = 0.5 * np.exp(-1j * w * 0.3) / (1j * w * (1.0 + 1j * w * 0.5))
        wn, zeta = 2.0 * math.pi * 8.0, 0.05
        mode = 0.12 * wn ** 2 / (wn ** 2 - w ** 2 + 2j * zeta * wn * w) * np.exp(-1j * w * 0.03)
        return slow + mode

    got = margins(_rows(loop, np.geomspace(0.1, 12.0, 600)))
    first = got["phase_crossovers"][0]
    assert first["freq_hz"] < 1.0 and first["gain_margin"] > 10.0
    assert 7.0 < got["phase_crossover_hz"] < 9.0 and got["gain_margin"] < 1.0 and got["gain_margin_db"] < 0.0
    # The resonance crosses unit gain twice: on the way up with margin to spare, past its peak on the unstable
    # side (the ring); the binding phase margin is that one.
    assert got["phase_margin_deg"] < 0.0 < max(c["phase_margin_deg"] for c in got["gain_crossovers"])
    assert 7.0 < got["gain_crossover_hz"] < 9.0


def test_a_phase_passing_zero_is_no_crossing_and_one_passing_plus_minus_180_is():
    through_zero = [{"freq_hz": 1.0, "gain": 0.5, "phase_deg": -10.0}, {"freq_hz": 2.0, "gain": 0.3, "phase_deg": 10.0}]
    assert margins(through_zero)["phase_crossovers"] == []
    assert margins(through_zero)["gain_margin"] is None
    wrapped = [{"freq_hz": 1.0, "gain": 0.5, "phase_deg": 170.0}, {"freq_hz": 2.0, "gain": 0.3, "phase_deg": -170.0}]
    got = margins(wrapped)
    assert math.isclose(got["phase_crossover_hz"], 1.5) and math.isclose(got["gain_margin"], 2.5)
