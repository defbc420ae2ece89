"""The drivers bridge's core: a robot's ROS 2 sensor samples (CDR) as the stack's sensor keys.

Pure (no Zenoh): each sample of a topic of the mapping table (``services/ros2/sensors.py``)
is deserialised, checked, put into base_link by its frame rule and returned as our message;
``/tf`` and ``/tf_static`` feed the frames.  A sample that cannot be read (bad CDR, an
unknown encoding, NaNs, a frame with no transform) raises ``ValueError``: the node counts it
as ``refused <topic>`` and nothing else stops.  Each stream's rate, from its stamps, is held
against the configured one; one that is off is counted (``rate off <topic>``) and named
once (the estimator refuses spectra of an IMU at the wrong rate: here it says why).
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from services.ros2 import bridge as b
from services.ros2.config import Ros2Settings
from services.ros2.sensors import BY_NAME, Context, Frames, Sensor
from shared import messages as m
from shared.camera import PinholeCamera

log = logging.getLogger("rca.drivers")

RATE_WINDOW_NS = 2_000_000_000     # the stamps a stream's rate is judged over
RATE_MIN_SAMPLES = 5


class DriversCore:
    INPUTS: dict = {}
    OUTPUTS = ("sensors/imu", "sensors/camera/image", "sensors/camera/info", "sensors/points",
               "odom")

    def __init__(self, settings: Ros2Settings, camera_mount: np.ndarray,
                 rates: dict[str, float], max_points: int = 500_000):
        self.settings = settings
        self.frames = Frames(settings.base_frame, settings.mount_matrices())
        self.ctx = Context(self.frames, camera_mount, max_points)
        self.rates = rates                     # mapping-table name -> expected Hz
        self._stamps: dict[str, deque[int]] = {}
        self.measured: dict[str, float] = {}   # the newest rate judged, per topic
        self._named: dict[str, bool] = {}
        self.counters: dict[str, int] = {"tf_links": 0}

    @classmethod
    def from_config(cls, cfg) -> DriversCore:
        camera = PinholeCamera.from_settings(cfg.camera)
        rates = {"imu": cfg.rates.imu_hz, "odom": cfg.rates.odom_hz,
                 "points": cfg.rates.points_hz, "image": cfg.camera.rate_hz,
                 "compressed": cfg.camera.rate_hz}
        return cls(cfg.section("ros2", Ros2Settings), camera.base_from_camera, rates,
                   cfg.limits.max_points)

    def subscriptions(self) -> list[tuple[Sensor, str]]:
        """The mapping table's rows this robot publishes, with their (remapped) topics."""
        return [(BY_NAME[name], topic) for name, topic in self.settings.topics.items() if topic]

    def on_sample(self, name: str, payload: bytes) -> m.Stamped | None:
        """One sample of the row ``name``: our message (None for TF)."""
        sensor = BY_NAME[name]
        try:
            ros = b.deserialize(payload, sensor.rostype)
        except Exception as exc:       # rosbags raises its own errors on bad CDR
            raise ValueError(f"not a {sensor.rostype}: {exc}") from None
        if sensor.convert_in is None:
            self.counters["tf_links"] += self.frames.on_tf(ros)
            return None
        out = sensor.convert_in(ros, self.ctx)
        self._rate(name, out.header.stamp)
        return out

    def _rate(self, name: str, stamp: int) -> None:
        expected = self.rates.get(name)
        if expected is None:
            return
        stamps = self._stamps.setdefault(name, deque())
        if stamps and stamp < stamps[-1]:
            stamps.clear()                     # a clock that went back: judge afresh
        stamps.append(stamp)
        if stamps[-1] - stamps[0] < RATE_WINDOW_NS or len(stamps) < RATE_MIN_SAMPLES:
            return
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        stamps.clear()
        stamps.append(stamp)
        topic = self.settings.topics[name]
        self.measured[topic] = rate
        off = abs(rate / expected - 1.0) > self.settings.rate_tolerance
        if off:
            key = f"rate off {topic}"
            self.counters[key] = self.counters.get(key, 0) + 1
        if off != self._named.get(name, False):
            self._named[name] = off
            if off:
                log.warning("drivers: %s comes at %.1f Hz, the config says %.1f Hz ([rates] or "
                            "[camera] rate_hz): the estimator's windows and the planner's "
                            "timeouts assume the configured rate", topic, rate, expected)
            else:
                log.info("drivers: %s is back at %.1f Hz", topic, rate)
