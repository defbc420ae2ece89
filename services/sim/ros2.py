"""The simulator as a ROS 2 robot (``rca sim --ros2``): the pure part.

As Gazebo behind its ROS bridge, the simulated chair then has only a ROS 2 interface: it
publishes its drivers' topics (the mapping table's, ``services/ros2/sensors.py``, on
``[ros2.topics]``' names) and drives from ``geometry_msgs/TwistStamped`` on ``[ros2]
cmd_vel``.  Its sensors sit where a real chair's do, in frames of their own that
``/tf_static`` gives: the IMU on its side (:data:`IMU_MOUNT`, 90 degrees about x), the
lidar above the seat, the camera's optical frame at the config's mount; like
``robot_state_publisher`` it says so once, on a transient-local ``/tf_static``.  So a stack that
drives it has gone through the whole boundary: TF, rotations, CDR, rmw_zenoh's keys.

Its ground truth and clock stay on the stack's keys (``sim/ground_truth``, ``clock``): the
simulator's oracle, which no real robot has, read only by whoever scores the run.
"""

from __future__ import annotations

import math

import numpy as np

from services.ros2 import bridge as b
from services.ros2 import sensors as s
from services.ros2.config import Ros2Settings
from services.ros2.sensors import BY_NAME
from shared import geometry
from shared import messages as m

IMU_FRAME, LIDAR_FRAME, CAMERA_FRAME = "imu_link", "lidar_link", "camera_optical_frame"
#: the IMU lies on its side, ahead of the axle: 90 degrees about x
IMU_MOUNT = geometry.transform(geometry.rpy_to_matrix(math.pi / 2, 0.0, 0.0), [0.1, 0.0, 0.3])
#: the lidar above the seat, looking forward
LIDAR_MOUNT = geometry.transform(np.eye(3), [0.2, 0.0, 0.9])


class SimRobot:
    """The sim core's messages as the robot's ROS samples, and its ``/cmd_vel`` as ours."""

    def __init__(self, camera_mount: np.ndarray, settings: Ros2Settings = Ros2Settings()):
        self.settings = settings
        self.base_frame = settings.base_frame
        self.camera_mount = camera_mount
        self._mounts_sent = False

    def topic(self, name: str) -> str:
        """The robot's topic of a mapping-table row (its default when the config reads none)."""
        return self.settings.topics.get(name) or BY_NAME[name].topic

    def advertised(self, jpeg: bool) -> list[tuple[str, str, bool]]:
        """(topic, ROS type, latched) of each topic the robot publishes."""
        names = ["compressed" if jpeg else "image", "camera_info", "imu", "points", "odom",
                 "tf_static"]
        return [(self.topic(n), BY_NAME[n].rostype, BY_NAME[n].latched) for n in names]

    def samples(self, msg: m.Message) -> list[tuple[str, object, int]]:
        """(topic, ROS message, stamp) for one of the core's sensor messages; the first goes
        after the mounts (once, latched)."""
        stamp = msg.header.stamp if isinstance(msg, m.Stamped) else 0
        out: list[tuple[str, object, int]] = []
        if not self._mounts_sent:
            self._mounts_sent = True
            out.append((self.topic("tf_static"), s.tf_out(stamp, [
                (self.base_frame, IMU_FRAME, IMU_MOUNT),
                (self.base_frame, LIDAR_FRAME, LIDAR_MOUNT),
                (self.base_frame, CAMERA_FRAME, self.camera_mount)]), stamp))
        return out + self._converted(msg, stamp)

    def _converted(self, msg: m.Message, stamp: int) -> list[tuple[str, object, int]]:
        if isinstance(msg, m.Imu):
            return [(self.topic("imu"), s.imu_out(msg, IMU_FRAME, IMU_MOUNT), stamp)]
        if isinstance(msg, m.Image):
            name = "compressed" if msg.encoding == "jpeg" else "image"
            return [(self.topic(name), s.image_out(msg, CAMERA_FRAME), stamp)]
        if isinstance(msg, m.CameraInfo):
            return [(self.topic("camera_info"), s.camera_info_out(msg, CAMERA_FRAME), stamp)]
        if isinstance(msg, m.PointCloud):
            return [(self.topic("points"), s.points_out(msg, LIDAR_FRAME, LIDAR_MOUNT), stamp)]
        if isinstance(msg, m.Odometry):
            odom = b.odometry(msg)
            odom.child_frame_id = self.base_frame
            return [(self.topic("odom"), odom, stamp)]
        return []

    @property
    def cmd_vel_type(self) -> str:
        return "geometry_msgs/msg/TwistStamped" if self.settings.cmd_vel_stamped \
            else "geometry_msgs/msg/Twist"

    def command(self, payload: bytes, now: int) -> m.TwistStamped:
        """A ``/cmd_vel`` sample as our command, stamped with its header (the base's clock),
        a plain ``Twist`` with the sim's time ``now``."""
        rostype = self.cmd_vel_type
        try:
            ros = b.deserialize(payload, rostype)
        except Exception as exc:      # rosbags raises its own errors on bad CDR
            raise ValueError(f"not a {rostype}: {exc}") from None
        tw = ros.twist if self.settings.cmd_vel_stamped else ros
        stamp = s.stamp_ns(ros.header) if self.settings.cmd_vel_stamped else now
        return m.TwistStamped.model_construct(
            header=m.Header(stamp=stamp, frame_id="base_link"),
            twist=m.Twist.model_construct(
                linear=m.Vector3.model_construct(x=float(tw.linear.x), y=0.0, z=0.0),
                angular=m.Vector3.model_construct(x=0.0, y=0.0, z=float(tw.angular.z))),
            state_stamp=0)
