"""``rca base [--motor ros2|fake]``: the only process that moves a wheel on a vehicle.

The base's rules (``[base]``: clipping, stale-command refusal, timeout brake, the latched
estop, ``base/estop`` answered) between the planner's ``cmd_vel`` and the motors:

- ``--motor ros2`` (default): the robot's base controller over rmw_zenoh,
  ``geometry_msgs/TwistStamped`` on ``[ros2] cmd_vel`` (``cmd_vel_stamped = false``: plain
  ``Twist``), at each of the robot's ``/odom`` readings (``[ros2.topics] odom``), whose
  stamps are the base's clock;
- ``--motor fake``: a motor that only follows, for trying the stack with no hardware.
"""

from __future__ import annotations

import argparse
import sys

from services.ros2.graph import add_domain_argument
from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--motor", choices=["ros2", "fake"], default="ros2",
                        help="what the base drives (default: a ROS 2 base controller)")
    add_domain_argument(parser, "--motor ros2: ")
    parser.add_argument("--node", default="rca_base", help="--motor ros2: the node's name")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.base.config import BaseSettings
    from services.base.core import BaseCore
    from services.base.motor import FakeMotor, Motor, Ros2Motor
    from services.base.node import BaseNode
    from services.ros2.config import Ros2Settings

    def make(bus, cfg):
        motor: Motor
        if args.motor == "fake":
            motor = FakeMotor(cfg.section("base", BaseSettings), rate_hz=cfg.rates.odom_hz)
        else:
            ros = cfg.section("ros2", Ros2Settings)
            motor = Ros2Motor(bus, args.domain, args.node, ros.cmd_vel, ros.cmd_vel_stamped,
                              ros.topics["odom"])
        node = BaseNode(bus, BaseCore.from_config(cfg), motor)
        print(f"rca base: driving the {args.motor} motor", flush=True)
        return node

    return run_service("base", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["base", *sys.argv[1:]]))
