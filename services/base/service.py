"""The base service's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="base", module="services.base.__main__", order=45,
    help="the base's rules (estop, clipping, timeouts) in front of the motors",
    core="services.base.core:BaseCore",
    section=("base", "services.base.config:BaseSettings"),
    # on the vehicle's composition only: elsewhere the sim is the base
    launch=lambda a: ["--motor", "ros2"] if getattr(a, "vehicle", False) else None)
