"""Tendon friction against the beads: a capstan band between the tension at the drive and in the arm.

A tendon sliding through eyelets over a total wrap angle ``beta`` (the turning of its path, plus each
eyelet's misalignment) loses tension as ``T_out = T_in exp(-mu beta)`` in the direction it slides (the
capstan equation, Euler-Eytelwein; for a tendon in a sheath, Kaneko et al., "Basic considerations on
transmission characteristics for tendon drive robots", ICAR 1991, and Wang, Sun & Phee, "Modeling
tendon-sheath mechanism with flexible configurations for robot control", Robotica 31 (2013)). Which side
carries more depends on which way the line slides through the eyelets, and that is set by the drive and
by the arm alike:

- the line slides towards the drive (the drive reels in, or the arm bends to shorten the path):
  ``T_arm = T_drive exp(-mu beta)``;
- the line slides into the arm (the drive pays out, or the arm is bent to lengthen the path):
  ``T_arm = T_drive exp(+mu beta)``;
- in between the line sticks in the eyelets.

Lumped, the tendon is two springs in series with the friction point between them (a Maxwell-slip, or
elasto-plastic, element): the drive train ``k_drive`` (Bowden sheath, pulleys, line up to the arm) from the
drive length ``l_d`` to the friction node ``u``, and the line inside the arm ``k_arm`` from ``u`` to the
path length ``l_p``: ``T_drive = k_drive max(0, u - l_d)``, ``T_arm = k_arm max(0, l_p - u)``. The node holds
still while ``T_arm / T_drive`` stays in ``[e^-mu beta, e^+mu beta]`` and otherwise slides to the bound
(``slide``, the return map of a play operator). So the band opposes the sliding whichever end moves it,
and it only dissipates: a stuck tendon is stiffer (``k_arm``), a sliding one has the series stiffness.
``T_drive`` (what the load cell reads) falls to ``T_arm e^-mu beta`` when the drive pays out a little, not
to 0: it goes slack only once the drive has paid out past the whole stretch.

Example: a tendon stuck with both springs 12000 N/m, ``u - l_d = l_p - u = 1 mm`` (12 N each side): paying
out 0.5 mm at the drive leaves ``T_arm`` 12 N and ``T_drive`` 6 N if the band allows it (``mu beta`` above
0.69), else the node slides until ``T_arm = T_drive e^{mu beta}``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["CapstanBand"]


class CapstanBand:
    """The friction of ``n`` tendons with friction coefficient ``mu`` (-) and series springs ``k_arm``,
    ``k_drive`` (n,), N/m, either side of the friction node."""

    def __init__(self, friction_coefficient: float, k_arm_N_per_m, k_drive_N_per_m):
        self.mu = float(friction_coefficient)
        self.k_arm = np.asarray(k_arm_N_per_m, dtype=float)
        self.k_drive = np.asarray(k_drive_N_per_m, dtype=float)

    def grip(self, wrap_rad: np.ndarray) -> np.ndarray:
        """``exp(mu beta)`` (n,) of the wraps ``wrap_rad`` (n,), rad: the band's half-width as a factor."""
        return np.exp(self.mu * np.asarray(wrap_rad, dtype=float))

    def balanced_node(self, path_m: np.ndarray, drive_m: np.ndarray) -> np.ndarray:
        """The node where both sides carry the same tension (n,), m: a tendon at rest without friction."""
        ka, kd = self.k_arm, self.k_drive
        return (ka * path_m + kd * drive_m) / (ka + kd)

    def slide(self, node_m: np.ndarray, path_m: np.ndarray, drive_m: np.ndarray, grip: np.ndarray) -> np.ndarray:
        """The node (n,), m, after the path lengths became ``path_m`` and the drive lengths ``drive_m`` with the
        node at ``node_m`` before: unchanged where the tendon sticks, else where ``T_arm / T_drive`` is at
        the band's bound. A slack tendon (``path_m <= drive_m``) has both tensions 0 wherever its node is."""
        return self.slide_tensions(node_m, path_m, drive_m, grip)[0]

    def slide_tensions(self, node_m: np.ndarray, path_m: np.ndarray, drive_m: np.ndarray,
                       grip: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``slide``, and the tensions of the node it leaves: ``(node, T_arm, T_drive)`` (n,), m and N, in one
        pass (what each simulation step needs)."""
        n = self.k_arm.size
        node, arm, drive = np.empty(n), np.empty(n), np.empty(n)
        _slide(_floats(node_m), _floats(path_m), _floats(drive_m), _floats(grip), self.k_arm, self.k_drive,
               node, arm, drive)
        return node, arm, drive

    def tensions(self, node_m: np.ndarray, path_m: np.ndarray, drive_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T_arm, T_drive)`` (n,), N, of the node ``node_m`` (pull only)."""
        return (self.k_arm * np.maximum(path_m - node_m, 0.0), self.k_drive * np.maximum(node_m - drive_m, 0.0))


def _floats(values) -> np.ndarray:
    return np.asarray(values, dtype=float)


@njit(cache=True)
def _slide(node_m, path_m, drive_m, grip, k_arm, k_drive, node, t_arm_out, t_drive_out):  # pragma: no cover
    """The play operator's return map per tendon (``CapstanBand.slide``) into ``node``, and the tensions
    ``CapstanBand.tensions`` gives at that node into ``t_arm_out``, ``t_drive_out``."""
    for i in range(node.size):
        ka, kd, c = k_arm[i], k_drive[i], grip[i]
        u = node_m[i]
        t_arm = ka * max(path_m[i] - u, 0.0)
        t_drive = kd * max(u - drive_m[i], 0.0)
        if t_arm > c * t_drive or t_drive > c * t_arm:
            if not t_arm > c * t_drive:  # the drive pulls the line out: T_arm = T_drive / grip
                c = 1.0 / c
            # else the arm pulls the line in: T_arm = grip T_drive. The node where T_arm = c T_drive:
            # k_a (l_p - u) = c k_d (u - l_d).
            u = (ka * path_m[i] + c * kd * drive_m[i]) / (ka + c * kd)
        node[i] = u
        t_arm_out[i] = ka * max(path_m[i] - u, 0.0)
        t_drive_out[i] = kd * max(u - drive_m[i], 0.0)
