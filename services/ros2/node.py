"""The ROS 2 bridge's node: our keys out as rmw_zenoh topics, ``/goal_pose`` in as ``goal``
(``rca ros2``; the wire format is ``services/ros2/bridge.py``)."""

from __future__ import annotations

import logging
import threading

from services.planner.config import PlannerSettings
from shared import messages as m

log = logging.getLogger("rca.ros2")


class Ros2Bridge:
    """Our keys -> ROS topics (CDR, attachment, liveliness); ``/goal_pose`` -> ``goal``.
    Converting runs on the bus's dispatcher, never in a Zenoh callback."""

    def __init__(self, bus, domain: int, node: str, humble: bool = False,
                 reach: float = PlannerSettings().route_size / 2):
        from services.ros2 import bridge as b

        self.bus, self.domain, self.node, self.reach = bus, domain, node, reach
        self.chair = (0.0, 0.0)      # odom x, y: where odom starts (REP-105) until /odom says
        session = bus.session
        zid = str(session.info.zid())
        self._tokens = [session.liveliness().declare_token(b.node_token(domain, zid, 0, node))]
        self._pubs: dict[str, list[tuple]] = {}
        self._seq = 0
        self._lock = threading.Lock()
        self.refused = 0
        entity = 1
        for key, ros_topic, rostype, convert in b.PUBLISHED:
            ep = b.Endpoint(ros_topic, rostype, "MP", entity)
            gid = zid.encode()[:8].ljust(8, b"0") + entity.to_bytes(8, "little")
            zpub = session.declare_publisher(b.topic_key(domain, ros_topic, rostype,
                                                         humble=humble))
            self._pubs.setdefault(key, []).append((zpub, rostype, convert, gid))
            self._tokens.append(session.liveliness().declare_token(
                b.endpoint_token(domain, zid, 0, node, ep, humble)))
            entity += 1
        for key in self._pubs:
            bus.subscribe(key, lambda msg, key=key: self._publish(key, msg),
                          keep=1 if key == "sensors/camera/image" else None)
        self._goal = bus.publisher("goal")
        for ros_topic, (rostype, _ours) in b.SUBSCRIBED.items():
            ep = b.Endpoint(ros_topic, rostype, "MS", entity)
            self._tokens.append(session.liveliness().declare_token(
                b.endpoint_token(domain, zid, 0, node, ep, humble)))
            bus.subscribe_raw(b.topic_key(domain, ros_topic, rostype, hashed=False),
                              lambda key, payload, rostype=rostype: self._on_goal(payload,
                                                                                   rostype))
            entity += 1
        bus.add_counters(lambda: {"refused_from_ros": self.refused})

    def _publish(self, key: str, msg: m.Stamped) -> None:
        from services.ros2 import bridge as b

        if isinstance(msg, m.Odometry):
            self.chair = (msg.pose.position.x, msg.pose.position.y)
        for zpub, rostype, convert, gid in self._pubs[key]:
            ros_msg = convert(msg)
            if ros_msg is None:
                continue
            with self._lock:
                self._seq += 1
                seq = self._seq
            zpub.put(b.serialize(ros_msg, rostype),
                     attachment=b.attachment(seq, msg.header.stamp, gid))

    def _on_goal(self, payload: bytes, rostype: str) -> None:
        """A ROS /goal_pose, stamped in the stack's sensor time (the newest stamp the bridge
        has seen) and put as the goal."""
        from services.ros2 import bridge as b
        try:
            now = self.bus.sensor_now
            if not now:
                raise ValueError("no sensor time seen yet, nothing to stamp it with")
            goal = b.goal_of(b.deserialize(payload, rostype), now, self.chair, self.reach)
        except Exception as exc:          # a bad CDR payload or frame: counted, not fatal
            self.refused += 1
            log.warning("ros2: refused a /goal_pose: %s", exc)
            return
        self._goal.put(goal)

    def close(self) -> None:
        for token in self._tokens:
            token.undeclare()
        for pubs in self._pubs.values():
            for zpub, *_ in pubs:
                zpub.undeclare()
