"""Control laws: configuration error -> commanded tendon length changes.

Both laws take the estimated configuration ``q``, the goal ``q_d`` (both canonical, shape (n, 2)),
the measured tensions and the previous command, and return the new command ``l_cmd``: the change of
each tendon's length from its zeroed length, metres, positive = paid out. Limits and tension safety
are applied afterwards by :mod:`topside.tension`, the same for both.

``PaperController`` is the paper's law exactly (Section III-B): ``delta_l = gamma J_l (q_d - q)`` in
(phi, theta), with the phi error wrapped to the shortest path. ``ImprovedController`` works in the
curvature vector ``k = theta (cos phi, sin phi)`` (no singularity at theta = 0 nor at phi = +-pi), with
a feed-forward from the nominal tendon map and statics, proportional and integral action with
anti-windup, a tip-weight mode (the error along the bend a tip weight gives the arm, held through the
feed-forward's statics), and a per-segment common-mode shift that holds each segment's least-loaded tendon
at a pretension (raised to stiffen the arm by co-contraction: on request, and while a tip load is carried).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pcc.geometry import ArmGeometry, to_kappa
from topside.config import ControlConfig, LimitsConfig, NominalModelConfig
from topside.small_arrays import at_least, clip, clip_float, maximum, minimum

WEIGHT_BEND_STALE = 1e-3
"""The tip-weight mode's bend pattern is recomputed when the goal (rad) or the unit gravity moves this far."""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]: the shortest way round. ``wrap_angle(3 pi / 2)`` -> ``-pi / 2``."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


class Controller:
    """Interface of a control law; see the module docstring for the conventions."""

    name = "base"

    def __init__(self, geometry: ArmGeometry, control: ControlConfig, model: NominalModelConfig,
                 limits: LimitsConfig) -> None:
        self.geometry = geometry
        self.control = control
        self.model = model
        self.limits = limits
        n, n_t = geometry.n_segments, geometry.tendons_per_segment
        self._segment_of_tendon = np.repeat(np.arange(n), n_t)
        self.extra_pretension_N = np.zeros(n)
        self.carry_pretension_N = 0.0
        """Added to every segment's pretension while a told tip load is carried (``set_carry_pretension``)."""
        self.tip_load_N = np.zeros(3)
        """A tip force (base frame, N) the feed-forward holds the goal against (the load observer's payload)."""
        self.saturated = np.zeros(n * n_t, dtype=bool)
        """Per tendon: a limit cut the last command (tension supervision); the integral holds still there."""
        self.gravity = np.array([0.0, 0.0, -1.0])
        """Unit gravity in the base frame (the base IMU's), for the improved law's tip-weight integral."""

    def set_tip_load(self, force_N: np.ndarray) -> None:
        """The estimated tip force (base frame, N) to hold the goal against; the paper's law ignores it."""
        self.tip_load_N = np.asarray(force_N, dtype=float)

    def kick(self, weight_N: float, gravity_base: np.ndarray) -> None:
        """A tip weight ``weight_N`` (N in water along ``gravity_base``; < 0: one left) changed just now (the
        landing detector, topside/landing.py): hold the goal under it from the next command on. The paper's
        law has no model to do it with and leaves it to its feedback."""

    def set_gravity(self, gravity_base: np.ndarray) -> None:
        """Unit gravity in the base frame, as measured this cycle."""
        self.gravity = np.asarray(gravity_base, dtype=float)

    def note_saturation(self, saturated: np.ndarray) -> None:
        """Which tendons the supervisor's limits cut this cycle (anti-windup of the next update)."""
        self.saturated = np.asarray(saturated, dtype=bool)

    def reset(self, tensions_at_zero_N: np.ndarray) -> None:
        """Forget the history; the arm was just zeroed (straight) with these tensions."""

    def warm_start(self, q: np.ndarray, l_cmd: np.ndarray) -> None:
        """Take up at configuration ``q`` with the tendons at ``l_cmd`` (a restart with a saved zero): the
        next command for the goal ``q`` is ``l_cmd`` again, so nothing jumps. The paper's law is
        incremental from ``l_cmd`` already."""

    def resume(self, q: np.ndarray, l_cmd: np.ndarray) -> None:
        """Control takes over (again: after a HOLD, or a restart): the motors held ``l_cmd`` while the arm may
        have moved to ``q``. A warm start there, so nothing jumps (its effect after a tendon cut is measured
        in docs/EXPERIMENTS.md)."""
        self.warm_start(q, l_cmd)

    def set_carry_pretension(self, pretension_N: float) -> None:
        """Stiffen every segment by ``pretension_N`` more pretension while a tip load is carried (the landing
        detector's, ``load.carry_pretension_N``), on top of the operator's ``set_stiffness``; 0: not carrying."""
        self.carry_pretension_N = max(float(pretension_N), 0.0)

    def set_stiffness(self, extra_pretension_N: np.ndarray) -> None:
        """Raise the pretension of each segment's tendons together (co-contraction), newtons."""
        self.extra_pretension_N = np.clip(np.asarray(extra_pretension_N, dtype=float), 0.0, None)

    def update(self, q: np.ndarray, q_d: np.ndarray, l_cmd: np.ndarray, tensions_N: np.ndarray,
               dt_s: float) -> np.ndarray:
        raise NotImplementedError


class PaperController(Controller):
    """Walker et al., Section III-B: ``l += gamma J_l(q) (q_d - q)``, phi error on the shortest path.

    Example: straight arm, goal theta_1 = 0.1 rad at phi_1 = 0, gamma = 0.15: tendon (1, 1) at
    sigma = pi/4 shortens by ``0.15 * r_t cos(pi/4) * 0.1 = 2.65e-4`` m in the first cycle.
    """

    name = "paper"

    def update(self, q, q_d, l_cmd, tensions_N, dt_s):
        dq = q_d - q
        dq[:, 0] = wrap_angle(dq[:, 0])
        jac = self.geometry.tendon_jacobian(q)
        return l_cmd + self.control.gamma * (jac @ dq.reshape(-1))


class ImprovedController(Controller):
    """Feed-forward + PI in curvature coordinates + pretension shifting (see the module docstring)."""

    name = "improved"

    def __init__(self, geometry, control, model, limits):
        super().__init__(geometry, control, model, limits)
        n = geometry.n_segments
        self._a = np.array(geometry.tendon_jacobian_kappa())  # dl/dk, constant (n*n_t, 2n)
        self._integral_k = np.zeros(2 * n)
        self._error_f = None
        self._error_prev: np.ndarray | None = None
        self._rate_f: np.ndarray | None = None
        self._k_ref: np.ndarray | None = None
        self._common_m = np.zeros(n)
        # Minimal-norm tendon tensions balancing a bending moment: M = -A_i^T tau_i for segment i.
        # With internal routing A_i = -r_t [cos sigma_j, sin sigma_j], so tau_i = (2 / (n_t r_t)) U m_i.
        stiffness = np.asarray(model.bending_stiffness_Nm_per_rad, dtype=float)
        self._stiffness = np.repeat(stiffness, 2)
        self._pinv_at = np.linalg.pinv(-self._a.T)  # (n*n_t, 2n): tau = pinv(-A^T) K k
        self._pinv_a = np.linalg.pinv(self._a)  # (2n, n*n_t): the bending part of a tendon length change
        self._integral_limit_k = math.radians(control.integral_limit_deg)
        self._tip_weight_p = 0.0
        self._tip_weight_engaged_s: float | None = None
        self._tip_weight_armed = True
        self._tip_weight_calm_s = 0.0
        self._goal_held_s = 0.0
        self._goal_held = False
        self._k_goal: np.ndarray | None = None
        self._weight_bend_key: tuple[np.ndarray, np.ndarray] | None = None
        self._weight_bend_p = np.zeros(2 * n)
        self.tip_weight_N = 0.0
        """The tip-weight integral (N along gravity; see ``control.tip_weight_filter_s``)."""
        self._locked_stiffness = np.diag(self._stiffness) + model.tendon_stiffness_N_per_m * (self._a.T @ self._a)
        # Tension distribution: within a segment, tendon length patterns orthogonal to bending (the null
        # space of its tendon directions) change tensions but not the bend. The common mode sets the
        # pretension; the other null-space modes (with four tendons, one pair against the other) are driven
        # so that no pair carries more than the other: this sheds tension that unmodelled coupling or
        # stretch builds up, without moving the arm (control.tension_balance: 'pair_sums' by default).
        sig = np.asarray(geometry.tendon_angles_rad)
        u = np.stack([np.cos(sig), np.sin(sig)], axis=1)
        n_t = len(sig)
        self._balance = np.eye(n_t) - u @ np.linalg.pinv(u) - np.full((n_t, n_t), 1.0 / n_t)
        self._balance_m = np.zeros((n, n_t))
        # control.tension_balance = 'least_tension': the same modes, fed each antagonist pair's (j, j + 2)
        # least tension in place of every tendon's own, so they hold the pairs' least-loaded tendons equal
        # instead of the pairs' sums.
        self._least = control.tension_balance == "least_tension"
        if self._least and (n_t != 4 or not np.allclose(np.cos(sig[2:] - sig[:2]), -1.0)):
            raise ValueError("tension_balance 'least_tension' needs four tendons per segment in two "
                             f"antagonist pairs (j, j + 2), got angles {np.degrees(sig).round(1).tolist()} deg")

    def reset(self, tensions_at_zero_N):
        self._integral_k[:] = 0.0
        self.tip_weight_N = self._tip_weight_p = 0.0
        self._tip_weight_engaged_s = None
        self._error_f = None
        self._error_prev = None
        self._rate_f = None
        self._k_ref = None
        self._common_m[:] = 0.0
        self._balance_m[:] = 0.0

    def warm_start(self, q, l_cmd):
        # What the feed-forward does not explain: its bending part becomes the integral (least squares),
        # the rest the pretension (common) and balance modes, so that command(goal = q) == l_cmd. The error
        # filters start afresh (what changed while the motors held is not a jump for the P term nor the
        # bypass), and the goal ramp starts from where the arm is.
        self._error_f = self._error_prev = self._rate_f = None
        self._tip_weight_p = 0.0
        k = to_kappa(q)
        residual = np.asarray(l_cmd, dtype=float) - self.feed_forward(k)
        integral = np.linalg.lstsq(self._a, residual, rcond=None)[0]
        self._integral_k = integral
        rest = (residual - self._a @ integral).reshape(self.geometry.n_segments, -1)
        mean = rest.mean(axis=1)
        self._common_m = -mean
        self._balance_m = rest - mean[:, None]
        self._k_ref = k.copy()

    def kick(self, weight_N, gravity_base):
        # The feed-forward's tendon change that holds the reference under the weight goes into the integral
        # (least squares on the bending patterns; its common part is the pretension shifting's), so what the
        # integral would have taken seconds to build is there at once and it goes on from it: a weight
        # announced wrong by some is corrected as any other error.
        if self._k_ref is None or not weight_N:
            return
        load = self.tip_load_N
        before = self.feed_forward(self._k_ref)
        self.tip_load_N = load + weight_N * np.asarray(gravity_base, dtype=float)
        try:
            change = self.feed_forward(self._k_ref) - before
        finally:
            self.tip_load_N = load
        self._integral_k += self._pinv_a @ change

    def _reference(self, k_goal: np.ndarray, k: np.ndarray, dt_s: float) -> np.ndarray:
        """The goal approached at ``reference_rate_deg_s`` per segment (a ramp from where the arm was when the
        goal changed): the servos can follow it, so neither the feed-forward nor the integral outruns them."""
        rate = math.radians(self.control.reference_rate_deg_s)
        if self._k_ref is None or rate <= 0.0:
            self._k_ref = k.copy() if rate > 0.0 else k_goal.copy()
        self._k_ref, reached = _ramp(np.ascontiguousarray(k_goal), self._k_ref, rate * dt_s)
        if self.control.tip_weight_filter_s > 0.0:  # whether the goal is held: the tip-weight mode's gate
            self._goal_held = reached and self._k_goal is not None and np.array_equal(k_goal, self._k_goal)
            self._k_goal = k_goal.copy()
        return self._k_ref

    def feed_forward(self, k_d: np.ndarray) -> np.ndarray:
        """Nominal command for the goal: geometric length change minus the nominal tendon stretch."""
        kd = k_d.reshape(-1)
        geometric = self._a @ kd
        moment = self._stiffness * kd
        weight = self.tip_weight_N + self._tip_weight_p
        if weight or self.tip_load_N.any():
            load = self.tip_load_N + weight * self.gravity
            if np.any(load):
                _, jac = self.geometry.tip_position_and_jacobian_kappa(k_d)
                moment -= jac.T @ load
        return _less_stretch(geometric, self._pinv_at @ moment, self.geometry.tendons_per_segment,
                             self.model.tendon_stiffness_N_per_m)

    def _weight_bend(self, k_d: np.ndarray) -> np.ndarray:
        """``p = K_lock^-1 J_tip(k_d)^T g`` (2n,), recomputed only when ``k_d`` or the gravity has moved by more than
        ``WEIGHT_BEND_STALE`` (it follows the slow posture, not the IMU noise)."""
        key = self._weight_bend_key
        if (key is None or float(np.max(np.abs(key[0] - k_d))) > WEIGHT_BEND_STALE
                or float(np.max(np.abs(key[1] - self.gravity))) > WEIGHT_BEND_STALE):
            _, jac = self.geometry.tip_position_and_jacobian_kappa(k_d)
            self._weight_bend_p = np.linalg.solve(self._locked_stiffness, jac.T @ self.gravity)
            self._weight_bend_key = (k_d.copy(), self.gravity.copy())
        return self._weight_bend_p

    def _tip_weight(self, k_d: np.ndarray, held: bool, error: np.ndarray, dt_s: float) -> None:
        """A weight ``w`` at the tip bends the arm, its tendons held, along ``p = K_lock^-1 J_tip^T g`` (rad per
        N; ``K_lock = K + k_t A^T A``, the nominal bending and tendon stiffness): ``error = -p w``. So
        ``u = -p . error / p . p`` is the tip weight the command does not yet hold.

        The mode answers a load that changes while the goal is held: it engages when the goal has been held for
        ``tip_weight_after_s`` and the error along ``p`` passes ``tip_weight_engage_deg``. Engaged, outside the
        dead band, the feed-forward holds ``tip_weight_N + tip_weight_gain u`` and the integral follows ``u``
        with the time constant ``tip_weight_filter_s`` (not while a limit cuts a tendon: anti-windup). It lets
        go, keeping ``tip_weight_N``, once the error has stayed in the dead band for ``tip_weight_calm_s``, after
        ``tip_weight_engaged_max_s`` at most (then not again until the error has been back inside the engaging
        level), or when the goal moves: a lasting error that is no weight is the integral ``I``'s."""
        c = self.control
        self._goal_held_s = self._goal_held_s + dt_s if held else 0.0
        p = self._weight_bend(k_d)
        norm = math.sqrt(float(p @ p))
        self._tip_weight_p = 0.0
        if norm < 1e-6 or not held:  # (gravity along a straight arm: a tip weight bends nothing)
            self._tip_weight_engaged_s = None
            self._tip_weight_armed = True
            return
        along = float(p @ error) / norm  # rad of curvature along the weight's bend
        band = math.radians(c.tip_weight_deadband_deg)
        clear = abs(along) > math.radians(c.tip_weight_engage_deg)
        engaged = self._tip_weight_engaged_s
        if engaged is None:
            # Re-armed once the error is back inside the engaging level (after a let-go at the time limit).
            self._tip_weight_armed = self._tip_weight_armed or not clear
            if self._goal_held_s < c.tip_weight_after_s or not clear or not self._tip_weight_armed:
                return
            engaged = 0.0
            self._tip_weight_calm_s = 0.0
        self._tip_weight_engaged_s = engaged + dt_s
        self._tip_weight_calm_s = self._tip_weight_calm_s + dt_s if abs(along) <= band else 0.0
        if self._tip_weight_calm_s >= c.tip_weight_calm_s or engaged >= c.tip_weight_engaged_max_s:
            self._tip_weight_engaged_s = None
            self._tip_weight_armed = engaged < c.tip_weight_engaged_max_s
            return
        if abs(along) <= band:
            return
        unheld_N = -math.copysign(abs(along) - band, along) / norm
        self._tip_weight_p = c.tip_weight_gain * unheld_N
        if np.any(self.saturated):
            return
        weight = self.tip_weight_N + dt_s / c.tip_weight_filter_s * unheld_N
        self.tip_weight_N = min(max(weight, -c.tip_weight_max_N), c.tip_weight_max_N)

    def update(self, q, q_d, l_cmd, tensions_N, dt_s):
        c = self.control
        k = to_kappa(q)
        k_d = self._reference(to_kappa(q_d), k, dt_s)
        error = (k_d - k).reshape(-1)
        if c.tip_weight_filter_s > 0.0:  # its input is the raw error: its integral filters the IMU noise itself
            self._tip_weight(k_d, self._goal_held, error, dt_s)
        if self._error_f is None:
            self._error_f, self._error_prev, self._rate_f = (np.empty_like(error) for _ in range(3))
            started = False
        else:
            started = True
        saturated = self.saturated.reshape(self.geometry.n_segments, -1).any(axis=1)
        pid = _pid_step(error, k_d, self._error_f, self._error_prev, self._rate_f, self._integral_k, started,
                        saturated, dt_s, c.error_filter_s, math.radians(c.error_bypass_deg),
                        math.radians(c.integral_deadband_deg), math.radians(c.integral_zone_deg), c.ki_per_s, c.kp,
                        c.kd_s, self._integral_limit_k)
        command = self.feed_forward(k_d) + self._a @ pid
        # Pretension shifting: shorten a segment's tendons together until its least-loaded one carries
        # the target; lengthen them together if its most-loaded one nears tau_max.
        n_t = self.geometry.tendons_per_segment
        t = np.ascontiguousarray(tensions_N, dtype=float).reshape(-1, n_t)
        target_N = c.pretension_N + self.extra_pretension_N + self.carry_pretension_N
        _shift_common(self._common_m, t, target_N, c.pretension_gain_m_per_N_s * dt_s, self.limits.tau_warn_N,
                      self.limits.travel_max_m)
        pattern = np.minimum(t, np.roll(t, n_t // 2, axis=1)) if self._least else t
        self._balance_m += c.pretension_gain_m_per_N_s * dt_s * (pattern @ self._balance.T)
        clip(self._balance_m, -self.limits.travel_max_m, self.limits.travel_max_m, out=self._balance_m)
        return command - np.repeat(self._common_m, n_t) + self._balance_m.reshape(-1)


@njit(cache=True)
def _pid_step(error: np.ndarray, k_d: np.ndarray, error_f: np.ndarray, error_prev: np.ndarray, rate_f: np.ndarray,
              integral: np.ndarray, started: bool, saturated: np.ndarray, dt_s: float, filter_s: float,
              bypass_rad: float, deadband_rad: float, zone_rad: float, ki_per_s: float, kp: float, kd_s: float,
              integral_limit: float) -> np.ndarray:
    """The improved law's feedback on the curvature error ``error`` (2n,) toward the reference ``k_d`` (n, 2):
    ``kp e_f + kd_s rate + I`` (2n,), its states (``error_f``, ``error_prev``, ``rate_f``: the filtered error, its
    last value and its filtered rate; ``integral``) updated in place, ``started`` False on the first cycle after
    a reset (the states are then set from this cycle). ``saturated`` (n,): the segments a limit cut last cycle.
    Compiled (numba, cached next to this file); numpy's bits (``row_norms``, ``clip``: NaN passes through)."""
    n = k_d.shape[0]
    # Low-pass the error (IMU noise would otherwise shake the arm through the P term), and integrate only
    # outside a small band: inside it, the arm's stiction holds it and integrating noise makes it hunt.
    if not started or filter_s <= 0.0:
        error_f[:] = error
    else:
        gain = dt_s / (filter_s + dt_s)
        for j in range(2 * n):
            error_f[j] += gain * (error[j] - error_f[j])
        if bypass_rad > 0.0:
            for i in range(n):
                ex, ey = error[2 * i] - error_f[2 * i], error[2 * i + 1] - error_f[2 * i + 1]
                if math.sqrt(ex * ex + ey * ey) > bypass_rad:
                    error_f[2 * i], error_f[2 * i + 1] = error[2 * i], error[2 * i + 1]
    twenty_deg = math.radians(20.0)
    for i in range(n):
        # The dead band shrinks for a gently bent segment (theta_d below 20 deg): there a curvature error is a
        # large phi error, and such a segment carries little tendon load, so little stiction to hunt on. Down to
        # a tenth at 2 deg and below: at theta_d = 5 deg a quarter of the band (0.04 deg) still held the PCC
        # twin's arm stuck 0.06-0.11 deg off, 0.74 deg of phi (docs/EXPERIMENTS.md).
        theta_d = math.sqrt(k_d[i, 0] * k_d[i, 0] + k_d[i, 1] * k_d[i, 1])
        band = deadband_rad * clip_float(theta_d / twenty_deg, 0.1, 1.0)
        ex, ey = error_f[2 * i], error_f[2 * i + 1]
        seg_err = math.sqrt(ex * ex + ey * ey)
        # The integrator's input saturates at integral_zone: a large error (the servos still slewing to a new
        # goal) is the feed-forward's and the P term's job, and integrating all of it would wind up and
        # overshoot; a lasting one (a payload) is still integrated away, at a bounded rate. Anti-windup on
        # saturation: a segment whose tendons a limit cut last cycle integrates no further.
        scale = 0.0 if saturated[i] else clip_float(seg_err - band, 0.0, zone_rad) / at_least(seg_err, 1e-12)
        integral[2 * i] += ki_per_s * dt_s * ex * scale
        integral[2 * i + 1] += ki_per_s * dt_s * ey * scale
        # Anti-windup: bound each segment's integral curvature vector.
        norm = math.sqrt(integral[2 * i] * integral[2 * i] + integral[2 * i + 1] * integral[2 * i + 1])
        if norm > integral_limit:
            integral[2 * i] *= integral_limit / norm
            integral[2 * i + 1] *= integral_limit / norm
    # Derivative of the (filtered) error: a segment that breaks away from stiction and slides is braked before
    # it overshoots (stick-slip jumps otherwise reach (1 - kinetic ratio) x the dead band). The rate is
    # low-passed again (same time constant): a slide lasts a few hundred ms, IMU noise does not.
    out = np.empty(2 * n)
    gain = dt_s / (filter_s + dt_s)
    for j in range(2 * n):
        rate_now = (error_f[j] - (error_prev[j] if started else error_f[j])) / dt_s
        error_prev[j] = error_f[j]
        if not started or filter_s <= 0.0:
            rate_f[j] = rate_now
        else:
            rate_f[j] += gain * (rate_now - rate_f[j])
        out[j] = kp * error_f[j] + kd_s * rate_f[j] + integral[j]
    return out


@njit(cache=True)
def _less_stretch(geometric: np.ndarray, tau: np.ndarray, n_t: int, tendon_stiffness: float) -> np.ndarray:
    """The feed-forward's lengths: ``geometric`` less each tendon's stretch under ``tau`` (N), every segment's
    tensions first raised together until none pulls below 0 (a tendon cannot push)."""
    out = np.empty_like(geometric)
    for i in range(tau.shape[0] // n_t):
        least = tau[i * n_t]
        for j in range(1, n_t):
            least = minimum(least, tau[i * n_t + j])
        least = minimum(least, 0.0)
        for j in range(i * n_t, (i + 1) * n_t):
            out[j] = geometric[j] - (tau[j] - least) / tendon_stiffness
    return out


@njit(cache=True)
def _ramp(k_goal: np.ndarray, k_ref: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """``k_ref`` (n, 2) moved toward ``k_goal`` by at most ``limit`` per segment (its curvature vector's norm),
    and whether every segment has reached it. NaN passes through (a NaN step is taken whole)."""
    out = np.empty_like(k_ref)
    reached = True
    for i in range(k_ref.shape[0]):
        sx, sy = k_goal[i, 0] - k_ref[i, 0], k_goal[i, 1] - k_ref[i, 1]
        norm = math.sqrt(sx * sx + sy * sy)
        scale = limit / at_least(norm, 1e-12) if norm > limit else 1.0
        reached = reached and norm <= limit
        out[i, 0], out[i, 1] = k_ref[i, 0] + sx * scale, k_ref[i, 1] + sy * scale
    return out, reached


@njit(cache=True)
def _shift_common(common: np.ndarray, tensions: np.ndarray, target: np.ndarray, step_per_N: float, tau_warn: float,
                  travel_max: float) -> None:
    """The pretension shift of each segment's common mode (in place): by ``step_per_N`` per newton its
    least-loaded tendon is short of ``target``, or back by twice ``step_per_N`` (1 N's worth) while its
    most-loaded one is above ``tau_warn``; within +-``travel_max``. ``tensions`` (n, n_t)."""
    for i in range(tensions.shape[0]):
        least = most = tensions[i, 0]
        for j in range(1, tensions.shape[1]):
            least = minimum(least, tensions[i, j])
            most = maximum(most, tensions[i, j])
        shift = -abs(step_per_N * 2.0) if most > tau_warn else step_per_N * (target[i] - least)
        common[i] = clip_float(common[i] + shift, -travel_max, travel_max)


CONTROLLERS = {"paper": PaperController, "improved": ImprovedController}


def make_controller(name: str, geometry: ArmGeometry, control: ControlConfig, model: NominalModelConfig,
                    limits: LimitsConfig) -> Controller:
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}: choose {', '.join(CONTROLLERS)}") from None
    return cls(geometry, control, model, limits)


def degrees_to_q(phi_deg, theta_deg) -> np.ndarray:
    """(n, 2) configuration in radians from degree lists; signed theta allowed (see canonical)."""
    return np.stack([np.radians(phi_deg), np.radians(theta_deg)], axis=1).astype(float)


__all__ = ["CONTROLLERS", "Controller", "ImprovedController", "PaperController", "degrees_to_q",
           "make_controller", "wrap_angle"]
