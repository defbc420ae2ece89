"""The ROS 2 bridge's manifest entry (``shared/manifest.py``).  It owns ``[ros2]``, the vehicle's
ROS 2 boundary, which ``rca drivers``, ``rca base`` and ``rca sim --ros2`` read too."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="ros2", module="services.ros2.__main__", order=60,
    help="the stack on ROS 2's wire (rmw_zenoh), no ROS needed",
    core="services.ros2.core:Ros2Core",
    section=("ros2", "services.ros2.config:Ros2Settings"),
    launch=lambda a: None if a.ros2 is None else ["--domain", str(a.ros2)],
    up_option=("--ros2", {"nargs": "?", "const": 0, "type": int, "metavar": "DOMAIN",
                          "help": "also put the stack on ROS 2's wire (rca ros2, default "
                          "domain 0)"}))
