"""The tendons' friction on the beads, as the load cells see it: each cell's tension taken back to the arm's side.

A tendon sliding through the beads' eyelets over a total wrap ``beta`` carries, on the side it slides from, the
tension on the other side times ``exp(mu beta)`` (the capstan equation, Euler-Eytelwein). A load cell sits at the
servo, so while the spool reels in it reads more than the line inside the arm, and while it pays out, less:

    T_arm = T_cell exp(-mu beta_j s_j),    s_j in [-1, 1]

``s_j`` is the friction's direction: +1 once the spool has reeled in, -1 once it has paid out. In between (a
spool that turned round) the friction passes through zero as the line's stretch on the two sides evens out: ``s``
moves by the spool's own travel over ``2 mu beta_j T_j / k_t``, the stretch difference between the two bounds
(``k_t`` the nominal tendon stiffness; at least ``MIN_SLIP_M``). ``beta_j`` is the bend of every segment the tendon
runs through (``|k_i|``, the curvature coordinates are each segment's bend angle) plus ``load.capstan_wrap_rad``
per segment passed, the eyelets' own misalignment.

Assumptions, and where they fail: the friction is Coulomb with one coefficient ``load.capstan_friction`` along the
whole path; only the spool's travel slides the line (the arm's own bending, which lengthens or shortens the path
too, is left out); the line sticks nowhere but turns round over one stretch length. Measured in
docs/EXPERIMENTS.md (*The twin as built*, a capstan model of the load cells; *The arm's motion in the load
observer*), it takes out about 70 % of what the friction adds to the load observer's payload estimate while the
law reels in. On by default (``capstan_friction = 0.1``); an arm whose cells read the tension inside it (the PCC
twin) has no such friction, and there the model reads a little that is not there.

Example: a tendon of segment 1 at 20 N, the segment bent 40 deg, ``capstan_friction = 0.1`` and 0.16 rad of wrap
per segment: ``beta = 0.698 + 0.16 = 0.858`` rad; once its spool has reeled in a millimetre, ``s = 1`` and the arm
side carries ``20 exp(-0.0858) = 18.36`` N.
"""

from __future__ import annotations

import numpy as np

from pcc.geometry import to_kappa

MIN_SLIP_M = 1e-4
"""The least spool travel that takes a tendon's friction from a bound to zero (m)."""
MAX_TRAVEL_M = 0.005
"""A spool's travel in one cycle beyond this is its length origin moving (a zero), not motion: not counted."""


class CapstanCompensation:
    """See the module docstring. ``arm_side(q, tensions_N, l_present_m)`` once per control cycle."""

    def __init__(self, n_segments: int, tendons_per_segment: int, friction: float, wrap_per_segment_rad: float,
                 tendon_stiffness_N_per_m: float) -> None:
        if not (np.isfinite(friction) and friction >= 0.0):
            raise ValueError(f"capstan friction must be >= 0, got {friction!r}")
        self.friction = float(friction)
        self._segment = np.repeat(np.arange(n_segments), tendons_per_segment)
        self._passed = (self._segment + 1) * float(wrap_per_segment_rad)
        self._stiffness = float(tendon_stiffness_N_per_m)
        self.direction = np.zeros(n_segments * tendons_per_segment)
        """``s_j``: +1 after reeling in, -1 after paying out."""
        self._last_m: np.ndarray | None = None

    @property
    def enabled(self) -> bool:
        return self.friction > 0.0

    def wrap_rad(self, q: np.ndarray) -> np.ndarray:
        """Each tendon's wrap ``beta_j`` (rad) at configuration ``q`` (n, 2)."""
        bend = np.linalg.norm(to_kappa(q), axis=1)
        return np.cumsum(bend)[self._segment] + self._passed

    def band_N(self, q: np.ndarray, tensions_N: np.ndarray, wrap_rad: np.ndarray | None = None) -> np.ndarray | None:
        """How far each tendon's tension inside the arm can lie from what ``arm_side`` makes of it, whichever way
        its friction acts (n*n_t,), N: ``T sinh(mu beta_j)``, half the range ``T exp(+-mu beta_j)`` of the
        capstan bounds. None when off or not finite. The load observer weighs its payload fit by it. Example: the
        docstring's tendon (20 N, beta 0.858 rad, mu 0.1): 1.72 N. ``wrap_rad``: ``wrap_rad(q)`` if known."""
        tensions = np.asarray(tensions_N, dtype=float)
        if not self.enabled or not np.all(np.isfinite(tensions)):
            return None
        beta = self.wrap_rad(q) if wrap_rad is None else wrap_rad
        return np.maximum(tensions, 0.0) * np.sinh(self.friction * beta)

    def arm_side(self, q: np.ndarray, tensions_N: np.ndarray, l_present_m: np.ndarray,
                 wrap_rad: np.ndarray | None = None) -> np.ndarray:
        """The tensions inside the arm (n*n_t,) from the load cells' ``tensions_N`` and the spools' present tendon
        length changes ``l_present_m`` (m, + pays out). The cells' own values when off or not finite.
        ``wrap_rad``: ``wrap_rad(q)`` if the caller has it."""
        tensions = np.asarray(tensions_N, dtype=float)
        present = np.asarray(l_present_m, dtype=float)
        if not self.enabled or not (np.all(np.isfinite(tensions)) and np.all(np.isfinite(present))):
            return tensions
        beta = self.wrap_rad(q) if wrap_rad is None else wrap_rad
        if self._last_m is not None and self._last_m.shape == present.shape:
            reeled = self._last_m - present
            reeled[np.abs(reeled) > MAX_TRAVEL_M] = 0.0
            # From one bound to the other the stretch on the two sides changes by 2 mu beta T / k_t: s moves by 2.
            half = np.maximum(self.friction * beta * np.maximum(tensions, 0.0) / self._stiffness, MIN_SLIP_M)
            np.clip(self.direction + reeled / half, -1.0, 1.0, out=self.direction)
        self._last_m = present.copy()
        return tensions * np.exp(-self.friction * beta * self.direction)


__all__ = ["CapstanCompensation", "MAX_TRAVEL_M", "MIN_SLIP_M"]
