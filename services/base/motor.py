"""What ``rca base`` drives: a motor interface with a clock, and the two it ships with.

A motor reads its odometry (the base's clock: each reading's stamp) and takes a velocity.
``start(on_clock)`` makes it call ``on_clock(stamp_ns)`` at each reading; the base answers
with the :class:`~services.base.core.MotorCommand` for that time, handed to ``send``.

- :class:`Ros2Motor`: a ROS 2 base controller over rmw_zenoh, e.g. Jazzy's
  ``diff_drive_controller``: ``geometry_msgs/TwistStamped`` (or plain ``Twist``) on
  ``[ros2] cmd_vel``, its clock the robot's own ``/odom`` (read directly, not through the
  drivers bridge, so the base keeps its clock and brakes if the bridge dies);
- :class:`FakeMotor`: a motor for tests and bench runs with no hardware: it follows what
  it is sent at the base's acceleration limits and reads out at ``rate_hz`` in the clock
  it is given (the system clock by default, as a vehicle's drivers stamp).
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

from services.base.config import BaseSettings
from services.base.core import MotorCommand


class Motor(ABC):
    @abstractmethod
    def start(self, on_clock: Callable[[int], None]) -> None:
        """Call ``on_clock(stamp_ns)`` at each odometry reading, on a thread that may block."""

    @abstractmethod
    def send(self, command: MotorCommand) -> None:
        """Set the wheels' velocity."""

    @abstractmethod
    def close(self) -> None:
        """Stop reading; the motor keeps the last command only as long as its own timeout."""


class FakeMotor(Motor):
    def __init__(self, settings: BaseSettings = BaseSettings(), rate_hz: float = 50.0,
                 clock: Callable[[], int] = time.time_ns):
        self.settings, self.period, self.clock = settings, 1.0 / rate_hz, clock
        self.v = self.w = 0.0
        self._target = MotorCommand(0, 0.0, 0.0, True)
        self._last: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, on_clock: Callable[[int], None]) -> None:
        def run() -> None:
            while not self._stop.wait(self.period):
                now = self.clock()
                self.read(now)
                on_clock(now)

        self._thread = threading.Thread(target=run, name="rca-base-fake-motor", daemon=True)
        self._thread.start()

    def read(self, now: int) -> None:
        """An odometry reading at ``now``: the wheels have moved toward what they were
        sent, at the base's limits, over the time since the last."""
        with self._lock:
            dt = 0.0 if self._last is None else max(0.0, (now - self._last) * 1e-9)
            self._last = now
            target = self._target
        rate = self.settings.brake_decel if target.braking else self.settings.max_accel
        step = rate * dt
        self.v += max(-step, min(step, target.v - self.v))
        self.w = 0.0 if target.braking else target.w

    def send(self, command: MotorCommand) -> None:
        with self._lock:
            self._target = command

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class Ros2Motor(Motor):
    """A base controller on ROS 2: commands out on ``cmd_vel``, the clock from ``odom``."""

    def __init__(self, bus, domain: int = 0, node: str = "rca_base", cmd_vel: str = "/cmd_vel",
                 stamped: bool = True, odom: str = "/odom"):
        from services.ros2.graph import RosGraph

        self.graph = RosGraph(bus, domain, node)
        self.topic, self.stamped, self.odom = cmd_vel, stamped, odom
        self.rostype = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
        self.graph.advertise(cmd_vel, self.rostype)

    def start(self, on_clock: Callable[[int], None]) -> None:
        from services.ros2 import bridge as b
        from services.ros2.sensors import stamp_ns

        def on_odom(payload: bytes) -> None:
            try:
                stamp = stamp_ns(b.deserialize(payload, "nav_msgs/msg/Odometry").header)
            except Exception as exc:     # rosbags raises its own errors on bad CDR
                raise ValueError(f"{self.odom}: not a nav_msgs/msg/Odometry: {exc}") from None
            on_clock(stamp)

        self.graph.subscribe(self.odom, "nav_msgs/msg/Odometry", on_odom, keep=1)

    def send(self, command: MotorCommand) -> None:
        self.graph.put(self.topic, ros_command(command, self.stamped), command.stamp)

    def close(self) -> None:
        self.graph.close()


def ros_command(command: MotorCommand, stamped: bool = True):
    """A motor command as ``geometry_msgs/msg/TwistStamped`` (in base_link, stamped with the
    base's clock), or plain ``Twist``."""
    from services.ros2 import bridge as b

    t = b.typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    twist = t["geometry_msgs/msg/Twist"](linear=vec(x=command.v, y=0.0, z=0.0),
                                         angular=vec(x=0.0, y=0.0, z=command.w))
    if not stamped:
        return twist
    return t["geometry_msgs/msg/TwistStamped"](
        header=t["std_msgs/msg/Header"](stamp=b.ros_time(command.stamp), frame_id="base_link"),
        twist=twist)
