"""PCC configuration from one IMU quaternion per segment tip (paper Section III-A; docs/DESIGN.md section 4).

Model. IMU k (at the tip of segment k) reports ``R_meas_k = R_wb R_0k(q) M_k``: ``R_wb`` the base
orientation in the IMU's world frame, ``R_0k(q)`` the orientation of frame {S_k} in the base frame and
``M_k`` the fixed mounting rotation of the IMU on its bead. Zeroing with the arm straight (``R_0k = I``)
gives ``M_k = R_wb^T R_meas_k(0)``; afterwards ``G_k = R_meas_k M_k^T = R_wb R_0k`` and each segment's
relative rotation is ``Rr_i = G_{i-1}^T G_i`` (with ``G_0 = R_wb``). For the quaternion ``(w, x, y, z)``
of ``Rr``:

    theta = 2 atan2(sqrt(x^2 + y^2), sqrt(w^2 + z^2))          (= arccos(Rr[2,2]), accurate near 0)
    k     = theta / (sin theta) * (Rr[0,2], Rr[1,2])           (the curvature vector, no division by 0)

with ``Rr[0,2] = 2(xz + wy)``, ``Rr[1,2] = 2(yz - wx)`` and ``sin theta = 2 sqrt(x^2+y^2) sqrt(w^2+z^2)``,
so ``phi = atan2(Rr[1,2], Rr[0,2])``. A twist of ``Rr`` about its z axis is not a PCC bend and is ignored.

Heading drift. A fused BNO055 drifts in heading: ``R_meas_k -> Rz(d_k) R_meas_k``. In ``Rr_i`` for i >= 2
a drift common to IMUs i-1 and i cancels exactly; the difference ``d_i - d_{i-1}`` does not (each BNO055
fuses on its own, so in practice it is small but non-zero). Segment 1 is measured against ``R_wb``: with a
fixed base its full drift ``d_1`` enters (a rotation of the base about world z, which is a tilt-free
heading error when the base is upright); with a base IMU only ``d_1 - d_base`` does. Re-zero to clear it.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from numba import njit

from pcc.geometry import ArmGeometry, from_kappa
from pcc.rotations import quaternion_conjugate, quaternion_multiply, rotation_to_quaternion

__all__ = ["EstimationError", "Estimator"]

_log = logging.getLogger(__name__)

# Above this many segments the vectorised numpy path is used; below, plain floats are faster.
_SCALAR_MAX_SEGMENTS = 6
# Below this ratio sqrt(x^2+y^2)/sqrt(w^2+z^2) the series of atan(u)/u is used (error < u^6/7 < 1e-28).
_SERIES_BELOW_U = 1e-4


class EstimationError(ValueError):
    """An input that must not become a configuration; the message names the sensor and the reason."""


@njit(cache=True)
def _mul(p: tuple, q: tuple) -> tuple[float, float, float, float]:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


@njit(cache=True)
def _conj_mul(p: tuple, q: tuple) -> tuple[float, float, float, float]:
    """``conj(p) * q``."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw + px * qx + py * qy + pz * qz,
        pw * qx - px * qw - py * qz + pz * qy,
        pw * qy + px * qz - py * qw - pz * qx,
        pw * qz - px * qy + py * qx - pz * qw,
    )


@njit(cache=True)
def _mul_conj(p: tuple, q: tuple) -> tuple[float, float, float, float]:
    """``p * conj(q)``."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw + px * qx + py * qy + pz * qz,
        -pw * qx + px * qw - py * qz + pz * qy,
        -pw * qy + px * qz + py * qw - pz * qx,
        -pw * qz - px * qy + py * qx + pz * qw,
    )


@njit(cache=True)
def _about_z(angle_rad: float) -> tuple[float, float, float, float]:
    """The quaternion of a turn by ``angle_rad`` about z."""
    half = 0.5 * angle_rad
    return (math.cos(half), 0.0, 0.0, math.sin(half))


@njit(cache=True)
def heading_of(q: tuple) -> float:
    """The heading (rad) of a sensor's x axis, from its sensor-to-world quaternion ``(w, x, y, z)``."""
    w, x, y, z = q
    return math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


@njit(cache=True)
def heading_corrected(q: tuple, a: float, b: float) -> tuple:
    """``q`` with a heading error ``a sin h + b cos h`` (rad, ``h`` its heading) taken out: turned back about
    the world's vertical."""
    h = heading_of(q)
    return _mul(_about_z(-(a * math.sin(h) + b * math.cos(h))), q)


@njit(cache=True)
def _curvature(rel: tuple) -> tuple[float, float, bool]:
    """Curvature vector of one relative rotation (unit quaternion) as derived in the module docstring, and False
    for a half-turn (no PCC bend: the vector is then zeros)."""
    w, x, y, z = rel
    m = math.sqrt(x * x + y * y)
    n = math.sqrt(w * w + z * z)
    if m < _SERIES_BELOW_U * n:
        u2 = (m / n) ** 2
        factor = 2.0 * (1.0 - u2 / 3.0 + u2 * u2 / 5.0) / (n * n)
    elif n > 0.0:
        factor = 2.0 * math.atan2(m, n) / (m * n)
    else:
        return 0.0, 0.0, False
    return factor * (x * z + w * y), factor * (y * z - w * x), True


def _kappa_of_relative(rel: tuple, index: int) -> tuple[float, float]:
    """:func:`_curvature`, or ``EstimationError`` for a half-turn."""
    kx, ky, bend = _curvature(rel)
    if not bend:
        raise EstimationError(f"segment {index + 1}: relative rotation is a half-turn, not a PCC bend")
    return kx, ky


@njit(cache=True)
def _unit(w: float, x: float, y: float, z: float, tolerance: float) -> tuple[int, float, tuple]:
    """A reading normalised: ``(0, norm, q)``; or what is wrong with it, ``1`` not finite, ``2`` all zeros,
    ``3`` its norm more than ``tolerance`` from 1 (``q`` is then the reading itself)."""
    norm_sq = w * w + x * x + y * y + z * z
    if not math.isfinite(norm_sq):
        return 1, norm_sq, (w, x, y, z)
    if norm_sq == 0.0:
        return 2, 0.0, (w, x, y, z)
    norm = math.sqrt(norm_sq)
    if abs(norm - 1.0) > tolerance:
        return 3, norm, (w, x, y, z)
    return 0, norm, (w / norm, x / norm, y / norm, z / norm)


@njit(cache=True)
def _estimate_compiled(raw: np.ndarray, tolerance: float, mounting: np.ndarray, previous: tuple,
                       heading_error: np.ndarray, correct: bool) -> tuple[np.ndarray, int]:
    """``Estimator.estimate_kappa`` of the readings ``raw`` (n, 4) against ``previous`` (the reference of segment
    1), compiled (numba): the same operations in the same order, so the same bits. Returns the curvature
    vectors (n, 2) and -1, or the index of the first reading the Python path must look at again (one it would
    refuse: not finite, zero, its norm off by more than ``tolerance``; or a half-turn), with zeros."""
    n = raw.shape[0]
    out = np.zeros((n, 2))
    measured = np.empty((n, 4))
    for i in range(n):
        refused, _, q = _unit(raw[i, 0], raw[i, 1], raw[i, 2], raw[i, 3], tolerance)
        if refused:
            return out, i
        if correct:
            q = heading_corrected(q, heading_error[i, 0], heading_error[i, 1])
        measured[i, 0], measured[i, 1], measured[i, 2], measured[i, 3] = q
    for i in range(n):
        current = _mul_conj((measured[i, 0], measured[i, 1], measured[i, 2], measured[i, 3]),
                            (mounting[i, 0], mounting[i, 1], mounting[i, 2], mounting[i, 3]))
        out[i, 0], out[i, 1], bend = _curvature(_conj_mul(previous, current))
        if not bend:
            return np.zeros((n, 2)), i
        previous = current
    return out, -1


class Estimator:
    """Turns one ``(w, x, y, z)`` quaternion per segment tip into a canonical configuration ``q``.

    ``base_quat_wxyz`` is the fixed orientation of the base in the IMUs' world frame (identity if None).
    If a base IMU is fitted, pass its quaternion to :meth:`zero` and :meth:`estimate` as
    ``base_imu_wxyz``; the base orientation then follows it. Until :meth:`zero` is called the IMUs are
    taken to be mounted aligned with the segment frames (``M_k = I``).

    Example: ``Estimator(ArmGeometry.paper()).estimate([[1, 0, 0, 0]] * 3)`` -> ``zeros((3, 2))``; an
    IMU 1 turned by 0.4 rad about the base y axis (quaternion ``(cos .2, 0, sin .2, 0)``) with IMUs 2 and 3
    turned with it gives ``q = [[0, 0.4], [0, 0], [0, 0]]``.
    """

    def __init__(
        self,
        geometry: ArmGeometry,
        base_quat_wxyz: Any = None,
        *,
        norm_tolerance: float = 0.05,
        mount_yaw_rad: Any = None,
        heading_offset_max_rad: float = math.radians(10.0),
        heading_spread_max_rad: float = math.radians(2.0),
    ) -> None:
        self._geometry = geometry
        self._n = geometry.n_segments
        if not 0.0 < norm_tolerance < 1.0:
            raise ValueError(f"norm_tolerance must be in (0, 1), got {norm_tolerance}")
        self._norm_tolerance = float(norm_tolerance)
        if base_quat_wxyz is None:
            self._base = (1.0, 0.0, 0.0, 0.0)
        else:
            self._base = self._validated([base_quat_wxyz], names=["base orientation"])[0]
        self._mounting = [(1.0, 0.0, 0.0, 0.0)] * self._n
        self._mounting_array: tuple = (None, None)  # (the list it was made from, the (n, 4) array)
        self._base_mounting: tuple | None = None
        self._base_raw: tuple | None = None
        self._zeroed = False
        self._zero_tips: list | None = None
        self.heading_error = np.zeros((self._n, 2))
        """Per tip IMU ``(a, b)`` (rad): its heading reads ``a sin h + b cos h`` too far, ``h`` the sensor's
        heading (a one-cycle compass error, fitted by ``topside calibrate``); taken out of every reading."""
        self.base_heading_error = np.zeros(2)
        """The base IMU's ``(a, b)``, the same way (its heading moves only as the vehicle turns or the fused heading
        drifts, and then its error moves every estimate; fitted by ``topside calibrate``'s compass swing)."""
        self._base_cache: tuple | None = None
        self.k_zero = np.zeros((self._n, 2))
        """The configuration the arm was taken to be in when zeroed (curvature vectors, (n, 2))."""
        if mount_yaw_rad is None:
            self._mount_yaw: np.ndarray | None = None
        else:
            yaw = np.broadcast_to(np.asarray(mount_yaw_rad, dtype=float), (self._n,)).copy()
            if not np.all(np.isfinite(yaw)):
                raise ValueError(f"mount_yaw_rad must be finite, got {yaw.tolist()}")
            self._mount_yaw = yaw
        if not heading_offset_max_rad >= 0.0:
            raise ValueError(f"heading_offset_max_rad must be >= 0, got {heading_offset_max_rad}")
        self._heading_offset_max = float(heading_offset_max_rad)
        if not heading_spread_max_rad >= 0.0:
            raise ValueError(f"heading_spread_max_rad must be >= 0, got {heading_spread_max_rad}")
        self._heading_spread_max = float(heading_spread_max_rad)
        self._heading_offset = 0.0
        self._turn: tuple | None = None  # _about_z(heading offset), None for no offset
        self.zero_note = ""
        """Why the last zero left the heading offset in the mountings (empty when it did not)."""

    @property
    def heading_offset_rad(self) -> float:
        """How far the tip IMUs' common heading was found to read from the base's when zeroed (see
        :meth:`zero`); taken out of segment 1's relative rotation (the others' cancel it)."""
        return self._heading_offset

    def _set_heading_offset(self, offset_rad: float) -> None:
        self._heading_offset = float(offset_rad)
        self._turn = _about_z(self._heading_offset) if self._heading_offset != 0.0 else None

    @property
    def geometry(self) -> ArmGeometry:
        """The arm whose configuration is estimated."""
        return self._geometry

    def calibration(self) -> dict[str, Any]:
        """What :meth:`zero` recorded (plain lists, for a calibration file); see :meth:`restore`."""
        if not self._zeroed:
            raise EstimationError("not zeroed: there is no calibration to save")
        return {"base_wxyz": list(self._base), "mounting_wxyz": [list(m) for m in self._mounting],
                "base_mounting_wxyz": None if self._base_mounting is None else list(self._base_mounting),
                "k_zero": self.k_zero.tolist(), "heading_error_rad": self.heading_error.tolist(),
                "base_heading_error_rad": self.base_heading_error.tolist(),
                "base_zero_wxyz": None if self._base_raw is None else list(self._base_raw),
                "heading_offset_rad": self.heading_offset_rad,
                "mount_yaw_rad": None if self._mount_yaw is None else self._mount_yaw.tolist(),
                "heading_offset_max_rad": self._heading_offset_max,
                "heading_spread_max_rad": self._heading_spread_max,
                "zero_tips_wxyz": None if self._zero_tips is None else [list(m) for m in self._zero_tips]}

    def restore(self, calibration: dict[str, Any]) -> None:
        """Take back a calibration saved by :meth:`calibration`, as if :meth:`zero` had just recorded it."""
        try:
            (base,) = self._validated([calibration["base_wxyz"]], names=["calibration base_wxyz"])
            mounting = self._validated(calibration["mounting_wxyz"])
            raw = calibration["base_mounting_wxyz"]
            base_mounting = None if raw is None else self._validated([raw], names=["calibration base IMU"])[0]
        except (KeyError, TypeError, ValueError) as exc:
            raise EstimationError(f"calibration is incomplete or malformed: {exc}") from exc
        self._base, self._mounting, self._base_mounting = base, mounting, base_mounting
        self.k_zero = np.asarray(calibration.get("k_zero", self.k_zero), dtype=float).reshape(self._n, 2)
        self.heading_error = np.asarray(calibration.get("heading_error_rad", self.heading_error),
                                        dtype=float).reshape(self._n, 2)
        self.base_heading_error = np.asarray(calibration.get("base_heading_error_rad", (0.0, 0.0)),
                                             dtype=float).reshape(2)
        raw = calibration.get("base_zero_wxyz")
        self._base_raw = (None if base_mounting is None else _mul(base, base_mounting)) if raw is None else \
            self._validated([raw], names=["calibration base_zero_wxyz"])[0]
        self._set_heading_offset(calibration.get("heading_offset_rad", 0.0))
        yaw = calibration.get("mount_yaw_rad")
        self._mount_yaw = None if yaw is None else np.asarray(yaw, dtype=float).reshape(self._n)
        self._heading_offset_max = float(calibration.get("heading_offset_max_rad", self._heading_offset_max))
        self._heading_spread_max = float(calibration.get("heading_spread_max_rad", self._heading_spread_max))
        tips = calibration.get("zero_tips_wxyz")
        self._zero_tips = None if tips is None else self._validated(tips)
        self._zeroed = True

    @property
    def zeroed(self) -> bool:
        """True once :meth:`zero` has recorded the mounting rotations."""
        return self._zeroed

    @property
    def mounting_wxyz(self) -> np.ndarray:
        """Mounting quaternions ``M_k`` recorded by :meth:`zero`, shape ``(n, 4)``."""
        return np.array(self._mounting)

    def _validated(self, quats: Any, names: list[str] | None = None) -> list[tuple[float, float, float, float]]:
        """Check and normalise quaternions; raise ``EstimationError`` naming the sensor and the reason."""
        arr = np.asarray(quats, dtype=float)
        expected = len(names) if names is not None else self._n
        if arr.shape != (expected, 4):
            raise EstimationError(f"expected quaternions of shape ({expected}, 4), got {arr.shape}")
        out = []
        for index, (w, x, y, z) in enumerate(arr.tolist()):
            name = names[index] if names is not None else f"IMU {index} (segment {index + 1})"
            refused, norm, unit = _unit(w, x, y, z, self._norm_tolerance)
            if refused == 1:
                raise EstimationError(f"{name}: quaternion is not finite ({w}, {x}, {y}, {z})")
            if refused == 2:
                raise EstimationError(f"{name}: all-zero quaternion (BNO055 after reset or fusion not running)")
            if refused == 3:
                raise EstimationError(
                    f"{name}: quaternion norm {norm:.4f} differs from 1 by more than {self._norm_tolerance}"
                )
            out.append(unit)
        return out

    def _base_now(self, base_imu_wxyz: Any) -> tuple:
        if base_imu_wxyz is None:
            if self._base_mounting is not None:
                raise EstimationError("zeroed with a base IMU: base_imu_wxyz is required")
            return self._base
        if self._base_mounting is None:
            raise EstimationError("base_imu_wxyz given but the estimator was zeroed without a base IMU")
        # A cycle asks several times for the same reading (the estimate, the gravity of the law, the load
        # observer and the shape estimate): the last answer is kept, keyed on all it depends on.
        key = (np.asarray(base_imu_wxyz, dtype=float).tobytes(), self._base_mounting,
               self.base_heading_error.tobytes())
        if self._base_cache is not None and self._base_cache[0] == key:
            return self._base_cache[1]
        (measured,) = self._validated([base_imu_wxyz], names=["base IMU"])
        base = _mul_conj(self._base_corrected(measured), self._base_mounting)
        self._base_cache = (key, base)
        return base

    def zero(self, quats: Any, base_imu_wxyz: Any = None, k_at_zero: Any = None) -> None:
        """Record each IMU's mounting rotation ``M_k = (R_wb R_0k(k_at_zero))^T R_meas_k``: with the arm
        straight (``k_at_zero`` None) or in the configuration ``k_at_zero`` (curvature vectors, a sag).

        Heading offset. Each BNO055 reads heading with an offset of its own (residual magnetic distortion,
        different where the base IMU sits), so ``R_meas_k = Rz(e_k) R_wb R_0k M_k`` about the world's vertical.
        One zero cannot tell ``e_k - e_base`` from a yaw of ``M_k``; put into ``M_k`` it turns with the tip,
        and every later bend reads ``phi`` wrong by it. Given the mountings' yaw from the drawing
        (``mount_yaw_rad``), the tip IMUs' common yaw beyond it is taken as a heading offset ``c`` of the
        tip IMUs against the base (a world-side ``Rz(-c)``); what is left per IMU (a yaw of its own mount)
        stays in ``M_k``. The drawing is taken to be wrong, ``c = 0`` and :attr:`zero_note` says why, when
        ``c`` exceeds ``heading_offset_max_rad`` or one IMU's yaw is more than ``heading_spread_max_rad`` from
        the others' mean: mounts that far apart fix no common yaw, and their mean error would read as heading."""
        measured = self._corrected(self._validated(quats))
        if base_imu_wxyz is not None:
            (base_meas,) = self._validated([base_imu_wxyz], names=["base IMU"])
            corrected = self._base_corrected(base_meas)
            if self._base_mounting is not None:
                # Zeroed again (a calibration's rezero, with the compass fitted since): the base IMU's mounting
                # stays, and the base frame is its reading, heading error taken out, less that mounting. Kept
                # where the first zero put it, the base frame would carry that reading's heading error, and
                # every bend would read turned by it (2-3 deg of phi on a pitched arm, docs/EXPERIMENTS.md).
                self._base = _mul_conj(corrected, self._base_mounting)
            self._base_raw = base_meas
            self._base_mounting = _conj_mul(self._base, corrected)
        else:
            self._base_mounting = self._base_raw = None
        k0 = np.zeros((self._n, 2)) if k_at_zero is None else np.asarray(k_at_zero, dtype=float).reshape(self._n, 2)
        poses = self._geometry.frames_kappa(k0)
        frames = [_mul(self._base, tuple(rotation_to_quaternion(poses[i + 1, :3, :3]).tolist()))
                  for i in range(self._n)]
        offset, self.zero_note = self._find_heading_offset(frames, measured)
        self._set_heading_offset(offset)
        world = _about_z(-offset)
        self._mounting = [_conj_mul(f, _mul(world, p)) for f, p in zip(frames, measured, strict=True)]
        self._zero_tips, self.k_zero = self._validated(quats), k0
        self._zeroed = True
        _log.info("zeroed %d IMUs%s", self._n, " and the base IMU" if base_imu_wxyz is not None else "")

    def _find_heading_offset(self, frames: list, measured: list) -> tuple[float, str]:
        """The tip IMUs' common heading offset (rad) at the zero and a note if it is not used (see
        :meth:`zero`): per IMU, the twist about the world's vertical of its mounting against the drawing's."""
        if self._mount_yaw is None or self._heading_offset_max == 0.0:
            return 0.0, ""
        twists = []
        for frame, reading, yaw in zip(frames, measured, self._mount_yaw.tolist(), strict=True):
            w, x, y, z = _mul_conj(_conj_mul(frame, reading), _about_z(yaw))
            fw, fx, fy, fz = frame  # the world's vertical in the tip frame: the third row of R(frame)
            up = (2.0 * (fx * fz - fw * fy), 2.0 * (fy * fz + fw * fx), 1.0 - 2.0 * (fx * fx + fy * fy))
            # The turn h about the vertical that leaves the mount no yaw about the segment axis: the z part of
            # Rot(up, -h) (w, x, y, z) is cos(h/2) z - sin(h/2) (w up_z + (up x (x, y, z))_z) = 0.
            across = w * up[2] + up[0] * y - up[1] * x
            if abs(across) < 1e-9:
                return 0.0, "a tip IMU's segment axis is horizontal at the zero: no heading offset is defined"
            twists.append(2.0 * math.atan(z / across))
        offset = math.atan2(sum(map(math.sin, twists)), sum(map(math.cos, twists)))
        spread = max(abs(math.remainder(t - offset, math.tau)) for t in twists)
        if spread > self._heading_spread_max:
            return 0.0, (f"the tip IMUs' yaws against the drawing's spread by up to {math.degrees(spread):.1f} deg "
                         f"(more than {math.degrees(self._heading_spread_max):.1f}): their mounts fix no common "
                         "heading offset, which stays in the mountings")
        if abs(offset) > self._heading_offset_max:
            return 0.0, (f"the tip IMUs' yaw differs from the drawing's mounting yaw by {math.degrees(offset):.1f} "
                         f"deg (more than {math.degrees(self._heading_offset_max):.0f}): check "
                         "shape.imu_mount_yaw_deg; the heading offset stays in the mountings")
        return offset, ""

    def _reference(self, base_imu_wxyz: Any) -> tuple:
        """What segment 1 is measured against: the base, turned by the tip IMUs' heading offset."""
        base = self._base_now(base_imu_wxyz)
        return base if self._turn is None else _mul(self._turn, base)

    def _corrected(self, measured: list) -> list:
        """The readings with each IMU's heading error taken out (:attr:`heading_error`)."""
        if not self.heading_error.any():
            return measured
        return [heading_corrected(q, a, b) for q, (a, b) in zip(measured, self.heading_error.tolist(), strict=True)]

    def _base_corrected(self, measured: tuple) -> tuple:
        a, b = self.base_heading_error.tolist()
        return measured if a == 0.0 and b == 0.0 else heading_corrected(measured, a, b)

    def rezero(self, k_at_zero: Any) -> None:
        """Take the zero's readings again as taken at ``k_at_zero`` (a calibration's fitted sag)."""
        if self._zero_tips is None:
            raise EstimationError("no zero readings kept: zero the arm again")
        base_meas = None if self._base_mounting is None else self._base_raw
        self.zero(self._zero_tips, base_imu_wxyz=base_meas, k_at_zero=k_at_zero)

    def gravity_in_base(self, base_imu_wxyz: Any = None) -> np.ndarray:
        """Unit gravity in the base frame, ``R_wb^T (0, 0, -1)`` (the IMUs' world frame has z up).
        Example: an upright base -> ``(0, 0, -1)``."""
        w, x, y, z = self._base_now(base_imu_wxyz)
        return -np.array([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)])

    def twist_rad(self, quats: Any, base_imu_wxyz: Any = None) -> np.ndarray:
        """Each segment's twist (n,): the rotation of ``Rr_i`` about its own z axis, ``2 atan2(z, w)``. A PCC
        bend has none, so on a PCC-like arm a twist that persists is a mounting (or zero) error."""
        measured = self._corrected(self._validated(quats))
        previous = self._reference(base_imu_wxyz)
        out = np.empty(self._n)
        for i in range(self._n):
            current = _mul_conj(measured[i], self._mounting[i])
            w, _, _, z = _conj_mul(previous, current)
            out[i] = 2.0 * math.atan2(z, w) if w >= 0.0 else 2.0 * math.atan2(-z, -w)
            previous = current
        return out

    def estimate_kappa(self, quats: Any, base_imu_wxyz: Any = None) -> np.ndarray:
        """Curvature vectors ``k`` (n, 2) from the IMU quaternions (n, 4); see the module docstring."""
        raw = np.ascontiguousarray(quats, dtype=float)
        if raw.shape == (self._n, 4) and self._n <= _SCALAR_MAX_SEGMENTS:
            previous = self._reference(base_imu_wxyz)
            if self._mounting_array[0] is not self._mounting:
                self._mounting_array = (self._mounting, np.array(self._mounting, dtype=float))
            k, refused = _estimate_compiled(raw, self._norm_tolerance, self._mounting_array[1], previous,
                                            self.heading_error, bool(self.heading_error.any()))
            if refused < 0:
                return k
        # A reading to refuse (or a long arm): the plain path, which says what is wrong.
        measured = self._corrected(self._validated(quats))
        previous = self._reference(base_imu_wxyz)
        if self._n > _SCALAR_MAX_SEGMENTS:
            return self._estimate_kappa_numpy(measured, previous)
        out = np.empty((self._n, 2))
        for i in range(self._n):
            current = _mul_conj(measured[i], self._mounting[i])
            out[i] = _kappa_of_relative(_conj_mul(previous, current), i)
            previous = current
        return out

    def _estimate_kappa_numpy(self, measured: list, base: tuple) -> np.ndarray:
        world = quaternion_multiply(np.array(measured), quaternion_conjugate(np.array(self._mounting)))
        previous = np.vstack([np.array(base)[None, :], world[:-1]])
        rel = quaternion_multiply(quaternion_conjugate(previous), world)
        w, x, y, z = rel[:, 0], rel[:, 1], rel[:, 2], rel[:, 3]
        m = np.hypot(x, y)
        n = np.hypot(w, z)
        if np.any(n == 0.0):
            index = int(np.flatnonzero(n == 0.0)[0])
            raise EstimationError(f"segment {index + 1}: relative rotation is a half-turn, not a PCC bend")
        u = m / n
        u2 = u * u
        series = 2.0 * (1.0 - u2 / 3.0 + u2 * u2 / 5.0) / (n * n)
        with np.errstate(divide="ignore", invalid="ignore"):
            closed = 2.0 * np.arctan2(m, n) / (m * n)
        factor = np.where(u < _SERIES_BELOW_U, series, closed)
        return np.stack([factor * (x * z + w * y), factor * (y * z - w * x)], axis=1)

    def estimate(self, quats: Any, base_imu_wxyz: Any = None) -> np.ndarray:
        """Canonical configuration ``q`` (n, 2) rows ``(phi, theta)``; raises ``EstimationError``."""
        return from_kappa(self.estimate_kappa(quats, base_imu_wxyz))
