"""The ROS 2 bridge's core: our keys as ROS 2 samples, and rviz's ``/goal_pose`` as our goal.

Pure (no Zenoh): what it takes is declared (``INPUTS``) and what it gives is a goal (an
output of the key table) or :class:`RosSample` s, which the node (``node.py``) puts on
rmw_zenoh's keys.  The wire format is ``services/ros2/bridge.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from services.ros2 import bridge as b
from shared import messages as m
from shared.wiring import Input

#: our key -> (ROS topic, ROS type, converter) for each topic it goes out on
TOPICS: dict[str, list[tuple[str, str, Callable[[Any], Any]]]] = {}
for _key, _topic, _rostype, _convert in b.PUBLISHED:
    TOPICS.setdefault(_key, []).append((_topic, _rostype, _convert))


@dataclass(frozen=True)
class RosSample:
    """One sample for a ROS topic: CDR with its source timestamp (ns)."""

    topic: str
    rostype: str
    payload: bytes
    stamp: int


class Ros2Core:
    """Each message of a published key as the ROS samples of its topics; a ``/goal_pose``
    (CDR) as a goal, stamped in the stack's sensor time (the newest stamp the core has
    seen), when it is finite, in odom (or map) and within ``reach`` of the chair."""

    INPUTS = {"terrain/costmap": Input("on_costmap"), "odom": Input("on_odom"),
              "sensors/imu": Input("on_imu"), "comfort": Input("on_comfort"),
              "sensors/camera/image": Input("on_image", keep=1), "cmd_vel": Input("on_cmd_vel")}
    OUTPUTS = ("goal",)

    def __init__(self, reach: float):
        self.reach = reach
        self.chair = (0.0, 0.0)    # odom x, y: where odom starts (REP-105) until odom says
        self.now = 0               # the newest stamp seen: the stack's sensor time

    def _samples(self, key: str, msg: m.Stamped) -> list[RosSample]:
        self.now = max(self.now, msg.header.stamp)
        out = []
        for ros_topic, rostype, convert in TOPICS[key]:
            ros_msg = convert(msg)
            if ros_msg is not None:
                out.append(RosSample(ros_topic, rostype, b.serialize(ros_msg, rostype),
                                     msg.header.stamp))
        return out

    def on_costmap(self, msg: m.Costmap) -> list[RosSample]:
        return self._samples("terrain/costmap", msg)

    def on_odom(self, msg: m.Odometry) -> list[RosSample]:
        self.chair = (msg.pose.position.x, msg.pose.position.y)
        return self._samples("odom", msg)

    def on_imu(self, msg: m.Imu) -> list[RosSample]:
        return self._samples("sensors/imu", msg)

    def on_comfort(self, msg: m.Comfort) -> list[RosSample]:
        return self._samples("comfort", msg)

    def on_image(self, msg: m.Image) -> list[RosSample]:
        return self._samples("sensors/camera/image", msg)

    def on_cmd_vel(self, msg: m.TwistStamped) -> list[RosSample]:
        return self._samples("cmd_vel", msg)

    def on_goal_pose(self, payload: bytes, rostype: str) -> m.Goal:
        """A ``/goal_pose`` sample as our goal; ``ValueError`` says why not."""
        if not self.now:
            raise ValueError("no sensor time seen yet, nothing to stamp it with")
        try:
            pose = b.deserialize(payload, rostype)
        except Exception as exc:      # rosbags raises its own errors on bad CDR
            raise ValueError(f"not a {rostype}: {exc}") from None
        return b.goal_of(pose, self.now, self.chair, self.reach)
