"""Tension supervision: the limits component between the control law and the servos.

It takes the command a control law proposes and the tensions the load cells measure, and returns
the command that may be sent (ros2_control keeps limits in their own component; so does this):

1. slack take-up (the paper's rule, sign corrected, docs/DESIGN.md section 4): a tendon below ``tau_min``
   is *shortened* by ``alpha (tau_min - tau)``;
2. ``tau_max`` is never exceeded: a tendon at or above ``tau_warn`` may not be shortened further, one
   above ``tau_max`` is paid out in proportion to the excess;
3. the per-cycle step and the travel from the zeroed length are bounded;
4. a tendon that reads below ``tau_broken`` although the nominal model says it is stretched by more than
   ``broken_after_m`` (its path at the estimated configuration is that much longer than the length its
   spool has paid out) is reported slack or broken: it should pull, and it does not.

Alarms are edge-triggered: each condition reports once when it starts and once when it clears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from topside.config import LimitsConfig
from topside.small_arrays import clip_float, maximum


@dataclass
class SupervisionResult:
    l_cmd: np.ndarray
    saturated: np.ndarray
    """Per tendon: the command was changed by a limit this cycle."""
    events: list[tuple[str, str, str]] = field(default_factory=list)
    """``(level, code, text)`` for edges of warn / alarm / slack / broken conditions."""


class TensionSupervisor:
    """Applies the tension and travel limits of one arm's tendons (see the module docstring)."""

    def __init__(self, limits: LimitsConfig, n_tendons: int, alpha_m_per_N: float,
                 *, pay_out_gain_m_per_N: float | None = None) -> None:
        self.limits = limits
        self.n = n_tendons
        self.alpha = alpha_m_per_N
        self.pay_out_gain = pay_out_gain_m_per_N if pay_out_gain_m_per_N is not None else 2 * alpha_m_per_N
        self._warn = np.zeros(n_tendons, bool)
        self._alarm = np.zeros(n_tendons, bool)
        self._slack = np.zeros(n_tendons, bool)
        self.broken = np.zeros(n_tendons, bool)
        self._stretch_m = np.zeros(n_tendons)
        """The nominal model's stretch of each tendon at the last check."""
        self._rearmed_at_m = np.zeros(n_tendons)
        """Per tendon, the stretch it was re-armed at (0: watched from the zero)."""
        self._dead_at_m = np.full(n_tendons, np.nan)
        """Per tendon reading below ``tau_broken``: its length command when it began to (NaN otherwise)."""

    def reset(self) -> None:
        """Forget every tendon condition (a new zero)."""
        self.broken[:] = False
        self._warn[:] = self._alarm[:] = self._slack[:] = False
        self._rearmed_at_m[:] = 0.0
        self._dead_at_m[:] = np.nan

    def paid_back(self, l_cmd: np.ndarray) -> np.ndarray:
        """``l_cmd`` with each tendon reported broken back at the length it had when it began to read nothing,
        if that is longer: what the law reeled in on a tendon that pulled nothing back. It moves no part of
        the arm (the tendon carries nothing), and a tendon re-seated at its old length does not start
        stretched by it (on the bead twin: 14 mm, 116 N at the re-seat)."""
        out = np.array(l_cmd, dtype=float)
        back = self.broken & np.isfinite(self._dead_at_m)
        out[back] = np.maximum(out[back], self._dead_at_m[back])
        return out

    def rearm(self) -> None:
        """Watch the tendons reported broken afresh (the operator has mended them): each is broken again only
        once the slack take-up has reeled it in ``broken_after_m`` past where it is now and it still reads
        nothing. A mended tendon may read nothing at first (tied snug by hand), while the nominal model, which
        saw the arm sag while it was cut, has it stretched by more than ``broken_after_m`` already; watched
        from the zero, it would be reported broken again at once and never taken up."""
        self._rearmed_at_m[self.broken] = np.maximum(self._stretch_m[self.broken], 0.0)
        self.broken[:] = False

    def apply(self, l_prev: np.ndarray, l_proposed: np.ndarray, tensions_N: np.ndarray,
              expected_stretch_m: np.ndarray | None = None) -> SupervisionResult:
        """Limit ``l_proposed``; ``expected_stretch_m`` (per tendon: the nominal model's path at the estimated
        configuration less the length the spool has paid out, where it is now) enables the broken-tendon
        check."""
        lim = self.limits
        tau = np.ascontiguousarray(tensions_N, dtype=float)
        l_prev = np.ascontiguousarray(l_prev, dtype=float)
        l_cmd, saturated = _limited(l_prev, np.ascontiguousarray(l_proposed, dtype=float), tau, self.alpha,
                                    self.pay_out_gain, lim.tau_min_N, lim.tau_warn_N, lim.tau_max_N, lim.step_max_m,
                                    lim.travel_max_m)
        events: list[tuple[str, str, str]] = []
        # Reported conditions clear only past a hysteresis band, so a tension hovering at a level does not
        # chatter events (the limits above act without hysteresis). Broken, or slack beyond recovery: no
        # tension although the nominal model says it is stretched.
        watch = expected_stretch_m is not None
        stretch = np.ascontiguousarray(expected_stretch_m if watch else self._stretch_m, dtype=float)
        warn, over, slack, broken, changed = _conditions(
            tau, l_prev, stretch, watch, self._warn, self._alarm, self._slack, self.broken, self._stretch_m,
            self._rearmed_at_m, self._dead_at_m, lim.tau_min_N, lim.tau_warn_N, lim.tau_max_N, lim.hysteresis_N,
            lim.tau_broken_N, lim.broken_after_m)
        if not changed:
            return SupervisionResult(l_cmd, saturated, events)
        self._edges(events, warn, self._warn, "warning", "tension_warning",
                    lambda i: f"tendon {i} tension {tau[i]:.1f} N above the warning level {lim.tau_warn_N:g} N",
                    lambda i: f"tendon {i} tension back below {lim.tau_warn_N:g} N")
        self._edges(events, over, self._alarm, "error", "tension_alarm",
                    lambda i: f"tendon {i} tension {tau[i]:.1f} N above tau_max {lim.tau_max_N:g} N: paying out",
                    lambda i: f"tendon {i} tension back below tau_max")
        self._edges(events, slack, self._slack, "info", "tendon_slack",
                    lambda i: f"tendon {i} tension {tau[i]:.2f} N below tau_min {lim.tau_min_N:g} N: reeling in",
                    lambda i: f"tendon {i} tension back above tau_min")
        self._edges(events, broken, self.broken, "error", "tendon_broken",
                    lambda i: f"tendon {i} reads {tau[i]:.2f} N although the model has it stretched "
                              f"{stretch[i] * 1e3:.0f} mm: slack or broken",
                    lambda i: f"tendon {i} carries tension again")
        return SupervisionResult(l_cmd, saturated, events)

    @staticmethod
    def _edges(events, now, state, level, code, on_text, off_text) -> None:
        changed = now != state
        if not changed.any():
            return
        for i in np.flatnonzero(changed & now):
            events.append((level, code, on_text(int(i))))
        for i in np.flatnonzero(changed & state):
            events.append(("info", code + "_cleared", off_text(int(i))))
        state[:] = now


@njit(cache=True)
def _limited(l_prev: np.ndarray, l_proposed: np.ndarray, tau: np.ndarray, alpha: float, pay_out_gain: float,
             tau_min: float, tau_warn: float, tau_max: float, step_max: float,
             travel_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Rules 1-3 of the module docstring per tendon: the command sent, and whether a limit changed it (not
    counting the slack take-up). Compiled (numba, cached next to this file); numpy's bits (NaN passes through
    ``np.maximum`` and the clips, as it did through them, and is never taken for unchanged)."""
    n = l_prev.shape[0]
    l_cmd = np.empty(n)
    saturated = np.zeros(n, dtype=np.bool_)
    for j in range(n):
        original = l_proposed[j] - l_prev[j]
        delta = original
        slack = tau[j] < tau_min
        if slack:
            delta -= alpha * (tau_min - tau[j])
        if tau[j] >= tau_warn:  # may not be shortened further
            delta = maximum(delta, 0.0)
        if tau[j] > tau_max:  # paid out in proportion to the excess
            delta = maximum(delta, pay_out_gain * (tau[j] - tau_max))
        delta = clip_float(delta, -step_max, step_max)
        l_cmd[j] = clip_float(l_prev[j] + delta, -travel_max, travel_max)
        step = l_cmd[j] - l_prev[j]
        # np.isclose(step, original, rtol=0, atol=1e-12): |a - b| <= atol for finite values, equality otherwise
        if math.isfinite(step) and math.isfinite(original):
            unchanged = abs(step - original) <= 1e-12
        else:
            unchanged = step == original
        saturated[j] = not unchanged and not slack
    return l_cmd, saturated


@njit(cache=True)
def _conditions(tau: np.ndarray, l_prev: np.ndarray, stretch: np.ndarray, watch: bool, warn_state: np.ndarray,
                alarm_state: np.ndarray, slack_state: np.ndarray, broken_state: np.ndarray, stretch_state: np.ndarray,
                rearmed_at: np.ndarray, dead_at: np.ndarray, tau_min: float, tau_warn: float, tau_max: float,
                hysteresis: float, tau_broken: float, broken_after: float):
    """The reported conditions per tendon, each with its hysteresis: warning (not while the alarm is), alarm,
    slack, and (``watch``: the nominal model's ``stretch`` given) broken, which updates the broken-tendon watch
    in place (``stretch_state``, ``rearmed_at``, ``dead_at``: see ``TensionSupervisor``); and whether any
    differs from its state, so that the events are looked for only then. Compiled (numba)."""
    n = tau.shape[0]
    warn = np.empty(n, dtype=np.bool_)
    over = np.empty(n, dtype=np.bool_)
    slack = np.empty(n, dtype=np.bool_)
    broken = broken_state.copy()
    changed = False
    for j in range(n):
        t = tau[j]
        over[j] = t > tau_max or (alarm_state[j] and t > tau_max - hysteresis)
        warn[j] = (t >= tau_warn or (warn_state[j] and t >= tau_warn - hysteresis)) and not over[j]
        slack[j] = t < tau_min or (slack_state[j] and t < tau_min + hysteresis)
        if watch:
            stretch_state[j] = stretch[j]
            if t >= tau_min:  # pulling again: watched from the zero
                rearmed_at[j] = 0.0
            dead = t < tau_broken
            if not dead:
                dead_at[j] = math.nan
            elif math.isnan(dead_at[j]):
                dead_at[j] = l_prev[j]
            broken[j] = dead and stretch[j] - rearmed_at[j] > broken_after
        changed = (changed or warn[j] != warn_state[j] or over[j] != alarm_state[j] or slack[j] != slack_state[j]
                   or broken[j] != broken_state[j])
    return warn, over, slack, broken, changed
