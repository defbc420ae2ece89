"""The drivers bridge's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="drivers", module="services.drivers.__main__", source=True, order=65,
    help="a robot's ROS 2 sensors in: camera, IMU, points, odometry, TF",
    core="services.drivers.core:DriversCore", main_output="sensors/imu",
    # on the vehicle's composition only: elsewhere the sim publishes the sensors
    launch=lambda a: [] if getattr(a, "vehicle", False) else None)
