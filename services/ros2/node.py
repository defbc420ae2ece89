"""The ROS 2 bridge's node: the core (``core.py``) on the bus, its samples on rmw_zenoh's keys
with their attachments and liveliness tokens, and ``/goal_pose`` samples into the core
(``rca ros2``; the wire format is ``services/ros2/bridge.py``)."""

from __future__ import annotations

import threading
from functools import partial

from services.planner.config import PlannerSettings
from services.ros2 import bridge as b
from services.ros2.core import Ros2Core, RosSample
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
        session = bus.session
        zid = str(session.info.zid())
        self._tokens = [session.liveliness().declare_token(b.node_token(domain, zid, 0, node))]
        self._pubs: dict[str, tuple] = {}
        self._seq = 0
        self._lock = threading.Lock()
        entity = 1
        for _key, ros_topic, rostype, _convert in b.PUBLISHED:
            ep = b.Endpoint(ros_topic, rostype, "MP", entity)
            gid = zid.encode()[:8].ljust(8, b"0") + entity.to_bytes(8, "little")
            self._pubs[ros_topic] = (session.declare_publisher(
                b.topic_key(domain, ros_topic, rostype, humble=humble)), gid)
            self._tokens.append(session.liveliness().declare_token(
                b.endpoint_token(domain, zid, 0, node, ep, humble)))
            entity += 1
        self.node = CoreNode(bus, self.core, emit=self._put)
        for ros_topic, (rostype, _ours) in b.SUBSCRIBED.items():
            ep = b.Endpoint(ros_topic, rostype, "MS", entity)
            self._tokens.append(session.liveliness().declare_token(
                b.endpoint_token(domain, zid, 0, node, ep, humble)))
            bus.subscribe_raw(b.topic_key(domain, ros_topic, rostype, hashed=False),
                              lambda _key, payload, rostype=rostype: self.node.call(
                                  GOAL_POSE, partial(self.core.on_goal_pose, rostype=rostype),
                                  payload))
            entity += 1

    def _put(self, sample: RosSample) -> None:
        zpub, gid = self._pubs[sample.topic]
        with self._lock:
            self._seq += 1
            seq = self._seq
        zpub.put(sample.payload, attachment=b.attachment(seq, sample.stamp, gid))

    def close(self) -> None:
        self.node.close()
        for token in self._tokens:
            token.undeclare()
        for zpub, _gid in self._pubs.values():
            zpub.undeclare()
