"""``rca drivers [--domain 0] [--list]``: a robot's ROS 2 sensors in, on the stack's keys.

Reads the robot's drivers over rmw_zenoh (no ROS needed here): ``sensor_msgs/Image``
(rgb8, bgr8, mono8) or ``CompressedImage`` (JPEG), ``CameraInfo``, ``Imu``, ``PointCloud2``,
``nav_msgs/Odometry`` and ``/tf`` + ``/tf_static``, on the topics of ``[ros2.topics]``
(``--list`` prints the mapping table), and publishes ``sensors/*`` and ``odom`` as the
``drivers`` identity, in base_link (``services/ros2/sensors.py``: the frame rules), stamped
with the ROS header stamps.  A sample it cannot take is refused, counted per topic in its
stats (``rca status``) and logged; the rest go on.
"""

from __future__ import annotations

import argparse
import sys

from services.ros2.graph import add_domain_argument
from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    add_domain_argument(parser)
    parser.add_argument("--node", default="rca_drivers", help="the node's name in the ROS graph")
    parser.add_argument("--list", action="store_true",
                        help="print the mapping table (with this config's topics) and exit")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.drivers.core import DriversCore
    from services.drivers.node import DriversNode

    if args.list:
        from services.ros2.config import Ros2Settings
        from services.ros2.sensors import SENSORS
        from shared.service import tool_config

        topics = tool_config(args, "rca drivers").section("ros2", Ros2Settings).topics
        print("| name | topic | ROS type | key | frames |\n|---|---|---|---|---|")
        for s in SENSORS:
            print(f"| {s.name} | {topics[s.name] or '(not read)'} | {s.rostype} | "
                  f"{s.key or '-'} | {s.frame_rule} |")
        return 0

    def make(bus, cfg):
        node = DriversNode(bus, DriversCore.from_config(cfg), args.domain, args.node)
        print(f"rca drivers: node /{args.node} on ROS domain {args.domain} reads "
              + ", ".join(t for _s, t in node.core.subscriptions()), flush=True)
        return node

    return run_service("drivers", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["drivers", *sys.argv[1:]]))
