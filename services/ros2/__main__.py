"""``rca ros2 [--domain 0] [--node rca]``: the stack on ROS 2's wire (rmw_zenoh), no ROS needed.

ROS 2 on rmw_zenoh (Jazzy and later) sees a node ``/rca`` publishing ``/rca/costmap``
(``nav_msgs/msg/OccupancyGrid`` in base_link, cost 0-100, unknown -1), ``/rca/odom``,
``/rca/imu``, ``/rca/comfort`` (``std_msgs/msg/Float32MultiArray``: the window PMI z, roll,
pitch, yaw), ``/rca/camera/image/compressed`` and ``/rca/cmd_vel`` (what the planner
commands; under ``/rca/``, never the robot's own topics, which ``rca drivers`` reads),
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
is in ``odom`` (or ``map``, taken as odom), finite, and within the map: the planner's route
memory, ``route_size`` square around the chair; anything else is refused and counted.
"""

from __future__ import annotations

import argparse
import sys

from services.ros2.graph import add_domain_argument
from shared.service import add_bus_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    add_domain_argument(parser)
    parser.add_argument("--node", default="rca", help="the node's name in the ROS graph")
    parser.add_argument("--humble", action="store_true", help="publish as Humble's rmw_zenoh "
                        "does: no type hash in the keys and liveliness tokens")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.planner.config import PlannerSettings
    from services.ros2.node import Ros2Bridge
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
