"""The drivers bridge's node: the robot's ROS 2 topics (rmw_zenoh) into the core, its messages
out on the stack's sensor keys.  Each topic's samples are handed to the bus's dispatcher (the
camera and points keep the newest only), never converted in a Zenoh callback."""

from __future__ import annotations

from functools import partial

from services.drivers.core import DriversCore
from services.ros2.graph import RosGraph
from shared.wiring import CoreNode


class DriversNode:
    def __init__(self, bus, core: DriversCore, domain: int = 0, node: str = "rca_drivers"):
        self.core = core
        self.node = CoreNode(bus, core)
        self.graph = RosGraph(bus, domain, node)
        for sensor, topic in core.subscriptions():
            handler = partial(self.node.call, topic, partial(core.on_sample, sensor.name))
            self.graph.subscribe(topic, sensor.rostype, handler, keep=1 if sensor.bulk else None,
                                 bulk=sensor.bulk, latched=sensor.latched)

    def close(self) -> None:
        self.graph.close()
        self.node.close()
