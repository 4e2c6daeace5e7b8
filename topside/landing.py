"""The landing detector: a tip load that lands (or leaves) told from the IMUs' first tenth of a second.

A 300 g payload landing on the bead twin's tip bends segment 1 by 33 deg over 2.5 s with the servos held; the
improved law's integral takes at most 8 deg/s of curvature, so it holds the load only after about 15 deg of sag
(docs/EXPERIMENTS.md). The load observer (topside/load.py) is static: during the sag it reads the law's own
pull against the water's drag as load, so it cannot say how heavy the payload is until the arm has settled.

This detector reads the weight from the shape of the arm's first answer instead. In water the arm answers a
tip weight ``w`` (N, along gravity ``g``), its tendons held, with a sag that starts at the tip and spreads to
the base. The model of that answer is per segment: segment i's curvature moves along the generalised moment
the weight puts on it, ``m_i = (J_tip(k_d)^T g)_i`` (2 numbers: m per N), scaled by a response ``a_i(t)``
(rad of curvature per N m, ``t`` after the landing) measured on the arm:

    k(t) - k_before = w h(t),   h_i(t) = a_i(t) m_i                                      (2n,) per sample

Every control cycle the detector tests the hypotheses "a weight changed ``lag`` cycles ago", ``lag`` up to
``LATE_SAMPLES`` either side of ``landing_fit_s``: over the samples since, the least-squares weight
``w = <e, H> / <H, H>`` (``e`` the curvature since, against the mean of the samples before) and how much of
``e`` it explains (``R^2``). Once the best of them says the change came at least ``landing_fit_s`` ago, with
``|w|`` past ``landing_min_N`` and ``R^2`` past ``landing_min_fit``, ``w`` is announced once: the improved law
puts the tendon change that holds its goal under ``landing_gain w`` into its integral at once
(``ImprovedController.kick``), so the servos start reeling in a tenth of a second after the landing, and the
integral and the statics then take over as before. A release is the same with ``w < 0``, but no more than what
was told landed (``carried_N``): a load cannot leave that did not land, so the end of an upward push, or a slip
after a release, is not taken for one. While a told load is carried, and for ``load.carry_hold_s`` after it is
told gone, the law holds every segment's pretension ``load.carry_pretension_N`` higher (``carrying``): the
antagonists of the tendons that hold the load stay taut instead of going slack (docs/EXPERIMENTS.md).

It is armed only at a held goal (unchanged for ``landing_after_s``, counted again after each announcement)
where the arm was calm before the hypothesised change: every segment's curvature within ``landing_calm_deg``
of the goal for ``landing_calm_s``. So a goal that moves, a push in progress, or the arm's own way back after a
kick does not read as a landing, and each load change is announced once.

Assumptions, and where they fail: the arm is at rest when the load changes (a landing during a move is left
to the integral); the response ``a_i`` is the arm's at the posture it was measured at, scaled by the moment the
weight puts on each segment (the sag's speed at another posture, another attitude or on another arm is off by
what the drag and the added mass change there); the first tenth of a second of a chain held by friction is
not the same twice, so the weight is read to within about half (the integral takes the rest, as it took all of
it before); a push whose shape is a tip weight's is taken for one, and its end for the weight leaving. A
straight arm under gravity along its axis has no moment (``m = 0``): nothing is told there.

Example: with the default response (``load.landing_response``, measured on the bead twin's default plant at the
disturbance posture by ``python -m lab.experiments.landing``) the 300 g payload (2.57 N in water) landing there
is told as 1.9-3.0 N 0.08-0.12 s after it lands (plant seeds 0-2, the chain as built).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pcc.geometry import ArmGeometry, to_kappa
from topside.config import LoadConfig, landing_response_error

LANDING_RESPONSE_PAPER_ARM = (
    (-0.000428, 0.001622, -0.0003659),
    (0.002169, -0.002501, 0.03743),
    (-0.0004999, 0.003899, 0.03),
    (0.001685, -0.001349, 0.03261),
    (0.0004441, 0.001511, 0.06063),
    (-0.002142, 0.008466, 0.07508),
    (-0.004963, 0.01958, 0.07195),
    (0.0008188, 0.02018, 0.08884),
    (0.002022, 0.02341, 0.1092),
    (-0.000394, 0.02826, 0.1372),
    (0.002426, 0.04074, 0.1198),
    (0.001817, 0.04738, 0.1284),
    (0.003707, 0.05716, 0.1186),
    (0.006651, 0.06557, 0.09451),
    (0.00876, 0.06754, 0.1034),
)
"""The default arm's ``a_i(t)`` (rad per N m; rows 20 ms apart, from 20 ms after the landing): measured on the
bead twin's default plant (the paper's arm, then lumped into 6 links of two hinges per segment), 300 g at the
disturbance posture, plant seeds 0-2, by ``python -m lab.experiments.landing``. On the chain as built (one link per
bead) each row's norm is within 20 % of it from 0.1 s on, and it holds the 300 g peak lower than that measurement
(docs/EXPERIMENTS.md, *The twin as built*)."""

BASELINE_SAMPLES = 5
"""Samples before the hypothesised landing whose mean is the curvature before it (IMU noise averaged)."""
LATE_SAMPLES = 3
"""The landing is hypothesised ``fit_samples`` ago and up to this many cycles earlier; the best fit is taken (on
the bead twin a segment held by friction may start a cycle or two later than the response says)."""


class LandingDetector:
    """See the module docstring. ``update`` once per control cycle with the estimate and the goal; it returns
    the weight (N in water, along gravity; > 0 landed, < 0 left) the cycle announces, or 0."""

    def __init__(self, geometry: ArmGeometry, load: LoadConfig, control_period_s: float, reporter=None) -> None:
        self.geometry = geometry
        self.config = load
        self.reporter = reporter
        self._n = geometry.n_segments
        response = landing_response(load, self._n)
        self.enabled = load.estimate and load.landing_fit_s > 0.0 and response is not None
        self.fit_samples = max(1, int(round(load.landing_fit_s / control_period_s)))
        rows = self.fit_samples + LATE_SAMPLES
        if self.enabled and rows > len(response):
            raise ValueError(f"load.landing_fit_s = {load.landing_fit_s} s needs {rows} rows of "
                             f"load.landing_response (one per {control_period_s} s control period, "
                             f"{LATE_SAMPLES} more for a late start), it has {len(response)}")
        # (rows, n): a_i at 1 .. rows control periods after the landing
        self._response = response[:rows] if self.enabled else np.zeros((rows, self._n))
        window = rows + BASELINE_SAMPLES
        self._ring = np.zeros((window, 2 * self._n))
        """The curvature estimate of the last ``window`` cycles (a ring; ``_seen`` of them written since a reset):
        the baseline's, then the fit's."""
        self._seen = 0
        self._calm_needed = max(BASELINE_SAMPLES, int(round(load.landing_calm_s / control_period_s)))
        self._calm_runs = np.zeros(window, dtype=np.int64)
        """Per cycle (a ring beside ``_ring``): for how many cycles in a row every segment had been within
        ``landing_calm_deg`` of the goal."""
        self._held_s = 0.0
        self._goal: np.ndarray | None = None
        self._k_d = np.zeros((self._n, 2))
        self._pattern_key: tuple[np.ndarray, np.ndarray] | None = None
        self._pattern = np.zeros((rows, 2 * self._n))
        self.last: dict | None = None
        """The last announcement: time, weight (N), R^2."""
        self.carried_N = 0.0
        """What the announcements since the zero add up to: the tip weight told landed and not yet left."""
        self._left_s: float | None = None
        """When the last announcement took ``carried_N`` below ``landing_min_N`` (``carrying`` holds on after it)."""

    def reset(self) -> None:
        """Forget what was seen (the estimate went invalid, the law stopped); what is carried stays."""
        self._seen = 0

    def forget(self) -> None:
        """A new zero (the law's integral starts from nothing): nothing is carried either."""
        self.reset()
        self.carried_N = 0.0
        self._left_s = None

    def carrying(self, now_s: float) -> bool:
        """Whether a told tip load is carried (``carried_N`` at least ``landing_min_N``), or was until less than
        ``load.carry_hold_s`` ago: while it is, the improved law stiffens the arm (``load.carry_pretension_N``)."""
        if not self.enabled:
            return False
        if self.carried_N >= self.config.landing_min_N:
            return True
        return self._left_s is not None and now_s - self._left_s < self.config.carry_hold_s

    def update(self, now_s: float, q: np.ndarray, goal_q: np.ndarray, gravity: np.ndarray, dt_s: float) -> float:
        if not self.enabled:
            return 0.0
        if self._goal is None or self._goal.shape != goal_q.shape or not np.array_equal(self._goal, goal_q):
            self._goal = np.array(goal_q, dtype=float)
            self._k_d = to_kappa(self._goal)
            self._held_s = 0.0
            self.reset()
        self._held_s += dt_s
        window = len(self._ring)
        newest = self._seen % window
        calm_run = 0 if self._seen == 0 else int(self._calm_runs[(self._seen - 1) % window])
        calm = _record(np.ascontiguousarray(q, dtype=float), self._k_d, self._ring[newest],
                       math.radians(self.config.landing_calm_deg))
        self._calm_runs[newest] = calm_run + 1 if calm else 0
        self._seen += 1
        if self._held_s < self.config.landing_after_s or self._seen < window:
            return 0.0
        weight, fit = _best_fit(self._ring, self._calm_runs, newest, self._pattern_at(self._k_d, gravity),
                                BASELINE_SAMPLES, self.fit_samples, self._calm_needed)
        if not (abs(weight) >= self.config.landing_min_N and fit >= self.config.landing_min_fit):
            return 0.0  # (a NaN in the estimate fails both: nothing is told)
        if weight < 0.0:  # a load cannot leave that did not land: at most what was told landed
            if self.carried_N <= 0.0:
                return 0.0
            weight = max(weight, -self.carried_N)
        carried_before = self.carried_N >= self.config.landing_min_N
        self.carried_N += weight
        if self.carried_N >= self.config.landing_min_N:
            self._left_s = None
        elif carried_before:
            self._left_s = now_s
        # One announcement per change: then the goal counts as new (``landing_after_s`` again, calm again).
        self._held_s = 0.0
        self.reset()
        self.last = {"t_s": now_s, "weight_N": weight, "fit": fit}
        if self.reporter is not None:
            what = "landed on" if weight > 0 else "left"
            self.reporter.event("info", "tip_load_step",
                                f"a tip load of {abs(weight):.2f} N in water {what} the tip (told "
                                f"{self.config.landing_fit_s:.2f} s after, fit R^2 {fit:.2f})", now_s=now_s)
        return weight

    def _pattern_at(self, k_d: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        """``h(t)`` at the goal: ``a_i(t) m_i``, ``m = J_tip(k_d)^T g``; kept while goal and gravity stay."""
        key = self._pattern_key
        if key is None or not np.array_equal(key[0], k_d) or float(np.max(np.abs(key[1] - gravity))) > 1e-3:
            _, jac = self.geometry.tip_position_and_jacobian_kappa(k_d)
            moment = (jac.T @ gravity).reshape(self._n, 2)  # m per N, per segment
            self._pattern = (self._response[:, :, None] * moment[None, :, :]).reshape(len(self._response), -1)
            self._pattern_key = (k_d.copy(), np.array(gravity, dtype=float))
        return self._pattern


@njit(cache=True)
def _record(q: np.ndarray, k_d: np.ndarray, row: np.ndarray, calm_rad: float) -> bool:
    """Write ``q``'s curvature (``to_kappa``, flattened) into ``row``; whether every segment lies within
    ``calm_rad`` of ``k_d`` (compiled: numba, cached next to this file)."""
    calm = True
    for i in range(q.shape[0]):
        kx, ky = q[i, 1] * math.cos(q[i, 0]), q[i, 1] * math.sin(q[i, 0])
        row[2 * i], row[2 * i + 1] = kx, ky
        dx, dy = kx - k_d[i, 0], ky - k_d[i, 1]
        calm = calm and math.sqrt(dx * dx + dy * dy) <= calm_rad
    return calm


@njit(cache=True)
def _best_fit(ring: np.ndarray, calm_runs: np.ndarray, newest: int, pattern: np.ndarray, baseline: int,
              fit_samples: int, calm_needed: int) -> tuple[float, float]:
    """The weight and R^2 of the best of the hypotheses "the weight changed ``lag`` cycles ago", ``lag`` from
    ``fit_samples - LATE_SAMPLES`` to ``len(pattern)``: the ``lag`` samples since against ``pattern``'s first
    ``lag`` rows, each taken against the mean of the ``baseline`` samples before, where the arm had been calm
    ``calm_needed`` cycles by the last of those (``calm_runs``). Where the best says the change came less than
    ``fit_samples`` ago, (0, 0): not yet (a fit of a change that has only begun reads it short). ``ring`` holds
    the samples, newest at ``newest`` (compiled: numba, cached next to this file). (0, 0) where none is armed."""
    window, m = ring.shape
    best_w, best_fit, best_lag = 0.0, 0.0, 0
    before = np.empty(m)
    for lag in range(max(1, fit_samples - LATE_SAMPLES), pattern.shape[0] + 1):
        last_before = (newest - lag) % window
        if calm_runs[last_before] < calm_needed:
            continue
        before[:] = 0.0
        for j in range(baseline):
            row = (last_before - j) % window
            for c in range(m):
                before[c] += ring[row, c] / baseline
        eh = hh = ee = 0.0
        for j in range(lag):
            row = (last_before + 1 + j) % window
            for c in range(m):
                e, h = ring[row, c] - before[c], pattern[j, c]
                eh += e * h
                hh += h * h
                ee += e * e
        if hh <= 1e-18 or ee <= 0.0:
            continue
        weight = eh / hh
        fit = 1.0 - (ee - eh * weight) / ee
        if fit > best_fit:
            best_w, best_fit, best_lag = weight, fit, lag
    if best_lag < fit_samples:
        return 0.0, 0.0
    return best_w, best_fit


def landing_response(load: LoadConfig, n_segments: int) -> np.ndarray | None:
    """``load.landing_response`` as an array (rows, n), the paper arm's for three segments when it is empty,
    None (nothing to tell a landing by) for another arm without one. ValueError names a malformed one."""
    if not load.landing_response:
        return np.array(LANDING_RESPONSE_PAPER_ARM) if n_segments == len(LANDING_RESPONSE_PAPER_ARM[0]) else None
    error = landing_response_error(load.landing_response, n_segments)
    if error is not None:
        raise ValueError(f"load.landing_response: {error}")
    return np.array(load.landing_response, dtype=float)


def response_from_samples(geometry: ArmGeometry, k_d: np.ndarray, gravity: np.ndarray,
                          curvature_per_N: np.ndarray) -> np.ndarray:
    """``a_i(t)`` (T, n) from a measured answer to a tip weight, ``curvature_per_N`` (T, 2n): the arm's curvature
    after the landing less before, per N of the weight in water, at the goal ``k_d`` under ``gravity``: each
    segment's motion along its moment ``m_i``, ``a_i = <h_i, m_i> / |m_i|^2``."""
    n = geometry.n_segments
    _, jac = geometry.tip_position_and_jacobian_kappa(np.asarray(k_d, dtype=float).reshape(n, 2))
    moment = (jac.T @ np.asarray(gravity, dtype=float)).reshape(n, 2)
    h = np.asarray(curvature_per_N, dtype=float).reshape(len(curvature_per_N), n, 2)
    return np.einsum("tij,ij->ti", h, moment) / np.maximum(np.sum(moment * moment, axis=1), 1e-18)


__all__ = ["BASELINE_SAMPLES", "LANDING_RESPONSE_PAPER_ARM", "LATE_SAMPLES", "LandingDetector", "landing_response",
           "response_from_samples"]
