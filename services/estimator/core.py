"""The estimator core: IMU + odometry in, state / spectrum / comfort messages out.

Pure and deterministic: no Zenoh, no threads, no wall clock; every decision is
made on message stamps.  ``on_imu`` and ``on_odom`` return the messages to
publish.

- **State, at IMU rate.**  Each IMU sample waits (at most ``odom_timeout_s`` of
  sensor time) for odometry on both sides of its stamp; the pose is then
  interpolated (lerp, slerp) to the stamp.  Without odometry the orientation
  comes from a complementary filter (gyro integration, tilt corrected toward
  the accelerometer's gravity), started from the last odometry orientation,
  the position is held, and ``orientation_source`` says ``imu_filter``.  At the
  start, samples older than the first odometry are dropped (``imu_before_odometry``):
  a restart joins a drive under way, and no pose is known for them.
- **Gyro bias** is estimated while the vehicle stands still: low gyro and
  accelerometer spread over 0.5 s, a small mean rate, and odometry (when there
  is any) at rest.
- **Gravity removal:** a = f - Rᵀ(0, 0, g) in base_link, with R the state's
  orientation in odom.
- **Spectra and PMI** use ``shared.spectra`` and ``shared.comfort`` on the same
  values the state message carries, so recomputing them offline from recorded
  ``state`` messages gives the same numbers.

Time going back by more than ``TIME_JUMP_NS`` (a restarted sim, a replay)
makes it start over.  Bad input never raises: non-finite samples, duplicate or out-of-order stamps
are dropped and counted; gaps and rate changes restart the windows (see
``shared.spectra``).  A changed IMU rate is refused, not resampled: no spectrum
is made until the rate is the configured one again, and ``rate_mismatches``
counts it.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import Literal

import numpy as np

from services.estimator.config import EstimatorSettings
from shared import geometry
from shared import messages as m
from shared.comfort import ComfortMeter
from shared.config import VehicleConfig
from shared.spectra import AXES as SPECTRUM_AXES
from shared.spectra import SpectrumWindower
from shared.wiring import TIME_JUMP_NS, Input

log = logging.getLogger("rca.estimator")

STILL_SAMPLES = 100       # 0.5 s at 200 Hz: the stationarity test's window
STILL_EVERY = 50          # how often it runs, samples
GRAVITY_TOLERANCE = 10.0  # degrees between gravity at rest and +z of base_link: a mount error


def _skew(v) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _rotation(rotvec) -> np.ndarray:
    """Rodrigues: rotation matrix of a rotation vector."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3) + _skew(rotvec)
    k = _skew(np.asarray(rotvec) / angle)
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


class EstimatorCore:
    INPUTS = {"sensors/imu": Input("on_imu"), "odom": Input("on_odom")}
    OUTPUTS = ("state", "state/spectrum", "comfort")

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> EstimatorCore:
        return cls(cfg.section("estimator", EstimatorSettings), cfg.rates.imu_hz)

    def __init__(self, settings: EstimatorSettings | None = None, imu_rate_hz: float = 200.0):
        self.s = settings or EstimatorSettings()
        self.rate_hz = imu_rate_hz
        self.windower = SpectrumWindower(rate_hz=imu_rate_hz, window=self.s.window,
                                         stride=self.s.stride)
        self.comfort = ComfortMeter(rate_hz=imu_rate_hz, window_s=self.s.comfort_window_s,
                                    smoothing_s=self.s.comfort_smoothing_s,
                                    weights=self.s.pmi_weights())
        self._g = np.array([0.0, 0.0, self.s.gravity])
        # (stamp, position xyz, quaternion xyzw, moving), plain tuples: this is the hot path
        self._odom: deque[tuple[int, tuple, tuple, bool]] = deque(maxlen=200)
        self._pending: deque[m.Imu] = deque()
        self._last_imu_stamp = -1
        self._first_imu_stamp: int | None = None
        self._last_processed = -1
        self._bias = np.zeros(3)
        self._still_gyro = np.zeros((STILL_SAMPLES, 3))
        self._still_accel = np.zeros((STILL_SAMPLES, 3))
        self._still_n = 0
        self._gravity_checked = False
        self._r_filter: np.ndarray | None = None   # filter orientation, base in odom
        self._last_quat: tuple | None = None        # the last odometry orientation
        self._position = (0.0, 0.0, 0.0)
        self._next_comfort: int | None = None
        self.counters = {"imu_dropped_nonfinite": 0, "imu_out_of_order": 0,
                         "odom_out_of_order": 0, "imu_before_odometry": 0,
                         "states_from_filter": 0, "spectrum_gaps": 0, "rate_mismatches": 0,
                         "bias_updates": 0}

    # --- inputs -------------------------------------------------------------------------

    def _start_over(self) -> None:
        """Time went back (``TIME_JUMP_NS``): forget everything but the counters."""
        counters = self.counters
        self.__init__(self.s, self.rate_hz)  # type: ignore[misc]
        self.counters = counters
        counters["time_jumps"] = counters.get("time_jumps", 0) + 1

    def on_odom(self, msg: m.Odometry) -> list[m.Message]:
        stamp = msg.header.stamp
        if self._odom and stamp < self._odom[-1][0] - TIME_JUMP_NS:
            self._odom.clear()          # the IMU side starts over when its own time goes back
        if self._odom and stamp <= self._odom[-1][0]:
            self.counters["odom_out_of_order"] += 1
            return []
        p, q = msg.pose.position, msg.pose.orientation
        if not all(map(math.isfinite, (p.x, p.y, p.z, q.x, q.y, q.z, q.w))):
            return []
        tw = msg.twist
        moving = max(abs(tw.linear.x), abs(tw.linear.y), abs(tw.angular.z)) > 1e-3
        self._odom.append((stamp, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), moving))
        return self._flush()

    def on_imu(self, msg: m.Imu) -> list[m.Message]:
        w, f = msg.angular_velocity, msg.linear_acceleration
        if not all(map(math.isfinite, (w.x, w.y, w.z, f.x, f.y, f.z))):
            self.counters["imu_dropped_nonfinite"] += 1
            return []
        if msg.header.stamp < self._last_imu_stamp - TIME_JUMP_NS:
            self._start_over()
        if msg.header.stamp <= self._last_imu_stamp:
            self.counters["imu_out_of_order"] += 1
            return []
        self._last_imu_stamp = msg.header.stamp
        if self._first_imu_stamp is None:
            self._first_imu_stamp = msg.header.stamp
        self._update_bias(np.array([w.x, w.y, w.z]), np.array([f.x, f.y, f.z]))
        self._pending.append(msg)
        return self._flush()

    # --- pose -----------------------------------------------------------------------------

    def _odom_pose(self, stamp: int):
        """Interpolated (position, quaternion, moving) at ``stamp``, or None if not covered."""
        odom = self._odom
        if not odom or stamp > odom[-1][0] or stamp < odom[0][0]:
            return None
        for i in range(len(odom) - 1, 0, -1):   # newest first: the usual case is near the end
            t0 = odom[i - 1][0]
            if t0 <= stamp:
                (_, p0, q0, mv0), (t1, p1, q1, mv1) = odom[i - 1], odom[i]
                a = (stamp - t0) / (t1 - t0)
                position = tuple(c0 + a * (c1 - c0) for c0, c1 in zip(p0, p1))
                return position, geometry.slerp(q0, q1, a), mv0 or mv1
        return odom[0][1], odom[0][2], odom[0][3]

    def _flush(self) -> list[m.Message]:
        """Process the waiting IMU samples whose pose is known or will not come."""
        out: list[m.Message] = []
        timeout_ns = int(self.s.odom_timeout_s * 1e9)
        newest_odom = self._odom[-1][0] if self._odom else None
        # odometry is live while its newest stamp is within the timeout of the newest IMU;
        # before any has come, the first IMU samples wait as long for it, so the start does
        # not depend on which of the two streams the bus happens to deliver first
        since = newest_odom if newest_odom is not None else self._first_imu_stamp
        assert since is not None       # set by the first IMU sample, before this runs
        live = self._last_imu_stamp - since < timeout_ns
        while self._pending:
            imu = self._pending[0]
            pose = self._odom_pose(imu.header.stamp)
            if pose is None and live and (newest_odom is None or newest_odom < imu.header.stamp):
                break          # odometry for this stamp is still to come
            self._pending.popleft()
            if pose is None and newest_odom is not None and self._last_processed < 0:
                # older than the first odometry, at the start (a restart joins a drive
                # under way): no pose is known for it, and a state held at the origin
                # would put the vehicle metres from where it is
                self.counters["imu_before_odometry"] += 1
                continue
            out += self._process(imu, pose)
        return out

    def _filter_orientation(self, gyro: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
        """Complementary filter step: integrate the gyro, pull the tilt toward gravity."""
        r = self._r_filter
        if r is None and self._last_quat is not None:
            r = geometry.quat_to_matrix(self._last_quat)    # odometry just stopped
        if r is None:
            # first sample without any odometry: roll and pitch from gravity, yaw 0
            ax, ay, az = accel
            roll, pitch = math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az))
            r = geometry.rpy_to_matrix(roll, pitch, 0.0)
        else:
            omega = gyro.copy()
            norm = np.linalg.norm(accel)
            if abs(norm - self.s.gravity) < 0.1 * self.s.gravity:
                up_measured = accel / norm
                up_predicted = r.T @ [0.0, 0.0, 1.0]
                omega += self.s.filter_gain * np.cross(up_measured, up_predicted)
            r = r @ _rotation(omega * dt)
            u, _, vt = np.linalg.svd(r)          # keep it a rotation
            r = u @ vt
        self._r_filter = r
        return r

    # --- one sample -----------------------------------------------------------------------

    def _process(self, imu: m.Imu, pose) -> list[m.Message]:
        stamp = imu.header.stamp
        w, f = imu.angular_velocity, imu.linear_acceleration
        bx, by, bz = self._bias
        gyro = (w.x - bx, w.y - by, w.z - bz)
        dt = (stamp - self._last_processed) * 1e-9 if self._last_processed >= 0 else 0.0
        self._last_processed = stamp
        if pose is not None:
            position, quat, _ = pose
            self._r_filter = None       # restarts from the odometry orientation when needed
            self._last_quat = quat
            self._position = position
            source: Literal["odometry", "imu_filter"] = "odometry"
        else:
            r = self._filter_orientation(np.array(gyro), np.array([f.x, f.y, f.z]), min(dt, 0.05))
            quat = tuple(geometry.matrix_to_quat(r))
            position = self._position
            source = "imu_filter"
            self.counters["states_from_filter"] += 1
        ux, uy, uz = geometry.up_in_body(quat)
        g = self.s.gravity
        state = m.VehicleState(
            header=m.Header(stamp=stamp, frame_id="odom"),
            position=m.Vector3(x=position[0], y=position[1], z=position[2]),
            orientation=m.Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
            angular_velocity=m.Vector3(x=gyro[0], y=gyro[1], z=gyro[2]),
            linear_acceleration=m.Vector3(x=f.x - g * ux, y=f.y - g * uy, z=f.z - g * uz),
            orientation_source=source)
        return [state] + self._spectrum_and_comfort(state)

    def _spectrum_and_comfort(self, state: m.VehicleState) -> list[m.Message]:
        """Everything here reads the state message, exactly as offline code will."""
        out: list[m.Message] = []
        stamp = state.header.stamp
        w, a, p = state.angular_velocity, state.linear_acceleration, state.position
        o = state.orientation
        yaw = geometry.yaw_of((o.x, o.y, o.z, o.w))
        win = self.windower.push(stamp, w.x, w.y, a.z, p.x, p.y, p.z, yaw)
        self.counters["spectrum_gaps"] = self.windower.stats.gaps
        self.counters["rate_mismatches"] = self.windower.stats.rate_mismatches
        if win is not None:
            out.append(m.Spectrum(
                header=m.Header(stamp=win.end_stamp, frame_id="odom"),
                start_stamp=win.start_stamp, end_stamp=win.end_stamp, sample_rate_hz=self.rate_hz,
                window=self.s.window, axes=list(SPECTRUM_AXES), amplitudes=win.amplitudes,
                mean_position=m.Vector3.from_array(win.mean_position),
                mean_heading=win.mean_heading, path_length=win.path_length))
        self.comfort.push(stamp, a.z, w.x, w.y, w.z)
        if self._next_comfort is None:
            self._next_comfort = stamp + int(self.s.comfort_period_s * 1e9)
        elif stamp >= self._next_comfort:
            self._next_comfort = stamp + int(self.s.comfort_period_s * 1e9)
            out.append(m.Comfort(header=m.Header(stamp=stamp, frame_id="base_link"),
                                 window_s=self.s.comfort_window_s,
                                 window=m.PmiAxes(**self.comfort.window()),
                                 session=m.PmiAxes(**self.comfort.session())))
        return out

    # --- gyro bias ------------------------------------------------------------------------

    def _update_bias(self, gyro: np.ndarray, accel: np.ndarray) -> None:
        i = self._still_n % STILL_SAMPLES
        self._still_gyro[i] = gyro
        self._still_accel[i] = accel
        self._still_n += 1
        if self._still_n < STILL_SAMPLES or self._still_n % STILL_EVERY:
            return
        mean = self._still_gyro.mean(axis=0)
        still = (self._still_gyro.std(axis=0).max() < self.s.stationary_gyro_std
                 and self._still_accel.std(axis=0).max() < self.s.stationary_accel_std
                 and np.linalg.norm(mean) < 0.05
                 and not (self._odom and self._odom[-1][3]))
        if still and not self._gravity_checked:
            self._check_gravity(self._still_accel.mean(axis=0))
        if still:
            beta = 1.0 - math.exp(-STILL_EVERY / self.rate_hz / self.s.bias_time_constant_s)
            if self.counters["bias_updates"] == 0:
                beta = 1.0
            self._bias += beta * (mean - self._bias)
            self.counters["bias_updates"] += 1

    def _check_gravity(self, accel: np.ndarray) -> None:
        """At the first rest: the specific force must point up, along +z of base_link
        (within ``GRAVITY_TOLERANCE``); else the IMU is not where its frame says (a mount
        error: its transform, or ``[ros2.mounts]``), named once and counted."""
        self._gravity_checked = True
        norm = float(np.linalg.norm(accel))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, accel[2] / norm)))) if norm else 180.0
        if angle > GRAVITY_TOLERANCE:
            self.counters["gravity_off_z"] = 1
            log.warning("estimator: at rest the IMU's gravity is %.0f degrees from +z of "
                        "base_link (specific force x %.2f, y %.2f, z %.2f m/s^2): the IMU's "
                        "mount is wrong (its frame's transform on /tf_static, or [ros2.mounts])",
                        angle, *accel)

    @property
    def gyro_bias(self) -> np.ndarray:
        return self._bias.copy()
