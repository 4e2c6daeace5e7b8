"""Morison loads on the links of a chain: quadratic drag across and along each link, from its velocity.

Per link of length ``l`` and width ``D`` moving at ``v`` (its centre, world frame), split along its axis
``e`` into ``v_a = (v . e) e`` and ``v_n = v - v_a`` (Morison et al. 1950; DNV-RP-C205 Section 6):

    F = -1/2 rho C_n D l |v_n| v_n  -  1/2 rho C_a pi D l |v_a| v_a

applied at the link's centre. The water's inertia (added mass) is not here: ``sim.beads.arm_model`` puts it
in the links' mass, where MuJoCo integrates it implicitly with the rest of the inertia. Left out: the drag
moment of a link spinning about its centre (its ends move faster than its centre), which for a 21 mm link
is ``l^2 / 12`` of the translational term's lever and below 1 % of the drag of the arm's bending modes.

Example: a 20 mm link of a 62 mm bead moving across at 0.1 m/s in water with C_n = 1.2 feels
``0.5 * 1000 * 1.2 * 0.062 * 0.02 * 0.01`` = 7.4 mN against its motion.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["MorisonDrag"]


class MorisonDrag:
    """Drag of links ``(n,)`` of lengths ``length_m``: ``forces(velocity, axis)`` -> (n, 3) N."""

    def __init__(self, length_m: np.ndarray, width_m: float, water_density_kg_m3: float,
                 transverse_coefficient: float, axial_coefficient: float):
        length = np.asarray(length_m, dtype=float)
        self.transverse = 0.5 * water_density_kg_m3 * transverse_coefficient * width_m * length  # N s^2/m^2
        self.axial = 0.5 * water_density_kg_m3 * axial_coefficient * math.pi * width_m * length
        self._zero = np.zeros((length.size, 3))

    def forces(self, velocity: np.ndarray, axis: np.ndarray, out: np.ndarray | None = None,
               plus: np.ndarray | None = None) -> np.ndarray:
        """Drag forces (n, 3) for link-centre velocities (n, 3) m/s and unit link axes (n, 3), into ``out`` if
        given, plus ``plus`` (n, 3) if given (the links' other forces, e.g. their wet weight).

        With ``a = v . e`` and ``|v_n| = sqrt(|v|^2 - a^2)``: ``F = -c_n |v_n| v + (c_n |v_n| - c_a |a|) a e``,
        the two terms above in one."""
        out = np.empty((self.transverse.size, 3)) if out is None else out
        _morison(velocity, axis, self.transverse, self.axial, self._zero if plus is None else plus, out)
        return out


@njit(cache=True)
def _morison(velocity, axis, transverse, axial, plus, out):  # pragma: no cover - compiled
    for i in range(out.shape[0]):
        v0, v1, v2 = velocity[i, 0], velocity[i, 1], velocity[i, 2]
        e0, e1, e2 = axis[i, 0], axis[i, 1], axis[i, 2]
        along = v0 * e0 + v1 * e1 + v2 * e2
        across = transverse[i] * math.sqrt(max(v0 * v0 + v1 * v1 + v2 * v2 - along * along, 0.0))
        a = (across - axial[i] * abs(along)) * along
        out[i, 0] = plus[i, 0] + a * e0 - across * v0
        out[i, 1] = plus[i, 1] + a * e1 - across * v1
        out[i, 2] = plus[i, 2] + a * e2 - across * v2
