"""The ROS 2 bridge's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="ros2", module="services.ros2.__main__", order=60,
    help="the stack on ROS 2's wire (rmw_zenoh), no ROS needed",
    core="services.ros2.core:Ros2Core",
    launch=lambda a: None if a.ros2 is None else ["--domain", str(a.ros2)])
