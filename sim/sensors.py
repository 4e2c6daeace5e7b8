"""Device-level outputs of the twin: the IMUs' quaternions and the load-cell voltages.

Every noise source draws from the one seeded ``numpy.random.Generator`` that the twin passes in.
"""

from __future__ import annotations

import math

import numpy as np

from pcc.rotations import rotation_from_rpy_deg, shepperd_rows
from sim.plant import Plant

__all__ = ["ImuModel", "LoadCellModel", "QUATERNION_LSB", "rotation_from_vector"]

QUATERNION_LSB = 1.0 / 2**14  # BNO055 datasheet: 1 quaternion unit = 2^14 LSB


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([w]x)`` for rotation vectors ``w`` (..., 3)."""
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    safe = np.where(theta < 1e-12, 1.0, theta)
    kx = np.zeros(w.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    kx[..., 1, 0], kx[..., 2, 0], kx[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    a = np.where(theta < 1e-12, 1.0, np.sin(safe) / safe)
    b = np.where(theta < 1e-12, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + a * kx + b * (kx @ kx)


def _base_to_world(gravity_dir_base: np.ndarray, heading_deg: float) -> np.ndarray:
    """Rotation base -> IMU world frame (z up) that maps gravity to (0, 0, -1), then turns by heading."""
    g = np.asarray(gravity_dir_base, dtype=float)
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(g, target)
    s, c = np.linalg.norm(axis), float(g @ target)
    if s < 1e-12:
        align = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        align = rotation_from_vector(axis / s * math.atan2(s, c))
    return rotation_from_rpy_deg(0.0, 0.0, heading_deg) @ align


class ImuModel:
    """What each BNO055 reports: world orientation of the sensor frame, mounted, drifted, noisy, quantised."""

    def __init__(self, plant: Plant, rng: np.random.Generator):
        imu = plant.imu
        self.rng = rng
        self.noise_rad = math.radians(imu.noise_deg)
        self.drift_rad_s = math.radians(imu.heading_drift_deg_per_min) / 60.0
        self._base_heading_deg = imu.base_heading_deg
        self.base_to_world = _base_to_world(np.asarray(plant.mechanics.gravity_dir_base), imu.base_heading_deg)
        self.mount = np.array([rotation_from_rpy_deg(*rpy) for rpy in imu.mount_rpy_deg])
        self._base_to_world = self.base_to_world.ravel().tolist()
        self._mount = [m.ravel().tolist() for m in self.mount]
        n = len(imu.mount_rpy_deg)
        self.distortion_rad = [math.radians(v) for v in _per_sensor(imu.heading_distortion_deg, n)]
        """Per sensor (the tip IMUs, then the base IMU), the amplitude of its heading distortion."""
        self.distortion_phase_rad = [math.radians(v) for v in _per_sensor(imu.heading_distortion_phase_deg, n)]
        self._yaw_from_rad = self._yaw_to_rad = self._yaw_t0_s = self._yaw_rate_rad_s = 0.0
        self.base_imu = imu.base_imu
        if self.base_imu:
            # The base IMU is a "tip" that never bends: identity rotation, its own mounting, listed last.
            self._mount.append(rotation_from_rpy_deg(*imu.base_mount_rpy_deg).ravel().tolist())

    def set_gravity_dir(self, gravity_dir_base) -> None:
        """The vehicle tilted so that gravity runs along the unit ``gravity_dir_base`` in the base frame: the base
        frame's attitude in the world (its heading as before), and so every IMU's reading, turn with it."""
        self.base_to_world = _base_to_world(np.asarray(gravity_dir_base, dtype=float), self._base_heading_deg)
        self._base_to_world = self.base_to_world.ravel().tolist()

    def yaw_vehicle(self, turn_rad: float, rate_rad_s: float, now_s: float) -> None:
        """The vehicle (and the arm on it) turns by ``turn_rad`` about the world's vertical from ``now_s`` on, at
        ``rate_rad_s``: every IMU's heading with it (the swing of a compass). Gravity in the base frame, and so
        the arm's mechanics, do not change. Example: ``yaw_vehicle(2 pi, radians(10), t)`` turns a full circle
        in 36 s."""
        if not (math.isfinite(turn_rad) and math.isfinite(rate_rad_s) and rate_rad_s > 0.0):
            raise ValueError(f"a vehicle yaw needs a finite turn and a rate > 0, got {turn_rad!r}, {rate_rad_s!r}")
        self._yaw_from_rad = self.vehicle_yaw_rad(now_s)
        self._yaw_to_rad = self._yaw_from_rad + turn_rad
        self._yaw_t0_s, self._yaw_rate_rad_s = now_s, rate_rad_s

    def vehicle_yaw_rad(self, time_s: float) -> float:
        """How far the vehicle has turned about the world's vertical by ``time_s`` (rad, 0 at the start)."""
        left = self._yaw_to_rad - self._yaw_from_rad
        done = min(self._yaw_rate_rad_s * max(time_s - self._yaw_t0_s, 0.0), abs(left))
        return self._yaw_from_rad + math.copysign(done, left)

    def _world_yaw_rad(self, time_s: float) -> float:
        return self.drift_rad_s * time_s + self.vehicle_yaw_rad(time_s)

    def true_orientations(self, tip_rotations: np.ndarray, time_s: float) -> np.ndarray:
        """Sensor-to-world rotations (n, 3, 3) without noise, including the heading drift, the vehicle's yaw and
        the distortion."""
        drift = rotation_from_rpy_deg(0.0, 0.0, math.degrees(self._world_yaw_rad(time_s)))
        rot = (drift @ self.base_to_world) @ tip_rotations @ self.mount
        return np.array([np.reshape(self._distorted(r.ravel().tolist(), i), (3, 3)) for i, r in enumerate(rot)])

    def _distorted(self, rot: list[float], sensor: int) -> list[float]:
        """``rot`` (9 floats, sensor to world) of ``sensor`` (0-based tip IMU, then the base IMU) turned about
        world z by its heading error ``A sin(heading + phase)``, heading = that of the sensor's x axis: a
        magnetometer's residual hard-iron distortion (a one-cycle compass error, Caruso, IEEE PLANS 2000), which
        a fused BNO055 passes on to its heading. Example: A = 3 deg, phase 0, a sensor heading 90 deg reads 93
        deg."""
        amplitude = self.distortion_rad[sensor]
        if amplitude == 0.0:
            return rot
        heading = math.atan2(rot[3], rot[0])
        error = amplitude * math.sin(heading + self.distortion_phase_rad[sensor])
        return _mul3(_exp3(0.0, 0.0, error), rot)

    def quaternions(self, tip_rotations: np.ndarray, time_s: float) -> np.ndarray:
        """Reported quaternions (n, 4) in (w, x, y, z), multiples of 1/2^14 (plain floats: n is small)."""
        n = len(tip_rotations)
        return self.quaternions_from_rows(np.asarray(tip_rotations).reshape(n, 9).tolist(), time_s)

    def skip_sample(self, *, with_base: bool = False) -> None:
        """Draw the noise of a reading that nobody reads, as ``quaternions_from_rows`` would: the random
        stream, and so every later reading, is the same whether or not this one was computed."""
        self._noise(len(self._mount) if with_base else len(self._mount) - int(self.base_imu))

    def _noise(self, n: int) -> list[list[float]] | None:
        """Rotation-vector noise (n, 3) of one reading of ``n`` sensors, or None without noise."""
        if self.noise_rad <= 0.0:
            return None
        # Isotropic white rotation noise with RMS angle noise_deg: each axis sigma = noise / sqrt(3).
        return self.rng.normal(0.0, self.noise_rad / math.sqrt(3.0), size=(n, 3)).tolist()

    def quaternions_from_rows(self, tip_rotations: list[list[float]], time_s: float, *,
                              with_base: bool = False) -> np.ndarray:
        """``quaternions`` for tip rotations given as row-major lists of 9 floats; ``with_base`` (and a base
        IMU in the plant) adds the base IMU's reading as one more row, last."""
        if with_base and self.base_imu:
            tip_rotations = [*tip_rotations, _IDENTITY9]
        n = len(tip_rotations)
        yaw = self._world_yaw_rad(time_s)
        cy, sy = math.cos(yaw), math.sin(yaw)
        b = self._base_to_world
        world = [cy * b[0] - sy * b[3], cy * b[1] - sy * b[4], cy * b[2] - sy * b[5],
                 sy * b[0] + cy * b[3], sy * b[1] + cy * b[4], sy * b[2] + cy * b[5],
                 b[6], b[7], b[8]]
        noise = self._noise(n)
        out = []
        lsb = QUATERNION_LSB
        for i, tip in enumerate(tip_rotations):
            rot = self._distorted(_mul3(_mul3(world, tip), self._mount[i]), i)
            if noise is not None:
                rot = _mul3(_exp3(*noise[i]), rot)
            w, x, y, z = shepperd_rows(rot)
            norm = math.sqrt(w * w + x * x + y * y + z * z)
            if w < 0.0:
                norm = -norm
            w, x, y, z = w / norm, x / norm, y / norm, z / norm
            out.append((round(w / lsb) * lsb, round(x / lsb) * lsb, round(y / lsb) * lsb, round(z / lsb) * lsb))
        return np.array(out)


_IDENTITY9 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def _per_sensor(value, n_tips: int) -> list[float]:
    """A plant file's per-sensor value (``[imu] heading_distortion_deg`` and its phase) for the ``n_tips`` tip
    IMUs and the base IMU: one number for all, ``n_tips`` entries (the base IMU 0) or ``n_tips + 1``."""
    if isinstance(value, tuple | list):
        values = [float(v) for v in value]
        return values if len(values) == n_tips + 1 else [*values, 0.0]
    return [float(value)] * (n_tips + 1)


def _mul3(a: list[float], b: list[float]) -> list[float]:
    """Product of two row-major 3x3 matrices given as 9 floats."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return [a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8]


def _exp3(wx: float, wy: float, wz: float) -> list[float]:
    """``exp([w]x)`` as 9 floats (Rodrigues), exact at w = 0."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    if theta < 1e-12:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    return [1.0 - b * (yy + zz), b * xy - a * wz, b * xz + a * wy,
            b * xy + a * wz, 1.0 - b * (xx + zz), b * yz - a * wx,
            b * xz - a * wy, b * yz + a * wx, 1.0 - b * (xx + yy)]


class LoadCellModel:
    """Load-cell voltages ``offset_V + gain_V_per_N * (tension + noise)``."""

    def __init__(self, plant: Plant, rng: np.random.Generator):
        cell = plant.load_cell
        self.rng = rng
        self.gain_V_per_N = cell.gain_V_per_N
        self.offset_V = cell.offset_V
        self.noise_N = cell.noise_N

    def voltages(self, tension_N: np.ndarray) -> np.ndarray:
        return self.offset_V + self.gain_V_per_N * (tension_N + self._noise(tension_N.shape))

    def skip_sample(self, n_channels: int) -> None:
        """Draw the noise of a sample that nobody reads, as ``voltages`` would (see ImuModel.skip_sample)."""
        self._noise((n_channels,))

    def _noise(self, shape: tuple[int, ...]) -> np.ndarray | float:
        return self.rng.normal(0.0, self.noise_N, size=shape) if self.noise_N > 0 else 0.0
