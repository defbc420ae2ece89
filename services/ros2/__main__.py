"""``rca ros2 [--domain 0] [--node rca]``: the stack on ROS 2's wire (rmw_zenoh), no ROS needed.

ROS 2 on rmw_zenoh (Jazzy and later) sees a node ``/rca`` publishing ``/rca/costmap``
(``nav_msgs/msg/OccupancyGrid`` in base_link, cost 0-100, unknown -1), ``/odom``,
``/imu``, ``/rca/comfort`` (``std_msgs/msg/Float32MultiArray``: the window PMI z, roll,
pitch, yaw), ``/camera/image/compressed`` and ``/cmd_vel`` (what the planner commands),
and subscribing to ``/goal_pose`` (rviz's 2D Goal Pose, odom frame) which becomes our
``goal``.  Point your ROS machine's zenoh router at the chair's router (``connect``
in its config) and ``ros2 topic list`` shows them.  The wire format is rmw_zenoh's
``docs/design.md`` (``services/ros2/bridge.py``); it was checked against rosbags'
CDR and type hashes and the design's examples, not against a live ROS 2 graph.
With ``--humble`` it publishes as Humble's rmw_zenoh does (no type hash in the keys and
tokens); a Humble publisher's ``/goal_pose`` is accepted either way.

On the secure bus (``--certs``, ``rca up --secure --ros2``) it connects as ``ros2``, the
one identity with rules on the ROS domain's keys: connect the ROS machine's zenoh router
with the ``ros2`` certificate, and nobody else sees the topics or can put ``/goal_pose``.
A ``/goal_pose`` becomes a goal only when it deserialises as ``geometry_msgs/msg/PoseStamped``,
is in ``odom`` (or ``map``, taken as odom) and finite; anything else is refused and counted.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading

from services.planner.config import PlannerSettings
from shared import messages as m
from shared.service import add_bus_arguments

log = logging.getLogger("rca.ros2")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)),
                        help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 0)")
    parser.add_argument("--node", default="rca", help="the node's name in the ROS graph")
    parser.add_argument("--humble", action="store_true", help="publish as Humble's rmw_zenoh "
                        "does: no type hash in the keys and liveliness tokens")
    add_bus_arguments(parser)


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


def run(args: argparse.Namespace) -> int:
    from shared.service import run_service

    def make(bus, cfg):
        reach = cfg.section("planner", PlannerSettings).route_size / 2
        bridge = Ros2Bridge(bus, args.domain, args.node, args.humble, reach)
        print(f"rca ros2: node /{args.node} on ROS domain {args.domain} (rmw_zenoh)", flush=True)
        return bridge

    return run_service("ros2", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["ros2", *sys.argv[1:]]))
