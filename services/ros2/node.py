"""The ROS 2 bridge's node: the core (``core.py``) on the bus, its samples on rmw_zenoh's keys
(``graph.py``), and ``/goal_pose`` samples into the core (``rca ros2``; the wire format is
``services/ros2/bridge.py``)."""

from __future__ import annotations

from functools import partial

from services.planner.config import PlannerSettings
from services.ros2 import bridge as b
from services.ros2.core import Ros2Core, RosSample
from services.ros2.graph import RosGraph
from shared.wiring import CoreNode

GOAL_POSE = "/goal_pose"


class Ros2Bridge:
    """A :class:`Ros2Core` through ``CoreNode``: what it takes arrives through ``deliver``
    (converting runs on the bus's dispatcher, never in a Zenoh callback), its goals go out
    as ``goal`` and its ROS samples on the ROS keys.  A refused ``/goal_pose`` is counted
    (``refused /goal_pose``) and logged."""

    def __init__(self, bus, domain: int, node: str, humble: bool = False,
                 reach: float = PlannerSettings().route_size / 2):
        self.core = Ros2Core(reach)
        self.graph = RosGraph(bus, domain, node, humble)
        for _key, ros_topic, rostype, _convert in b.PUBLISHED:
            self.graph.advertise(ros_topic, rostype)
        self.node = CoreNode(bus, self.core, emit=self._put)
        for ros_topic, (rostype, _ours) in b.SUBSCRIBED.items():
            self.graph.subscribe(ros_topic, rostype, partial(
                self.node.call, GOAL_POSE, partial(self.core.on_goal_pose, rostype=rostype)))

    def _put(self, sample: RosSample) -> None:
        self.graph.put_cdr(sample.topic, sample.payload, sample.stamp)

    def close(self) -> None:
        self.node.close()
        self.graph.close()
