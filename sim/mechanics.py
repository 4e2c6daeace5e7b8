"""Quasi-static, overdamped mechanics of the tendon-driven arm in water, in curvature-vector coordinates.

State: ``k`` (n, 2), ``k_i = theta_i (cos phi_i, sin phi_i)``. Generalised forces on ``k``:

- tendons: ``Q_t = -J_l^T tau``, ``tau_j = k_t max(0, l_j(k) - free_j)``, with ``l(k) = l_rest + J_l k``
  exact for PCC arcs (``J_l`` constant, from ``ArmGeometry.tendon_jacobian_kappa()``, so the twin and
  the controller share the geometry maps, not the parameters);
- bending stiffness: ``-K_i k_i``;
- weight minus buoyancy of lumped mass points, the tip payload and point forces:
  ``Q = sum_p (dp/dk)^T F_p`` (virtual work), with ``dp/dk`` in closed form;
- bead friction: segment i sticks while ``|Q_i| <= D_i``, ``D_i = M_f,i + mu r_t N_i`` where ``N_i`` is
  the axial load (tensions of segment i's and all distal tendons); once sliding the band drops to
  ``kinetic_friction_ratio * D_i`` until the segment sticks again (stick-slip);
- overdamped motion: ``dk_i/dt = (|Q_i| - D) Q_i/|Q_i| / (K_i damping_time)``, explicit sub-steps whose
  length is bounded by the stiffest mode (largest eigenvalue of ``C^-1 (K + k_t J^T J)``), so any control
  step is stable.

With ``mechanics.inertia = true`` the same forces drive a second-order model with mass, added mass and
drag instead (``sim.inertia``); this class keeps the loads, the tendons and the friction band for both.
"""

from __future__ import annotations

import math

import numpy as np

from pcc.arcs import arc_coefficients, arc_coefficients_scalar
from pcc.geometry import ArmGeometry, bend_rotation, chain, segment_rotations
from sim.inertia import InertialDynamics
from sim.plant import Plant

__all__ = [
    "ArmMechanics",
    "PointForce",
    "generalised_forces_scalar",
    "tip_rotations_scalar",
    "geometry_of",
]

G_M_S2 = 9.80665
# Re-evaluate the (slowly varying) external generalised forces once k has moved this far (rad).
_EXTERNAL_REFRESH_RAD = 2e-4
# Fraction of the explicit stability limit used per sub-step (h * lambda_max <= this).
_SUBSTEP_SAFETY = 0.8


def geometry_of(plant: Plant) -> ArmGeometry:
    """The twin's true geometry (``ArmGeometry``) from the plant file."""
    g = plant.geometry
    return ArmGeometry.from_dict(
        {
            "segment_lengths_m": list(g.segment_length_m),
            "tendons_per_segment": g.tendons_per_segment,
            "tendon_radius_m": g.tendon_radius_m,
            "proximal_routing_radius_m": g.proximal_routing_radius_m,
        }
    )


def generalised_forces_scalar(k: list[float], lengths: list[float],
                              points: list[list[tuple[float, float, float, float]]],
                              weights: list[list[tuple[float, float]]] | None = None,
                              direction: tuple[float, float, float] = (0.0, 0.0, -1.0)) -> list[float]:
    """Plain-float ``ArmMechanics.generalised_forces``: ``Q`` flattened (2n,) for point loads per segment.

    ``k`` is flattened ``(kx_1, ky_1, ...)``; ``points[i]`` lists ``(fraction, fx, fy, fz)`` on segment i
    (base-frame forces, N); ``weights[i]`` lists ``(fraction, w)`` for forces ``w * direction`` (weight,
    payload), which share one rotation and one cross product per segment. Same maths as the numpy path,
    without per-call overhead for small arms.
    """
    dx, dy, dz = direction
    n = len(lengths)
    q = [0.0] * (2 * n)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    ox = oy = oz = 0.0
    seg = []  # per segment: base rotation, coefficients, moment and force of its own points, tip
    for i in range(n):
        kx, ky, length = k[2 * i], k[2 * i + 1], lengths[i]
        s = kx * kx + ky * ky
        a, b, a_s, b_s, c = arc_coefficients_scalar(s)
        q0 = q1 = 0.0
        mx = my = mz = tfx = tfy = tfz = 0.0
        if weights is not None and weights[i]:
            glx = r00 * dx + r10 * dy + r20 * dz
            gly = r01 * dx + r11 * dy + r21 * dz
            glz = r02 * dx + r12 * dy + r22 * dz
            total_w = slx = sly = slz = 0.0
            for frac, w in weights[i]:
                kfx, kfy = frac * kx, frac * ky
                ps = frac * frac * s
                pa, pb, pa_s, pb_s, _ = arc_coefficients_scalar(ps)
                lp = frac * length
                ws = w * lp * frac
                g01 = 2.0 * pb_s * kfx * kfy
                q0 += ws * ((pb + 2.0 * pb_s * kfx * kfx) * glx + g01 * gly + 2.0 * pa_s * kfx * glz)
                q1 += ws * (g01 * glx + (pb + 2.0 * pb_s * kfy * kfy) * gly + 2.0 * pa_s * kfy * glz)
                wl = w * lp
                slx += wl * pb * kfx
                sly += wl * pb * kfy
                slz += wl * pa
                total_w += w
            # sum_p p x (w_p d) = (W o + R sum_p w_p l_p) x d
            px = total_w * ox + r00 * slx + r01 * sly + r02 * slz
            py = total_w * oy + r10 * slx + r11 * sly + r12 * slz
            pz = total_w * oz + r20 * slx + r21 * sly + r22 * slz
            mx, my, mz = py * dz - pz * dy, pz * dx - px * dz, px * dy - py * dx
            tfx, tfy, tfz = total_w * dx, total_w * dy, total_w * dz
        for frac, fx, fy, fz in points[i]:
            flx = r00 * fx + r10 * fy + r20 * fz
            fly = r01 * fx + r11 * fy + r21 * fz
            flz = r02 * fx + r12 * fy + r22 * fz
            kfx, kfy = frac * kx, frac * ky
            ps = frac * frac * s
            pa, pb, pa_s, pb_s, _ = arc_coefficients_scalar(ps)
            lp = frac * length
            scale = lp * frac
            g01 = scale * 2.0 * pb_s * kfx * kfy
            q0 += scale * (pb + 2.0 * pb_s * kfx * kfx) * flx + g01 * fly + scale * 2.0 * pa_s * kfx * flz
            q1 += g01 * flx + scale * (pb + 2.0 * pb_s * kfy * kfy) * fly + scale * 2.0 * pa_s * kfy * flz
            lx, ly, lz = lp * pb * kfx, lp * pb * kfy, lp * pa
            px = ox + r00 * lx + r01 * ly + r02 * lz
            py = oy + r10 * lx + r11 * ly + r12 * lz
            pz = oz + r20 * lx + r21 * ly + r22 * lz
            mx += py * fz - pz * fy
            my += pz * fx - px * fz
            mz += px * fy - py * fx
            tfx += fx
            tfy += fy
            tfz += fz
        q[2 * i] = q0
        q[2 * i + 1] = q1
        rot = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
        tx, ty, tz = length * b * kx, length * b * ky, length * a
        ox += r00 * tx + r01 * ty + r02 * tz
        oy += r10 * tx + r11 * ty + r12 * tz
        oz += r20 * tx + r21 * ty + r22 * tz
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = bend_rotation(
            (r00, r01, r02, r10, r11, r12, r20, r21, r22), kx, ky, a, b)
        seg.append((rot, kx, ky, length, a_s, b, b_s, c, mx, my, mz, tfx, tfy, tfz, ox, oy, oz))
    # Points beyond the tip of segment i move with k_i by v_i + w_i x (p - o_i): accumulate from the tip.
    bmx = bmy = bmz = bfx = bfy = bfz = 0.0
    for i in range(n - 1, -1, -1):
        rot, kx, ky, length, a_s, b, b_s, c, mx, my, mz, tfx, tfy, tfz, ox, oy, oz = seg[i]
        if i < n - 1:
            # moment about the tip of segment i of everything beyond it
            ex = bmx - (oy * bfz - oz * bfy)
            ey = bmy - (oz * bfx - ox * bfz)
            ez = bmz - (ox * bfy - oy * bfx)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
            lmx = r00 * ex + r10 * ey + r20 * ez
            lmy = r01 * ex + r11 * ey + r21 * ez
            lmz = r02 * ex + r12 * ey + r22 * ez
            lfx = r00 * bfx + r10 * bfy + r20 * bfz
            lfy = r01 * bfx + r11 * bfy + r21 * bfz
            lfz = r02 * bfx + r12 * bfy + r22 * bfz
            wx, wy = -ky, kx
            cxy = c * wx * wy
            j04 = length * 2.0 * b_s * kx * ky
            q[2 * i] += (cxy * lmx + (1.0 - c * wx * wx) * lmy + b * wx * lmz
                         + length * (b + 2.0 * b_s * kx * kx) * lfx + j04 * lfy + length * 2.0 * a_s * kx * lfz)
            q[2 * i + 1] += (-(1.0 - c * wy * wy) * lmx - cxy * lmy + b * wy * lmz
                             + j04 * lfx + length * (b + 2.0 * b_s * ky * ky) * lfy + length * 2.0 * a_s * ky * lfz)
        bmx += mx
        bmy += my
        bmz += mz
        bfx += tfx
        bfy += tfy
        bfz += tfz
    return q


def tip_rotations_scalar(k: list[float], lengths: list[float]) -> list[list[float]]:
    """Rotations ``R_0^i`` of every segment tip (i = 1..n) as row-major lists of 9 floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    out = []
    for i in range(len(lengths)):
        kx, ky = k[2 * i], k[2 * i + 1]
        s = kx * kx + ky * ky
        a, b, _, _, _ = arc_coefficients_scalar(s)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = bend_rotation(
            (r00, r01, r02, r10, r11, r12, r20, r21, r22), kx, ky, a, b)
        out.append([r00, r01, r02, r10, r11, r12, r20, r21, r22])
    return out


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product along the last axis (``np.cross`` is several times slower on small arrays)."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0] = uy * vz - uz * vy
    out[..., 1] = uz * vx - ux * vz
    out[..., 2] = ux * vy - uy * vx
    return out


class PointForce:
    """A force (base frame, N) at arc position ``s_m`` from the base, active for ``t0_s <= t < t1_s``."""

    __slots__ = ("segment", "fraction", "force_N", "t0_s", "t1_s")

    def __init__(self, segment: int, fraction: float, force_N: np.ndarray, t0_s: float, t1_s: float):
        self.segment = segment
        self.fraction = fraction
        self.force_N = force_N
        self.t0_s = t0_s
        self.t1_s = t1_s


class ArmMechanics:
    """The arm's mechanical state and its time integration. ``advance(dt, free_length_m, time_s)``."""

    def __init__(self, plant: Plant, geometry: ArmGeometry):
        m = plant.mechanics
        self.geometry = geometry
        n = geometry.n_segments
        n_t = geometry.tendons_per_segment
        self.n = n
        self.n_t = n_t
        self.lengths_m = np.asarray(geometry.segment_lengths_m, dtype=float)
        self.jacobian = np.array(geometry.tendon_jacobian_kappa())  # (n*n_t, 2n), dl/dk
        self.jacobian_t = np.ascontiguousarray(self.jacobian.T)
        self.rest_length_m = geometry.tendon_lengths_kappa(np.zeros((n, 2))).reshape(-1)
        self.stiffness = np.asarray(m.bending_stiffness_Nm_per_rad, dtype=float)
        self.damping = self.stiffness * m.damping_time_s  # N m s / rad
        self.tendon_stiffness = m.tendon_stiffness_N_per_m
        self.friction_moment = np.asarray(m.friction_moment_Nm, dtype=float)
        self.friction_per_axial_N = m.friction_axial_coeff * geometry.tendon_radius_m
        self.kinetic_ratio = m.kinetic_friction_ratio
        self.stick_excess_Nm = m.stick_speed_rad_s * self.damping
        self.gravity_dir = np.asarray(m.gravity_dir_base, dtype=float)
        self.buoyancy_factor = 1.0 - m.water_density_kg_m3 / m.payload_density_kg_m3

        # Lumped mass points: n_pts per segment at (j + 1/2)/n_pts, plus the tip (payload) point.
        n_pts = m.mass_points_per_segment
        frac = np.concatenate([(np.arange(n_pts) + 0.5) / n_pts, [1.0]])
        self._pt_frac = np.tile(frac, (n, 1))
        self._pt_weight = np.zeros((n, n_pts + 1))
        self._pt_weight[:, :n_pts] = np.asarray(m.segment_wet_weight_N)[:, None] / n_pts
        self._pt_force = self._pt_weight[:, :, None] * self.gravity_dir
        self.tip_fraction = np.ones((n, 1))
        self._payload_N = 0.0
        self.point_forces: list[PointForce] = []

        # Explicit sub-step bound: the stiffest mode of C^-1 (K + k_t J^T J) with every tendon taut (the
        # largest eigenvalue of the symmetric C^-1/2 (..) C^-1/2), plus the loads' stiffness below.
        damping2 = np.repeat(self.damping, 2)
        stiff = np.diag(np.repeat(self.stiffness, 2)) + self.tendon_stiffness * (self.jacobian_t @ self.jacobian)
        self._lambda_tendons = float(np.linalg.eigvalsh(stiff / np.sqrt(np.outer(damping2, damping2))).max())
        self._weight_N = float(np.abs(np.asarray(m.segment_wet_weight_N)).sum())
        self._lambda_max = 0.0

        self.intact = np.ones(n * n_t)
        """1.0 per tendon that carries tension, 0.0 for a broken one (``break_tendon``)."""
        # Plain-float views for the sub-steps: J_l's non-zeros by row and by column.
        self._jrows = [[(c, v) for c, v in enumerate(row) if v != 0.0] for row in self.jacobian.tolist()]
        self._jcols = [[(t, v) for t, v in enumerate(col) if v != 0.0] for col in self.jacobian_t.tolist()]
        self._tendon_segment = [t // n_t for t in range(n * n_t)]
        self._stiffness_list = self.stiffness.tolist()
        self._damping_list = self.damping.tolist()
        self._friction_list = self.friction_moment.tolist()
        self._stick_list = np.broadcast_to(self.stick_excess_Nm, (n,)).tolist()
        self.k = np.zeros((n, 2))
        self.sliding = np.zeros(n, dtype=bool)
        self.free_length_m = self.rest_length_m.copy()
        self._k_ext_list: list[float] | None = None
        self._lengths_list = self.lengths_m.tolist()
        self._weights: list[list[tuple[float, float]]] = []
        self._gravity_tuple = tuple(self.gravity_dir.tolist())
        self._q_ext = np.zeros((n, 2))
        self._ext_version = 0
        self._ext_cached_version = -1
        self._active: tuple[int, ...] = ()
        self.inertial = InertialDynamics(self, m, m.water_density_kg_m3) if m.inertia else None
        """The second-order integrator (``mechanics.inertia``), or None for the quasi-static model."""
        self.set_tip_payload(m.tip_payload_kg)

    # -- loads ----------------------------------------------------------------------------------------
    def set_gravity_dir(self, gravity_dir_base) -> None:
        """Gravity along the unit ``gravity_dir_base`` (base frame) from now on: the vehicle tilted."""
        self.gravity_dir = np.asarray(gravity_dir_base, dtype=float).copy()
        self._pt_force = self._pt_weight[:, :, None] * self.gravity_dir
        self._pt_force[-1, -1] = self._payload_N * self.gravity_dir
        self._gravity_tuple = tuple(self.gravity_dir.tolist())
        self._ext_version += 1

    def set_tip_payload(self, mass_kg: float) -> None:
        """Hang ``mass_kg`` (of payload_density_kg_m3) at the tip; its weight minus buoyancy acts along g."""
        if not math.isfinite(mass_kg) or mass_kg < 0.0:
            raise ValueError(f"mass_kg must be >= 0, got {mass_kg!r}")
        self._payload_N = mass_kg * G_M_S2 * self.buoyancy_factor
        self._pt_force[-1, -1] = self._payload_N * self.gravity_dir
        if self.inertial is not None:
            self.inertial.set_payload(mass_kg)
        self._ext_version += 1
        self._update_step_bound()

    def _update_step_bound(self) -> None:
        # Weight and loads add at most |F| * arm length of stiffness (N m/rad) to any mode.
        loads = self._weight_N + self._payload_N + sum(float(np.linalg.norm(p.force_N)) for p in self.point_forces)
        self._lambda_max = self._lambda_tendons + float(loads * self.lengths_m.sum() / self.damping.min())

    def break_tendon(self, tendon: int, broken: bool = True) -> None:
        """Cut (or repair) tendon ``tendon`` (index ``i * n_t + j``): a cut tendon carries no tension."""
        if not 0 <= tendon < self.intact.size:
            raise ValueError(f"tendon must be 0..{self.intact.size - 1}, got {tendon!r}")
        self.intact[tendon] = 0.0 if broken else 1.0

    def clear_point_forces(self) -> None:
        """Remove every point force."""
        self.point_forces.clear()
        self._ext_version += 1
        self._update_step_bound()

    @property
    def payload_weight_N(self) -> float:
        return self._payload_N

    def add_point_force(self, s_m: float, force_xyz_N, t0_s: float, t1_s: float) -> None:
        """Apply ``force_xyz_N`` (base frame) at arc length ``s_m`` from the base during ``[t0_s, t1_s)``."""
        total = float(self.lengths_m.sum())
        if not 0.0 <= s_m <= total:
            raise ValueError(f"s_m must lie on the arm [0, {total:g}] m, got {s_m!r}")
        if not t1_s > t0_s:
            raise ValueError(f"t1_s must be after t0_s, got [{t0_s}, {t1_s})")
        force = np.asarray(force_xyz_N, dtype=float).reshape(3)
        ends = np.cumsum(self.lengths_m)
        seg = min(int(np.searchsorted(ends, s_m, side="left")), self.n - 1)
        start = ends[seg] - self.lengths_m[seg]
        self.point_forces.append(PointForce(seg, (s_m - start) / self.lengths_m[seg], force, t0_s, t1_s))
        self._ext_version += 1
        self._update_step_bound()

    # -- kinematics of loaded points ------------------------------------------------------------------
    def _frames(self, k: np.ndarray):
        kx, ky = k[:, 0], k[:, 1]
        s = kx * kx + ky * ky
        a, b, a_s, b_s, c = arc_coefficients(s)
        n = self.n
        rot = segment_rotations(kx, ky, a, b)
        trans = np.empty((n, 3))
        trans[:, 0] = self.lengths_m * b * kx
        trans[:, 1] = self.lengths_m * b * ky
        trans[:, 2] = self.lengths_m * a
        rot_0, pos_0 = chain(rot, trans)
        return rot, rot_0, pos_0, (a, b, a_s, b_s, c)

    def _local_point(self, k: np.ndarray, frac: np.ndarray):
        """Arc points (n, P) in their segment's base frame (n, P, 3) and d(point)/d(k_segment) (n, P, 3, 2)."""
        kx = frac * k[:, 0:1]
        ky = frac * k[:, 1:2]
        a, b, a_s, b_s, _ = arc_coefficients(kx * kx + ky * ky)
        lp = frac * self.lengths_m[:, None]
        pos = np.empty(frac.shape + (3,))
        pos[..., 0] = lp * b * kx
        pos[..., 1] = lp * b * ky
        pos[..., 2] = lp * a
        g = np.empty(frac.shape + (3, 2))
        scale = lp * frac
        g[..., 0, 0] = scale * (b + 2.0 * b_s * kx * kx)
        g[..., 0, 1] = scale * (2.0 * b_s * kx * ky)
        g[..., 1, 0] = g[..., 0, 1]
        g[..., 1, 1] = scale * (b + 2.0 * b_s * ky * ky)
        g[..., 2, 0] = scale * (2.0 * a_s * kx)
        g[..., 2, 1] = scale * (2.0 * a_s * ky)
        return pos, g

    def generalised_forces(self, k: np.ndarray, frac: np.ndarray, force: np.ndarray) -> np.ndarray:
        """``Q = sum_p (dp/dk)^T F_p`` (n, 2) for forces ``force`` (n, P, 3) at arc fractions ``frac`` (n, P).

        Row i of ``frac``/``force`` holds the points on segment i (a zero force pads unused slots).
        """
        n = self.n
        _, rot_0, pos_0, (a, b, a_s, b_s, c) = self._frames(k)
        local, g = self._local_point(k, frac)
        rb = rot_0[:-1]
        points = pos_0[:-1, None, :] + np.matmul(local, rb.transpose(0, 2, 1))  # (n, P, 3)
        f_local = np.matmul(force, rb)  # R^T F per point, (n, P, 3)
        q = np.einsum("npi,npij->nj", f_local, g)
        # Points beyond the tip of segment i move with k_i by v_i + w_i x (p - o_i).
        moment = _cross(points, force).sum(axis=1)
        total = force.sum(axis=1)
        beyond_m = np.zeros((n, 3))
        beyond_f = np.zeros((n, 3))
        if n > 1:
            beyond_m[:-1] = np.cumsum(moment[:0:-1], axis=0)[::-1]
            beyond_f[:-1] = np.cumsum(total[:0:-1], axis=0)[::-1]
        beyond_m -= _cross(pos_0[1:], beyond_f)
        jac = self._tip_twists(k, b, a_s, b_s, c)
        beyond = np.stack([beyond_m, beyond_f], axis=1) @ rot_0[:-1]  # rows: R^T M, R^T F (n, 2, 3)
        q += np.einsum("nji,ni->nj", jac[:, :, :3], beyond[:, 0]) + np.einsum("nji,ni->nj", jac[:, :, 3:], beyond[:, 1])
        return q

    def _tip_twists(self, k: np.ndarray, b, a_s, b_s, c) -> np.ndarray:
        """``d(tip frame of segment i)/d k_i`` in segment i's base frame (n, 2, 6): per coordinate of ``k_i``,
        the angular (first 3) and linear (last 3) velocity of its tip."""
        n = self.n
        kx, ky = k[:, 0], k[:, 1]
        # Left Jacobian of exp at w = (-ky, kx, 0): I + b [w]x + c [w]x^2; dw/dk = [[0, -1], [1, 0], [0, 0]].
        wx, wy = -ky, kx
        length = self.lengths_m
        jac = np.empty((n, 2, 6))
        jac[:, 0, 0] = c * wx * wy
        jac[:, 0, 1] = 1.0 - c * wx * wx
        jac[:, 0, 2] = b * wx
        jac[:, 1, 0] = -(1.0 - c * wy * wy)
        jac[:, 1, 1] = -(c * wx * wy)
        jac[:, 1, 2] = b * wy
        jac[:, 0, 3] = length * (b + 2.0 * b_s * kx * kx)
        jac[:, 0, 4] = length * (2.0 * b_s * kx * ky)
        jac[:, 0, 5] = length * (2.0 * a_s * kx)
        jac[:, 1, 3] = jac[:, 0, 4]
        jac[:, 1, 4] = length * (b + 2.0 * b_s * ky * ky)
        jac[:, 1, 5] = length * (2.0 * a_s * ky)
        return jac

    def point_jacobians(self, k: np.ndarray, frac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame positions (n, P, 3) of arc points at fractions ``frac`` (n, P) and ``dp/dk`` (n, P, 3, 2n).

        A point on segment i moves with ``k_i`` by its arc's own derivative and with every proximal ``k_j``
        (j < i) rigidly, by ``v_j + w_j x (p - o_{j+1})`` (the twist of segment j's tip, ``_tip_twists``).
        """
        n = self.n
        _, rot_0, pos_0, (a, b, a_s, b_s, c) = self._frames(k)
        local, g = self._local_point(k, frac)
        rb = rot_0[:-1]
        points = _to_base(local, rot_0, pos_0)
        twist = self._tip_twists(k, b, a_s, b_s, c)
        omega = np.einsum("jxy,jay->jax", rb, twist[:, :, :3])  # (n, 2, 3) base frame
        vel = np.einsum("jxy,jay->jax", rb, twist[:, :, 3:])
        jac = np.zeros(points.shape + (n, 2))
        # its own arc: R_i g
        own = np.einsum("ixy,ipya->ipxa", rb, g)
        idx = np.arange(n)
        jac[idx, :, :, idx, :] = own
        for j in range(n - 1):
            rel = points[j + 1:] - pos_0[j + 1]  # (m, P, 3)
            for ax in range(2):
                jac[j + 1:, :, :, j, ax] = vel[j, ax] + _cross(omega[j, ax], rel)
        return points, jac.reshape(points.shape + (2 * n,))

    def point_positions(self, k: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """Base-frame positions (n, P, 3) of arc points at fractions ``frac`` (n, P) of each segment."""
        _, rot_0, pos_0, _ = self._frames(k)
        local, _ = self._local_point(k, frac)
        return _to_base(local, rot_0, pos_0)

    def _static_weights(self) -> list[list[tuple[float, float]]]:
        """Weight and payload as ``(fraction, newtons along gravity)`` per segment, zeros left out."""
        weights = []
        for i in range(self.n):
            row = [(frac, w) for frac, w in zip(self._pt_frac[i].tolist(), self._pt_weight[i].tolist(), strict=True)
                   if w]
            if i == self.n - 1 and self._payload_N:
                row.append((1.0, self._payload_N))
            weights.append(row)
        return weights

    def _external(self, time_s: float) -> np.ndarray:
        active = tuple(i for i, pf in enumerate(self.point_forces) if pf.t0_s <= time_s < pf.t1_s)
        k_list = self.k.ravel().tolist()
        if (
            active == self._active
            and self._ext_cached_version == self._ext_version
            and self._k_ext_list is not None
            and max(abs(a - b) for a, b in zip(k_list, self._k_ext_list, strict=True)) < _EXTERNAL_REFRESH_RAD
        ):
            return self._q_ext
        if self._ext_cached_version != self._ext_version:
            self._weights = self._static_weights()
        points = [[] for _ in range(self.n)]
        if active:
            for i in active:
                pf = self.point_forces[i]
                fx, fy, fz = pf.force_N.tolist()
                points[pf.segment].append((pf.fraction, fx, fy, fz))
        q = generalised_forces_scalar(k_list, self._lengths_list, points, self._weights, self._gravity_tuple)
        self._q_ext = np.array(q).reshape(self.n, 2)
        self._k_ext_list = k_list
        self._active = active
        self._ext_cached_version = self._ext_version
        return self._q_ext

    # -- tendons and time integration -----------------------------------------------------------------
    def tensions_N(self, k: np.ndarray | None = None) -> np.ndarray:
        """Tendon tensions (n*n_t,) at the present free lengths: ``k_t max(0, l(k) - free)``."""
        kk = self.k if k is None else k
        stretch = self.jacobian @ kk.reshape(-1) + self.rest_length_m - self.free_length_m
        return self.tendon_stiffness * self.intact * np.maximum(stretch, 0.0)

    def net_forces(self, time_s: float) -> np.ndarray:
        """Net generalised force (n, 2) before friction."""
        tau = self.tensions_N()
        return self._external(time_s) - self.stiffness[:, None] * self.k - (self.jacobian_t @ tau).reshape(self.n, 2)

    def dead_band_Nm(self, tension_N: np.ndarray) -> np.ndarray:
        """Sticking dead band per segment (n,) for the given tensions."""
        per_segment = tension_N.reshape(self.n, self.n_t).sum(axis=1)
        axial = np.cumsum(per_segment[::-1])[::-1]
        return self.friction_moment + self.friction_per_axial_N * axial

    def stiffness_matrix(self, taut: np.ndarray) -> np.ndarray:
        """``K_b + k_t J_l^T diag(taut) J_l`` (2n, 2n), N m / rad: the backbone's stiffness and that of the taut
        tendons (``taut``, (n*n_t,) bool) holding their free lengths."""
        weights = self.tendon_stiffness * np.asarray(taut, dtype=float)
        return np.diag(np.repeat(self.stiffness, 2)) + self.jacobian_t @ (weights[:, None] * self.jacobian)

    def slip_quantum_rad(self, time_s: float = 0.0) -> np.ndarray:
        """How far each segment jumps when it breaks away from stiction, at the present state (n,), rad of
        curvature: the twin's positioning resolution.

        A stuck segment starts to slide once the moment on it reaches its dead band ``D``; sliding, it feels only
        ``kinetic_ratio * D``, so it goes on until the spring of its backbone and its taut tendons has shed the
        difference: ``(1 - kinetic_ratio) D / K``, with ``K = u^T K_ii u`` the stiffness of the segment's own
        2 x 2 block of ``K_b + k_t J_l^T diag(taut) J_l`` along the direction ``u`` of the net moment on it (the
        way it slides; the other segments are held by their own friction; the softer direction where no moment
        acts). From a stuck state no command moves a segment by less, so a goal nearer than half of it is met
        only by the luck of where the last slip landed. Quasi-static model; with inertia the slide overshoots
        further. ``tests/test_twin_physics.py`` checks it against the jumps of a slowly pulled segment.
        """
        tau = self.tensions_N()
        band = self.dead_band_Nm(tau)
        full = self.stiffness_matrix(tau > 0.0)
        force = self.net_forces(time_s)
        out = np.empty(self.n)
        for i in range(self.n):
            block = full[2 * i:2 * i + 2, 2 * i:2 * i + 2]
            size = math.hypot(force[i, 0], force[i, 1])
            stiff = force[i] @ block @ force[i] / size ** 2 if size > 1e-12 else np.linalg.eigvalsh(block)[0]
            out[i] = (1.0 - self.kinetic_ratio) * band[i] / stiff
        return out

    def advance(self, dt_s: float, free_length_m: np.ndarray, time_s: float) -> None:
        """Move the arm over ``dt_s`` with tendon free lengths ``free_length_m`` (n*n_t,).

        Plain floats over the non-zeros of ``J_l``: for the arm's sizes the sub-steps are a few hundred
        multiply-adds, where numpy's per-call overhead would dominate.
        """
        self.free_length_m[:] = free_length_m
        if self.inertial is not None:
            self.inertial.advance(dt_s, self._external(time_s).reshape(-1), self.dead_band_Nm)
            return
        n_sub = max(1, math.ceil(dt_s * self._lambda_max / _SUBSTEP_SAFETY))
        h = dt_s / n_sub
        q_ext = self._external(time_s).ravel().tolist()
        k = self.k.ravel().tolist()
        offset = (self.rest_length_m - self.free_length_m).tolist()
        kt = (self.tendon_stiffness * self.intact).tolist()
        jrows, jcols, tendon_segment = self._jrows, self._jcols, self._tendon_segment
        stiffness, damping = self._stiffness_list, self._damping_list
        friction, per_axial, ratio = self._friction_list, self.friction_per_axial_N, self.kinetic_ratio
        stick = self._stick_list
        sliding = self.sliding.tolist()
        n = self.n
        n_tendons = len(jrows)
        moved = False
        for _ in range(n_sub):
            tau = [0.0] * n_tendons
            axial = [0.0] * n
            for t in range(n_tendons):
                stretch = offset[t]
                for col, value in jrows[t]:
                    stretch += value * k[col]
                if stretch > 0.0:
                    tension = kt[t] * stretch
                    tau[t] = tension
                    axial[tendon_segment[t]] += tension
            moving = []
            steps = []
            carried = 0.0
            for i in range(n - 1, -1, -1):  # the axial load on segment i: its own and all distal tensions
                carried += axial[i]
                axial[i] = carried
            for i in range(n):
                qx = q_ext[2 * i] - stiffness[i] * k[2 * i]
                qy = q_ext[2 * i + 1] - stiffness[i] * k[2 * i + 1]
                for t, value in jcols[2 * i]:
                    qx -= value * tau[t]
                for t, value in jcols[2 * i + 1]:
                    qy -= value * tau[t]
                band = friction[i] + per_axial * axial[i]
                if sliding[i]:
                    band *= ratio
                mag = math.hypot(qx, qy)
                excess = mag - band
                # A sliding segment sticks again once it creeps slower than stick_speed (stiction re-engages).
                is_moving = excess > (stick[i] if sliding[i] else 0.0)
                moving.append(is_moving)
                if is_moving:
                    steps.append((i, h * (excess / (damping[i] * max(mag, 1e-300))), qx, qy))
            if not steps:
                sliding = [False] * n
                break
            for i, gain, qx, qy in steps:
                k[2 * i] += gain * qx
                k[2 * i + 1] += gain * qy
            sliding = moving
            moved = True
        self.sliding[:] = sliding
        if moved:
            self.k[:] = np.array(k).reshape(n, 2)


def _to_base(local: np.ndarray, rot_0: np.ndarray, pos_0: np.ndarray) -> np.ndarray:
    """Points (n, P, 3) given in each segment's base frame, in the arm's base frame."""
    return pos_0[:-1, None, :] + np.matmul(local, rot_0[:-1].transpose(0, 2, 1))
