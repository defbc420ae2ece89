"""A synthetic ride (IMU at 200 Hz, odometry at 50 Hz) for tests and benchmarks.

The vehicle drives straight along x at ``speed`` with its body tilted by
``roll``/``pitch``, while a vertical vibration (``vib_amp`` m/s² at ``vib_hz``)
and a roll-rate oscillation shake it.  The IMU measures the specific force in
base_link (gravity included) plus ``gyro_bias`` and white noise.  Messages come
in stamp order, odometry and IMU interleaved, as the drivers would send them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared import geometry
from shared import messages as m

G = 9.80665


@dataclass
class Ride:
    seconds: float = 10.0
    imu_hz: float = 200.0
    odom_hz: float = 50.0
    speed: float = 1.0
    roll: float = 0.0
    pitch: float = 0.0
    vib_amp: float = 0.5
    vib_hz: float = 12.5
    roll_amp: float = 0.05
    roll_hz: float = 3.125
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_noise: float = 0.0
    gyro_noise: float = 0.0
    start_ns: int = 1_000_000_000
    seed: int = 0

    def rotation(self) -> np.ndarray:
        return geometry.rpy_to_matrix(self.roll, self.pitch, 0.0)

    def imu(self) -> list[m.Imu]:
        rng = np.random.default_rng(self.seed)
        n = int(self.seconds * self.imu_hz)
        t = np.arange(n) / self.imu_hz
        r = self.rotation()
        gravity_b = r.T @ [0.0, 0.0, G]
        az = self.vib_amp * np.sin(2 * math.pi * self.vib_hz * t)
        wx = self.roll_amp * np.sin(2 * math.pi * self.roll_hz * t)
        out = []
        for i in range(n):
            f = gravity_b + [0.0, 0.0, az[i]] + rng.normal(0, self.accel_noise, 3)
            w = np.array([wx[i], 0.0, 0.0]) + self.gyro_bias + rng.normal(0, self.gyro_noise, 3)
            out.append(m.Imu(header=m.Header(stamp=self.start_ns + round(t[i] * 1e9),
                                             frame_id="base_link"),
                             angular_velocity=m.Vector3.from_array(w),
                             linear_acceleration=m.Vector3.from_array(f)))
        return out

    def odom(self) -> list[m.Odometry]:
        q = m.Quaternion.from_array(geometry.matrix_to_quat(self.rotation()))
        n = int(self.seconds * self.odom_hz) + 1
        out = []
        for i in range(n):
            t = i / self.odom_hz
            out.append(m.Odometry(
                header=m.Header(stamp=self.start_ns + round(t * 1e9), frame_id="odom"),
                pose=m.Pose(position=m.Vector3(x=self.speed * t), orientation=q),
                twist=m.Twist(linear=m.Vector3(x=self.speed))))
        return out

    def messages(self) -> list[m.Message]:
        """IMU and odometry merged in stamp order (odometry first on equal stamps)."""
        both = [(o.header.stamp, 0, o) for o in self.odom()] + \
               [(s.header.stamp, 1, s) for s in self.imu()]
        return [msg for _, _, msg in sorted(both, key=lambda x: (x[0], x[1]))]
