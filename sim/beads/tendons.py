"""Tendons through one site per link, computed here: the geometry of MuJoCo's spatial tendons through the
same sites (the path is the chain of straight chords between consecutive sites; MuJoCo XML reference,
tendon/spatial), without MuJoCo computing a Jacobian for every site of every tendon at every step, which
was most of the step's cost.

``ChordTendons`` works in joint space. A chord runs from a site ``b`` on a link (or the base) to a site ``a``
on its child, whose frame sits ``h`` up the parent's axis and is turned by the child's hinges,
``R = Rx(alpha) Ry(beta)`` (MuJoCo composes a body's joints in order, x before y; a link with one hinge has
the other angle 0). In the parent's frame the chord is ``d = h e_z + R a - b``: its length ``|d|`` and its
derivatives in ``alpha`` and ``beta`` depend on those two angles alone. A tendon's length is the sum of its
chords, ``l_t = sum |d|``, and a tension ``T_t`` puts ``-T_t dl_t/dq`` on the hinges (virtual work): the
generalised force MuJoCo's own tendon puts there through ``ten_J^T``. No world-frame site position, cross
product or per-site Jacobian is needed, and every array is one flat entry per chord. The loops over the chords
run compiled (numba), a few microseconds per step.

``SiteTendons`` works from the world-frame site positions MuJoCo's kinematics gives: the turning of each
path between consecutive chords (the wrap, for the capstan friction ``sim.beads.capstan``) and the
Jacobian ``dl_t/dq_j = -a_j . sum_{k distal of j} (p_k - o_j) x (u_k - u_{k-1})`` (hinge ``j``, axis ``a_j``
through ``o_j``, unit chords ``u``) for the statics. ``tests/test_beads_tendons.py`` checks both classes
against MuJoCo's spatial tendon through the same sites.

Example: a chord from ``b = (0.025, 0, 0.01)`` on a straight 20 mm link to the same point ``a`` of its child
has ``d = (0, 0, 0.02)``, length 0.02 m and ``d|d|/dbeta = -0.025`` m/rad: bending towards the tendon by
``beta`` shortens it by ``r beta``.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numba import njit

from sim.beads.mjcf import TendonPath

__all__ = ["ChordTendons", "SiteTendons"]


class ChordTendons:
    """Tendons ``paths`` (their sites, as ``sim.beads.mjcf`` places them) on the model's hinge chain, in joint
    space. ``update(qpos)`` sets ``length_m`` (n,) and the chords' derivatives; ``generalised_force(T)``
    gives the hinges' load (nv,) of tensions ``T`` (n,), N.

    Link ``k`` is body ``link{k}``; its hinges are x, y or x then y (``sim.beads.chain``'s layouts without
    torsion); raises ``ValueError`` otherwise or if a chord skips a link.
    """

    def __init__(self, model: mujoco.MjModel, paths: tuple[TendonPath, ...], link_lengths_m):
        lengths = np.asarray(link_lengths_m, dtype=float)
        slot = model.nq  # index of a constant zero angle, after the joint angles
        hinge_of_link: dict[int, tuple[int, int]] = {}
        for k in range(lengths.size):
            body = model.body(f"link{k}").id
            adr, num = int(model.body_jntadr[body]), int(model.body_jntnum[body])
            axes = [tuple(np.round(model.jnt_axis[j]).astype(int)) for j in range(adr, adr + num)]
            qadr = [int(model.jnt_qposadr[j]) for j in range(adr, adr + num)]
            if axes == [(1, 0, 0)]:
                hinge_of_link[k] = (qadr[0], slot)
            elif axes == [(0, 1, 0)]:
                hinge_of_link[k] = (slot, qadr[0])
            elif axes == [(1, 0, 0), (0, 1, 0)]:
                hinge_of_link[k] = (qadr[0], qadr[1])
            else:
                raise ValueError(f"link{k}: hinges {axes} are not x, y or x then y")
        child_site, parent_site, height, angle, tendon = [], [], [], [], []
        for t, path in enumerate(paths):
            for (parent, b), (child, a) in zip(path.sites[:-1], path.sites[1:], strict=True):
                if child != parent + 1:
                    raise ValueError(f"tendon {t}: a chord from link {parent} to link {child} skips a link")
                parent_site.append(b)
                child_site.append(a)
                height.append(0.0 if parent < 0 else lengths[parent])
                angle.append(hinge_of_link[child])
                tendon.append(t)
        self.n = len(paths)
        self._a = np.array(child_site, dtype=float).T.copy()  # (3, N) child site, child frame
        self._b = np.array(parent_site, dtype=float).T.copy()  # (3, N) parent site, parent frame
        self._height = np.array(height, dtype=float)
        self._alpha, self._beta = np.array(angle, dtype=np.int64).T.copy()  # slot nq: a constant zero angle
        self._angle_flat = np.concatenate([self._alpha, self._beta])
        self._tendon = np.array(tendon, dtype=np.int64)
        self._tendon2 = np.concatenate([self._tendon, self._tendon])
        self._nq = model.nq
        self._angles = np.zeros(model.nq + 1)
        self._force = np.zeros(model.nq + 1)
        self.length_m = np.zeros(self.n)
        self._dl = np.empty((2, len(tendon)))  # d|d|/d(alpha, beta) per chord

    def update(self, qpos: np.ndarray) -> None:
        """Chord lengths, tendon lengths and the chords' derivatives at the joint angles ``qpos`` (nq,), rad."""
        angles = self._angles
        angles[:-1] = qpos
        _chords(angles, self._a, self._b, self._height, self._alpha, self._beta, self._tendon, self.length_m,
                self._dl)

    def generalised_force(self, tension_N: np.ndarray) -> np.ndarray:
        """``-sum_t T_t dl_t/dq`` (nq,) at the last ``update``, N m."""
        out = self._force
        _chord_force(self._dl, np.asarray(tension_N, dtype=float), self._alpha, self._beta, self._tendon, out)
        return out[:-1].copy()

    def jacobian(self) -> np.ndarray:
        """``dl/dq`` (n, nq) at the last ``update``."""
        out = np.zeros((self.n, self._nq + 1))
        np.add.at(out, (self._tendon2, self._angle_flat), self._dl.ravel())
        return out[:, :-1]


class SiteTendons:
    """Tendons ``(n,)`` through the MuJoCo sites ``site_ids[t]`` (each a list from the base outwards).

    ``update(site_xpos)`` takes fresh kinematics; then ``length_m``, ``wrap_rad()`` and ``jacobian(model,
    data)`` describe that pose. The sites of all tendons are one flat list, tendon after tendon; the chord
    from one tendon's last site to the next one's first is computed and given no weight.
    """

    def __init__(self, model: mujoco.MjModel, site_ids: list[list[int]]):
        self.n = len(site_ids)
        counts = np.array([len(ids) for ids in site_ids])
        self.site_count = counts
        flat = np.concatenate([np.asarray(ids, dtype=int) for ids in site_ids])
        self._ids = flat
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        tendon = np.repeat(np.arange(self.n), counts)
        # chord k joins flat sites k and k+1; it belongs to a tendon unless k+1 starts the next one
        self._tendon_of_chord = np.full(flat.size - 1, -1, dtype=np.int64)  # -1: between two tendons
        self._turns = np.zeros(flat.size - 2, dtype=np.bool_)  # turn k between chords k and k+1, at site k+1
        for t in range(self.n):
            chords = np.arange(first[t], first[t] + counts[t] - 1)
            self._tendon_of_chord[chords] = t
            self._turns[chords[:-1]] = True
        self._site_tendon = tendon
        self._site_body = model.site_bodyid[flat]
        self._first, self._last = first, first + counts - 1
        self.pos = np.zeros((flat.size, 3))
        self.length_m = np.zeros(self.n)
        self._unit = np.zeros((flat.size - 1, 3))
        self._wrap = np.zeros(self.n)

    def update(self, site_xpos: np.ndarray) -> None:
        """Chords, lengths, unit chords and wraps from the site positions ``(nsite, 3)`` of fresh kinematics."""
        _site_paths(site_xpos, self._ids, self._tendon_of_chord, self._turns, self.pos, self.length_m,
                    self._unit, self._wrap)

    def wrap_rad(self) -> np.ndarray:
        """Turning of each tendon's path at its intermediate sites (n,), rad, at the last ``update``: between
        unit chords ``u``, ``v`` the angle ``2 arcsin(|v - u| / 2)``."""
        return self._wrap.copy()

    def jacobian(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """``dl/dq`` (n, nv) of the pose in ``data`` (``mj_kinematics`` and ``update`` done); hinge-only
        chains whose body ids grow outwards."""
        unit = self._unit * (self._tendon_of_chord >= 0)[:, None]  # the chords between tendons: 0
        ext = np.zeros((unit.shape[0] + 2, 3))
        ext[1:-1] = unit
        g = ext[1:] - ext[:-1]  # force on each site per unit tension
        pos = self.pos
        moment = np.cross(pos, g)
        per_body = np.zeros((self.n, model.nbody, 6))
        np.add.at(per_body, (self._site_tendon, self._site_body), np.concatenate([g, moment], axis=1))
        distal = np.cumsum(per_body[:, ::-1], axis=1)[:, ::-1][:, model.jnt_bodyid]  # (n, nv, 6)
        lever = distal[..., 3:] - np.cross(data.xanchor[None], distal[..., :3])
        return -np.einsum("jk,tjk->tj", data.xaxis, lever)


# -- the per-step loops, compiled (numba; cached next to this file after the first call) -------------------
@njit(cache=True)
def _chords(angles, a, b, height, alpha, beta, tendon, length_m, dl):  # pragma: no cover - compiled
    """Per chord ``i``: ``d = h e_z + Rx(alpha) Ry(beta) a - b`` with the angles ``angles[alpha[i]]``,
    ``angles[beta[i]]``; its length summed into ``length_m[tendon[i]]``; ``d|d|/d(alpha, beta)`` into ``dl``."""
    length_m[:] = 0.0
    for i in range(alpha.size):
        ca, sa = math.cos(angles[alpha[i]]), math.sin(angles[alpha[i]])
        cb, sb = math.cos(angles[beta[i]]), math.sin(angles[beta[i]])
        ax, ay, az = a[0, i], a[1, i], a[2, i]
        w0, w2 = ax * cb + az * sb, az * cb - ax * sb  # w = Ry(beta) a, w1 = a_y
        v1, v2 = ay * ca - w2 * sa, ay * sa + w2 * ca  # v = Rx(alpha) w, v0 = w0
        d0, d1, d2 = w0 - b[0, i], v1 - b[1, i], v2 + height[i] - b[2, i]
        size = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        length_m[tendon[i]] += size
        # dv/dalpha = (0, -v2, v1); dv/dbeta = Rx(alpha) (w2, 0, -w0) = (w2, w0 sin a, -w0 cos a).
        dl[0, i] = (d2 * v1 - d1 * v2) / size
        dl[1, i] = (d0 * w2 - (d2 * ca - d1 * sa) * w0) / size


@njit(cache=True)
def _chord_force(dl, tension_N, alpha, beta, tendon, out):  # pragma: no cover - compiled
    """``out[j] = -sum_i T_{tendon[i]} dl[., i]`` over the chords on angle ``j`` (the last slot: the zero angle)."""
    out[:] = 0.0
    for i in range(alpha.size):
        t = tension_N[tendon[i]]
        out[alpha[i]] -= dl[0, i] * t
        out[beta[i]] -= dl[1, i] * t


@njit(cache=True)
def _site_paths(site_xpos, ids, tendon_of_chord, turns, pos, length_m, unit, wrap):  # pragma: no cover - compiled
    """The flat site list's positions, chords (unit, and their lengths summed per tendon) and the turning
    ``2 arcsin(|u_{k+1} - u_k| / 2)`` at every site inside a tendon, summed per tendon."""
    for k in range(ids.size):
        pos[k, 0], pos[k, 1], pos[k, 2] = site_xpos[ids[k], 0], site_xpos[ids[k], 1], site_xpos[ids[k], 2]
    length_m[:] = 0.0
    wrap[:] = 0.0
    for k in range(ids.size - 1):
        c0, c1, c2 = pos[k + 1, 0] - pos[k, 0], pos[k + 1, 1] - pos[k, 1], pos[k + 1, 2] - pos[k, 2]
        size = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        unit[k, 0], unit[k, 1], unit[k, 2] = c0 / size, c1 / size, c2 / size
        if tendon_of_chord[k] >= 0:
            length_m[tendon_of_chord[k]] += size
        if k > 0 and turns[k - 1]:
            t0, t1, t2 = unit[k, 0] - unit[k - 1, 0], unit[k, 1] - unit[k - 1, 1], unit[k, 2] - unit[k - 1, 2]
            wrap[tendon_of_chord[k]] += 2.0 * math.asin(min(0.5 * math.sqrt(t0 * t0 + t1 * t1 + t2 * t2), 1.0))
