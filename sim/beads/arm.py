"""The bead-chain arm in water, stepped in MuJoCo: the twin's second mechanics model.

Same interface as ``sim.mechanics.ArmMechanics`` as the twin uses it: ``rest_length_m``,
``advance(dt_s, free_length_m, time_s)`` (each tendon's drive length: rest length plus servo payout),
``tensions_N()`` (at the drive: what the load cells read), ``set_tip_payload``, ``add_point_force``,
``clear_point_forces``, ``break_tendon``; truth: ``q``, ``k``, ``tip_rotations()``, ``tip_xyz()``,
``backbone_m()``.

Per MuJoCo step (``mj_step1``, loads, ``mj_step2``; implicitfast, so joint damping is implicit; the last
period's closing ``mj_step1`` serves the next period's first step when nothing changed in between):

- weight minus buoyancy of every link, ``(m_dry - rho_w V) g``, and of the payload, at its centre; MuJoCo's
  own gravity is off, so the added mass in the links (``sim.beads.arm_model``) weighs nothing;
- Morison drag per link from its velocity (``sim.beads.hydro``), in ``xfrc_applied``;
- point pushes active at the step's time, on the link at their arc length;
- tendons: paths through a site on every link (``sim.beads.tendons``: the geometry of MuJoCo's spatial
  tendons, computed in numpy in joint space, applied as generalised forces ``qfrc_applied``), each pulled only
  (a slack tendon carries nothing): two springs in series, the drive train and the line inside the arm, with
  the bead friction between them (``sim.beads.capstan``), its node slid each step to the capstan band
  whichever end, drive or arm, moves the line; the arm feels the arm-side tension, the load cell reads the
  drive side; a broken tendon carries nothing.

Example::

    arm = BeadArm(BeadArmParams())
    for step in range(100):
        arm.advance(0.01, arm.rest_length_m, step * 0.01)
    arm.q  # (3, 2): standing up, the arm stays straight
"""

from __future__ import annotations

import dataclasses
import logging
import math

import mujoco
import numpy as np

from sim.beads.arm_model import arm_design
from sim.beads.capstan import CapstanBand
from sim.beads.hydro import MorisonDrag
from sim.beads.mjcf import build_mjcf
from sim.beads.params import BeadArmParams
from sim.beads.statics import PointLoads, solve_statics
from sim.beads.tendons import ChordTendons, SiteTendons
from sim.beads.truth import relative_configuration

__all__ = ["BeadArm", "PointPush"]

log = logging.getLogger(__name__)

# Added mass coefficient of a sphere (potential flow; DNV-RP-C205): the payload carries half its volume of water.
_SPHERE_ADDED_MASS = 0.5
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
DIVERGED_SUBSTEPS = 16
"""A period whose integration diverges is taken again at up to this many times finer steps (``advance``)."""
DIVERGED_HINGE_RAD = math.pi
DIVERGED_LOG_S = 10.0
"""A divergence is logged at most once per this much simulated time, with the count so far."""
"""A hinge turned this far has diverged: beads would pass through each other (NaN fails the test too)."""


class PointPush:
    """A force (base frame, N) at arc length ``s_m``, on link ``link`` at ``local_z_m`` above its node, for
    ``t0_s <= t < t1_s``."""

    __slots__ = ("s_m", "link", "local_z_m", "force_N", "t0_s", "t1_s")

    def __init__(self, s_m: float, link: int, local_z_m: float, force_N: np.ndarray, t0_s: float, t1_s: float):
        self.s_m = s_m
        self.link = link
        self.local_z_m = local_z_m
        self.force_N = force_N
        self.t0_s = t0_s
        self.t1_s = t1_s


class BeadArm:
    """The arm's MuJoCo model and state. Units: SI; base frame = MuJoCo world frame, backbone along +z."""

    def __init__(self, params: BeadArmParams | None = None):
        self.params = p = params or BeadArmParams()
        design, layout = arm_design(p)
        self.layout = layout
        self.design = design  # build_mjcf(design) has MuJoCo's own spatial tendons too, for checks
        self.xml = build_mjcf(dataclasses.replace(design, spatial_tendons=False), name="bead_arm")
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        model, data = self.model, self.data
        self.n = p.segments
        self.n_t = p.tendons_per_segment
        self.n_links = layout.link_lengths_m.size
        self.segment_length_m = np.asarray(p.segment_length_m, dtype=float)
        self._first = model.body("link0").id
        self._links = np.arange(self._first, self._first + self.n_links)
        self._link_slice = slice(self._first, self._first + self.n_links)
        self._payload = model.body("payload").id
        self._last_length = float(layout.link_lengths_m[-1])
        mujoco.mj_forward(model, data)
        self._h = model.opt.timestep
        self._state = np.empty(mujoco.mj_stateSize(model, _STATE))
        self.divergences = 0
        """Periods whose integration diverged even at the finest step (``advance``)."""
        self._divergence_told_s = -math.inf

        water = p.water_density_kg_m3 if p.with_water else 0.0
        self._water = water
        self._g = p.gravity_m_s2 * np.asarray(p.gravity_dir_base, dtype=float)
        self._link_weight = (layout.dry_mass_kg - water * layout.volume_m3)[:, None] * self._g
        self._drag = MorisonDrag(layout.link_lengths_m, p.bead_width_m, water, p.drag_coefficient_transverse,
                                 p.drag_coefficient_axial) if p.with_water else None
        self._payload_weight = np.zeros(3)
        self._payload_wet_kg = 0.0
        self._dry_wet_kg = layout.dry_mass_kg - water * layout.volume_m3
        self._kt = p.tendon_stiffness_N_per_m
        n_tendons = len(design.tendons)
        k_arm, k_drive = p.tendon_spring_split_N_per_m()
        self._capstan = CapstanBand(p.tendon_friction_coefficient, np.repeat(k_arm, p.tendons_per_segment),
                                    np.repeat(k_drive, p.tendons_per_segment))
        self.chords = ChordTendons(model, design.tendons, layout.link_lengths_m)
        self.sites = SiteTendons(model, [[model.site(f"t{i}_{link + 1}").id for link, _ in path.sites]
                                         for i, path in enumerate(design.tendons)])
        # Each bead's eyelet (not each link's site) adds its misalignment: a link stands for several beads.
        beads_per_link = p.beads_per_segment / p.links_per_segment
        self._eyelet_wrap = (self.sites.site_count - 1) * beads_per_link * p.eyelet_wrap_rad
        self._arm_N = np.zeros(n_tendons)
        self._drive_N = np.zeros(n_tendons)
        self.intact = np.ones(n_tendons)
        self._kt_intact = self._kt * self.intact
        self.pushes: list[PointPush] = []
        self._fresh = True  # data holds mj_step1 of the current state (mj_forward above)
        self._pushed = False  # a push wrote link moments into xfrc_applied
        # Views into MuJoCo's buffers (they live as long as ``data``): read and written in place each step.
        self._qpos = data.qpos
        self._qfrc = data.qfrc_applied
        self._site_xpos = data.site_xpos
        self._link_xfrc = data.xfrc_applied[self._link_slice]
        self._link_force = self._link_xfrc[:, :3]
        self._link_velocity = data.sensordata.reshape(-1, 3)  # framelinvel of each link's centre (sim.beads.mjcf)
        self._link_axis = data.xmat[self._link_slice][:, 2::3]
        self._measure_tendons()
        self.rest_length_m = self._length_m.copy()
        """Tendon path lengths of the straight arm (n*n_t,), m: the drive lengths at zero payout."""
        self.free_length_m = self.rest_length_m.copy()
        self._node_m = self.rest_length_m.copy()  # each tendon's friction node (sim.beads.capstan)

    # -- tendons -------------------------------------------------------------------------------------
    def _measure_tendons(self) -> None:
        """Path lengths (m) and wraps (rad) of every tendon from the site positions (fresh kinematics): the
        chords between consecutive sites, and the turning between consecutive chords plus each eyelet's
        misalignment."""
        self.chords.update(self._qpos)
        self.sites.update(self._site_xpos)
        self._length_m = self.chords.length_m
        self._wrap_rad = self.sites.wrap_rad() + self._eyelet_wrap
        self._grip = self._capstan.grip(self._wrap_rad)

    def tendon_wrap_rad(self) -> np.ndarray:
        """Total wrap angle of each tendon on the beads (n_tendons,), rad, at the end of the last period."""
        return self._wrap_rad.copy()

    def tendon_length_m(self) -> np.ndarray:
        """Path length of each tendon (n_tendons,), m, at the end of the last period."""
        return self._length_m.copy()

    # -- loads ----------------------------------------------------------------------------------------
    def set_tip_payload(self, mass_kg: float) -> None:
        """Hang ``mass_kg`` of steel (``payload_density_kg_m3``) at the tip: its weight minus buoyancy acts
        along gravity, its mass and entrained water (a sphere's) move with the last link. 0 removes it."""
        if not math.isfinite(mass_kg) or mass_kg < 0.0:
            raise ValueError(f"mass_kg must be >= 0, got {mass_kg!r}")
        p = self.params
        volume = mass_kg / p.payload_density_kg_m3
        inertial = mass_kg + _SPHERE_ADDED_MASS * self._water * volume
        radius = (3.0 * volume / (4.0 * math.pi)) ** (1.0 / 3.0)
        self.model.body_mass[self._payload] = inertial
        self.model.body_inertia[self._payload] = 0.4 * inertial * radius**2
        self._payload_wet_kg = mass_kg - self._water * volume
        self._payload_weight = self._payload_wet_kg * self._g
        self._fresh = False  # the mass matrix changed: the next step starts with mj_step1

    def set_gravity_dir(self, gravity_dir_base) -> None:
        """Gravity along the unit ``gravity_dir_base`` (base frame) from now on, the vehicle tilted: every link's
        weight less buoyancy and the payload's turn with it."""
        self._g = self.params.gravity_m_s2 * np.asarray(gravity_dir_base, dtype=float)
        self._link_weight = self._dry_wet_kg[:, None] * self._g
        self._payload_weight = self._payload_wet_kg * self._g

    def add_point_force(self, s_m: float, force_xyz_N, t0_s: float, t1_s: float) -> None:
        """Push with ``force_xyz_N`` (base frame) at arc length ``s_m`` from the base during ``[t0_s, t1_s)``."""
        total = float(self.segment_length_m.sum())
        if not 0.0 <= s_m <= total:
            raise ValueError(f"s_m must lie on the arm [0, {total:g}] m, got {s_m!r}")
        if not t1_s > t0_s:
            raise ValueError(f"t1_s must be after t0_s, got [{t0_s}, {t1_s})")
        starts = self.layout.link_start_m
        link = min(int(np.searchsorted(starts, s_m, side="right")) - 1, self.n_links - 1)
        force = np.asarray(force_xyz_N, dtype=float).reshape(3)
        self.pushes.append(PointPush(float(s_m), link, float(s_m - starts[link]), force, float(t0_s), float(t1_s)))

    def clear_point_forces(self) -> None:
        """Remove every point push."""
        self.pushes.clear()

    def break_tendon(self, tendon: int, broken: bool = True) -> None:
        """Cut (``broken=False``: repair) tendon ``i * n_t + j``: it carries no tension while cut."""
        if not 0 <= tendon < self.intact.size:
            raise ValueError(f"tendon must be 0..{self.intact.size - 1}, got {tendon!r}")
        self.intact[tendon] = 0.0 if broken else 1.0
        self._kt_intact = self._kt * self.intact
        self._drive_N[tendon] *= self.intact[tendon]
        self._arm_N[tendon] *= self.intact[tendon]
        if not broken:  # a mended tendon starts without friction memory
            self._node_m[tendon] = self._capstan.balanced_node(self._length_m, self.free_length_m)[tendon]

    def _apply_loads(self, time_s: float, tension_N: np.ndarray) -> None:
        """Fill ``qfrc_applied`` (the tendons' arm-side tensions ``tension_N``) and ``xfrc_applied`` (weight,
        drag, pushes) from the state after ``mj_step1`` (poses and the links' velocity sensors fresh)."""
        self._qfrc[:] = self.chords.generalised_force(tension_N)
        force = self._link_force
        if self._drag is not None:
            self._drag.forces(self._link_velocity, self._link_axis, out=force, plus=self._link_weight)
        else:
            force[:] = self._link_weight
        data = self.data
        data.xfrc_applied[self._payload, :3] = self._payload_weight
        if self._pushed:
            self._link_xfrc[:, 3:] = 0.0
            self._pushed = False
        for push in self.pushes:
            if push.t0_s <= time_s < push.t1_s:
                b = self._first + push.link
                rot = data.xmat[b].reshape(3, 3)
                at = data.xpos[b] + rot[:, 2] * push.local_z_m
                data.xfrc_applied[b, :3] += push.force_N
                data.xfrc_applied[b, 3:] += np.cross(at - data.xipos[b], push.force_N)
                self._pushed = True

    # -- time -----------------------------------------------------------------------------------------
    def _tendon_tensions(self, path_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Slide each friction node to the band at path lengths ``path_m`` and the present drive lengths;
        ``(T_arm, T_drive)`` (n,), N, broken tendons 0."""
        self._node_m, arm, drive = self._capstan.slide_tensions(self._node_m, path_m, self.free_length_m, self._grip)
        return arm * self.intact, drive * self.intact

    def advance(self, dt_s: float, free_length_m, time_s: float) -> None:
        """Move the arm over ``dt_s`` with drive lengths ``free_length_m`` (n*n_t,), m; ``time_s`` is the time
        at the start (for the pushes' windows). Substeps of at most ``timestep_s``.

        Should MuJoCo's integration diverge (it then warns of a bad acceleration and resets its state to the
        straight arm; or a hinge has turned past ``DIVERGED_HINGE_RAD``, or a value is not finite), the period
        is taken again from the state before it with a quarter of the step, down to ``DIVERGED_SUBSTEPS`` times
        finer. If it still diverges, the arm is left as it was before the period with its motion stopped
        (velocities zeroed), an error is logged with the time (at most once per ``DIVERGED_LOG_S``), and
        ``divergences`` counts it: a run goes on, and says so, rather than restarting from the straight arm
        unseen."""
        model, data = self.model, self.data
        self.free_length_m[:] = free_length_m
        n_sub = max(1, math.ceil(dt_s / self.params.timestep_s - 1e-9))
        warning = data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        before = warning.number
        mujoco.mj_getState(model, data, self._state, _STATE)
        node = self._node_m.copy()
        finest = n_sub * DIVERGED_SUBSTEPS
        while True:
            self._integrate(dt_s, n_sub, time_s)
            if warning.number == before and float(np.max(np.abs(self._qpos))) < DIVERGED_HINGE_RAD:
                return
            mujoco.mj_setState(model, data, self._state, _STATE)
            self._node_m[:] = node
            self._fresh = False
            warning.number = before
            if n_sub >= finest:
                break
            n_sub *= 4
        self.divergences += 1
        if time_s >= self._divergence_told_s + DIVERGED_LOG_S:
            log.error("the bead twin's MuJoCo integration diverged at t = %.3f s even at %.3g ms steps (max joint "
                      "speed %.3g rad/s before it): the arm is stopped where it was (%d periods so far)", time_s,
                      dt_s / n_sub * 1e3, float(np.abs(data.qvel).max()), self.divergences)
            self._divergence_told_s = time_s
        data.qvel[:] = 0.0
        self._close_period()

    def _integrate(self, dt_s: float, n_sub: int, time_s: float) -> None:
        model, data = self.model, self.data
        h = dt_s / n_sub
        if h != self._h:
            model.opt.timestep = self._h = h
        # The capstan band's wraps from the tendons as the last period left them; the friction nodes slide
        # at every step, before its loads (the arm never feels a tension outside the band).
        chords = self.chords
        for sub in range(n_sub):
            if not self._fresh:
                mujoco.mj_step1(model, data)
                chords.update(self._qpos)
            self._fresh = False
            arm, _ = self._tendon_tensions(chords.length_m)
            self._apply_loads(time_s + sub * h, arm)
            mujoco.mj_step2(model, data)
        self._close_period()

    def _close_period(self) -> None:
        """Poses and tendon paths at the end of the period, for the readings and the next band; mj_step1
        (kinematics and all) so that the next period's first step need not repeat it."""
        mujoco.mj_step1(self.model, self.data)
        self._fresh = True
        self._measure_tendons()
        self._arm_N, self._drive_N = self._tendon_tensions(self._length_m)

    def settle(self, free_length_m=None, time_s: float = 0.0) -> None:
        """Put the arm at rest in its static equilibrium at drive lengths ``free_length_m`` (default: as they
        are) under its weight and buoyancy, payload, pushes active at ``time_s`` and tendons (frictionless:
        at rest the capstan band leaves the tension anywhere inside it). Newton on the same MuJoCo model
        (``sim.beads.statics``); velocities zeroed. Raises ``RuntimeError`` if it does not converge."""
        model, data = self.model, self.data
        if free_length_m is not None:
            self.free_length_m[:] = free_length_m
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        bodies = [self._links, [self._payload]]
        points = [np.stack([np.zeros(self.n_links), np.zeros(self.n_links), 0.5 * self.layout.link_lengths_m], axis=1),
                  np.zeros((1, 3))]
        forces = [self._link_weight, self._payload_weight[None, :]]
        for push in self.pushes:
            if push.t0_s <= time_s < push.t1_s:
                bodies.append([self._first + push.link])
                points.append(np.array([[0.0, 0.0, push.local_z_m]]))
                forces.append(push.force_N[None, :])
        force = np.concatenate(forces)
        loads = PointLoads(np.concatenate(bodies).astype(int), np.concatenate(points), force, np.zeros_like(force))
        kt = self._kt * self.intact

        def tendons(m, d):
            self.chords.update(d.qpos)
            stretch = self.chords.length_m - self.free_length_m
            tension = kt * np.maximum(stretch, 0.0)
            jac = self.chords.jacobian()
            taut = kt * (stretch > 0.0)
            return -np.einsum("tj,t->j", jac, tension), -np.einsum("ti,t,tj->ij", jac, taut, jac)

        result = solve_statics(model, data, loads, q0=data.qpos.copy(), extra=tendons)
        if not result.success:
            raise RuntimeError(f"bead arm statics: {result.reason} (residual {result.residual_Nm:.3g} N m)")
        mujoco.mj_forward(model, data)
        self._fresh = True
        self._measure_tendons()
        # At rest without friction both sides carry the same tension: the node where the springs balance.
        self._node_m = self._capstan.balanced_node(self._length_m, self.free_length_m)
        self._arm_N, self._drive_N = self._capstan.tensions(self._node_m, self._length_m, self.free_length_m)
        self._arm_N *= self.intact
        self._drive_N *= self.intact

    # -- readings and truth ---------------------------------------------------------------------------
    def tensions_N(self) -> np.ndarray:
        """Tension at each drive (n*n_t,), N: what the load cells read."""
        return self._drive_N.copy()

    def arm_tensions_N(self) -> np.ndarray:
        """Tension each tendon puts on the arm (n*n_t,), N (differs from the drive's by the bead friction)."""
        return self._arm_N.copy()

    def tip_rotations(self) -> np.ndarray:
        """Orientation of each segment's tip (IMU holster) link in the base frame (n, 3, 3)."""
        return self.data.xmat[self._first + self.layout.holster_links].reshape(-1, 3, 3).copy()

    @property
    def q(self) -> np.ndarray:
        """True configuration (n, 2): (phi, theta) of each segment's relative tip orientation, canonical."""
        return relative_configuration(self.tip_rotations())

    @property
    def k(self) -> np.ndarray:
        """Curvature vectors (n, 2), ``theta (cos phi, sin phi)`` of ``q``."""
        q = self.q
        return q[:, 1:2] * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], axis=1)

    def segment_frames(self) -> np.ndarray:
        """True frames ``T_0^i`` (n+1, 4, 4): the base, then each segment's tip (its holster link's
        orientation, at that link's far end)."""
        data = self.data
        holster = self._first + self.layout.holster_links
        rot = data.xmat[holster].reshape(-1, 3, 3)
        lengths = self.layout.link_lengths_m[self.layout.holster_links]
        frames = np.tile(np.eye(4), (self.n + 1, 1, 1))
        frames[1:, :3, :3] = rot
        frames[1:, :3, 3] = data.xpos[holster] + rot[:, :, 2] * lengths[:, None]
        return frames

    def backbone_m(self) -> np.ndarray:
        """Every link node and the tip (n_links + 1, 3), m, base frame."""
        data = self.data
        nodes = np.empty((self.n_links + 1, 3))
        nodes[:-1] = data.xpos[self._links]
        nodes[-1] = self.tip_xyz()
        return nodes

    def tip_xyz(self) -> np.ndarray:
        """The tip: the far end of the last link (3,), m, base frame."""
        b = self._links[-1]
        return self.data.xpos[b] + self.data.xmat[b].reshape(3, 3)[:, 2] * self._last_length

    def node_arc_lengths_m(self) -> np.ndarray:
        """Arc lengths of the points ``backbone_m`` returns (n_links + 1,), m."""
        return np.concatenate([self.layout.link_start_m, [float(self.segment_length_m.sum())]])
