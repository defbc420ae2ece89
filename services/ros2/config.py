"""The ``[ros2]`` config section: the vehicle's ROS 2 boundary (``services/ros2/sensors.py``).

    [ros2]
    base_frame = "base_link"
    cmd_vel = "/cmd_vel"             # what rca base commands the base controller on
    cmd_vel_stamped = true           # geometry_msgs/TwistStamped (Jazzy's diff_drive_controller)

    [ros2.topics]                    # remap a robot's topics; "" reads none
    imu = "/imu/data"
    image = "/camera/image_raw"
    compressed = ""                  # or "/camera/image_raw/compressed" instead of image

    [ros2.mounts.imu_link]           # a sensor frame TF does not give: its pose in base_link
    roll = 1.5707963
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, field_validator

from services.ros2.sensors import BY_NAME, SENSORS
from shared import geometry
from shared.config import Section

#: the topics read by default: every row's, but one image stream (raw, not its compressed twin)
DEFAULT_TOPICS = {s.name: ("" if s.name == "compressed" else s.topic) for s in SENSORS}


class Mount(Section):
    """A frame's pose in the base frame (REP-103; roll, pitch, yaw fixed-axis, rad)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def matrix(self) -> np.ndarray:
        return geometry.transform(geometry.rpy_to_matrix(self.roll, self.pitch, self.yaw),
                                  [self.x, self.y, self.z])


class Ros2Settings(Section):
    topics: dict[str, str] = Field(default_factory=lambda: dict(DEFAULT_TOPICS), description=(
        "the robot's topics by mapping-table name (rca drivers --list); '' reads none"))
    base_frame: str = Field(default="base_link", description="the robot's base frame")
    mounts: dict[str, Mount] = Field(default_factory=dict, description=(
        "sensor frames TF does not give: each frame's pose in the base frame"))
    rate_tolerance: float = Field(default=0.25, gt=0, lt=1, description=(
        "an input whose rate is off its configured one by more than this share is named"))
    cmd_vel: str = Field(default="/cmd_vel", description="the base controller's command topic")
    cmd_vel_stamped: bool = Field(default=True, description=(
        "geometry_msgs/TwistStamped (false: plain Twist, for older controllers)"))

    @field_validator("topics")
    @classmethod
    def _known(cls, v: dict[str, str]) -> dict[str, str]:
        unknown = set(v) - set(BY_NAME)
        if unknown:
            raise ValueError(f"unknown topic names {sorted(unknown)} (known: "
                             f"{', '.join(BY_NAME)})")
        for name, topic in v.items():
            if topic and (not topic.startswith("/") or "//" in topic or topic.endswith("/")):
                raise ValueError(f"{name}: {topic!r} is not an absolute ROS topic name")
        return {**DEFAULT_TOPICS, **v}

    def mount_matrices(self) -> dict[str, np.ndarray]:
        return {frame: mount.matrix() for frame, mount in self.mounts.items()}
