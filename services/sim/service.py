"""The simulator's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="sim", watched=True, module="services.sim.__main__", source=True, order=70,
    help="the simulated wheelchair: camera, IMU, odometry, points",
    core="services.sim.core:SimCore", main_output="sensors/imu",
    other_output="sim/ground_truth",
    # started last: the sensors flow once every consumer listens
    # (with the vehicle's composition, as a ROS 2 robot on the far side of the boundary)
    launch=lambda a: None if a.no_sim else ["--scenario", a.scenario, "--speed", str(a.speed),
                                           "--seed", str(a.seed)]
    + (["--ros2"] if getattr(a, "vehicle", False) else []))
