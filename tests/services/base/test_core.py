"""The base's rules (``services/base/core.py``) against each output the base drives: the fake
motor, and the ROS 2 base controller's ``TwistStamped`` and ``Twist``, read back with
pamoja-ros2's CDR reader (a decoder nobody here wrote).  The same rules inside the sim are
tested in ``tests/services/sim/test_core.py``."""

from __future__ import annotations

import math

import pytest
from pamoja import ros2  # the dev extra: rmw_zenoh keys and CDR by an implementation not ours

from services.base.config import BaseSettings
from services.base.core import BaseCore, MotorCommand
from services.base.motor import FakeMotor, ros_command
from services.ros2 import bridge as b
from shared import messages as m

TICK = 20_000_000          # ns: the motor's odometry at 50 Hz


def read_twist_stamped(data: bytes) -> tuple[int, float, float]:
    """(stamp ns, v, w) of a TwistStamped whose frame is base_link, with pamoja's reader."""
    r = ros2.CdrReader(list(data))
    sec, nanosec, length = r.read_i32(), r.read_u32(), r.read_u32()
    assert length == len("base_link") + 1
    for _ in range(3):                 # "base_link\0" and its padding, as words
        r.read_u32()
    lin = [r.read_f64() for _ in range(3)]
    ang = [r.read_f64() for _ in range(3)]
    return sec * 1_000_000_000 + nanosec, lin[0], ang[2]


class Rig:
    """A base in front of one output, ticked at 50 Hz of its own clock."""

    def __init__(self, output: str, settings: BaseSettings = BaseSettings()):
        self.output, self.s = output, settings
        self.core = BaseCore(settings, estop_window_s=1.0)
        self.motor = FakeMotor(settings, clock=lambda: self.t)
        self.t = 1_000_000_000
        self.v = self.w = 0.0                 # what the wheels were last told to do
        self.sent: list[MotorCommand] = []
        self.taken: list[MotorCommand] = []   # the commands taken, at the base's clock

    def send(self, cmd: MotorCommand | None) -> None:
        if cmd is None:
            return
        self.sent.append(cmd)
        if self.output == "fake":
            self.motor.send(cmd)
            self.v, self.w = self.motor.v, self.motor.w
        elif self.output == "twist":
            data = b.serialize(ros_command(cmd, stamped=False), "geometry_msgs/msg/Twist")
            (vx, _, _), (_, _, wz) = ros2.twist_from_cdr(list(data))
            self.v, self.w = vx, wz
        else:
            data = b.serialize(ros_command(cmd), "geometry_msgs/msg/TwistStamped")
            stamp, self.v, self.w = read_twist_stamped(data)
            assert stamp == cmd.stamp

    def twist(self, v: float, w: float = 0.0, age: float = 0.0) -> m.TwistStamped:
        return m.TwistStamped.model_construct(
            header=m.Header(stamp=self.t), state_stamp=max(1, self.t - int(age * 1e9)),
            twist=m.Twist.model_construct(linear=m.Vector3.model_construct(x=v, y=0.0, z=0.0),
                                          angular=m.Vector3.model_construct(x=0.0, y=0.0, z=w)))

    def run(self, seconds: float, cmd: tuple[float, float] | None = None) -> None:
        for _ in range(round(seconds * 1e9 / TICK)):
            self.t += TICK
            if self.output == "fake":
                self.motor.read(self.t)
            self.send(self.core.tick(self.t))         # the odometry reading, then a command
            if cmd is not None:
                taken = self.core.command(self.twist(*cmd))
                if taken is not None and not taken.braking:
                    self.taken.append(taken)
                self.send(taken)


OUTPUTS = ["fake", "twist_stamped", "twist"]


@pytest.mark.parametrize("output", OUTPUTS)
def test_commands_are_clipped_to_the_base_limits(output):
    rig = Rig(output)
    rig.run(3.0, cmd=(2.0, 3.0))
    assert rig.v == pytest.approx(rig.s.max_speed) and rig.w == pytest.approx(rig.s.max_yaw_rate)
    assert rig.core.counters["cmd_clipped"] == 150


@pytest.mark.parametrize("output", OUTPUTS)
def test_a_stale_or_non_finite_command_brakes_at_once(output):
    rig = Rig(output)
    rig.run(2.0, cmd=(1.0, 0.0))
    rig.send(rig.core.command(rig.twist(1.0, age=rig.s.max_command_age + 0.1)))
    assert rig.sent[-1].braking and rig.sent[-1].v == 0.0 and rig.core.counters["cmd_stale"] == 1
    rig.run(1.0, cmd=(1.0, 0.0))
    rig.send(rig.core.command(rig.twist(math.nan, 0.0)))
    assert rig.sent[-1].braking and rig.core.counters["cmd_refused"] == 1


@pytest.mark.parametrize("output", OUTPUTS)
def test_no_fresh_command_for_the_timeout_brakes(output):
    rig = Rig(output)
    rig.run(2.0, cmd=(1.0, 0.0))
    last = rig.taken[-1].stamp                         # the planner's last command
    moving = rig.v
    rig.run(1.0)                                       # the planner is gone
    first_brake = next(c for c in rig.sent if c.stamp > last and c.braking)
    held = [c for c in rig.sent if last < c.stamp < first_brake.stamp]
    timeout = int(rig.s.command_timeout * 1e9)
    assert all(c.v == pytest.approx(1.0) for c in held)            # held within the timeout
    assert held[-1].stamp - last <= timeout < first_brake.stamp - last   # and not a tick more
    assert rig.core.counters["cmd_timeouts"] == 1
    if output == "fake":
        assert rig.v < moving and rig.v == pytest.approx(max(0.0, moving - rig.s.brake_decel * (
            rig.t - first_brake.stamp) * 1e-9), abs=0.05)
    else:
        assert rig.v == 0.0


@pytest.mark.parametrize("output", OUTPUTS)
def test_the_estop_is_latched_and_holds_before_anything_leaves(output):
    rig = Rig(output)
    rig.run(2.0, cmd=(1.0, 0.0))
    engaged = rig.core.on_estop(m.EStop(header=m.Header(stamp=rig.t), engaged=True))
    assert engaged is not None and engaged.braking and engaged.v == 0.0   # zero, at once
    rig.send(engaged)
    n = len(rig.sent)
    rig.run(1.0, cmd=(1.0, 0.0))                        # commands keep coming: refused
    assert all(c.braking and c.v == 0.0 for c in rig.sent[n:])
    assert rig.core.counters["cmd_in_estop"] == 50
    assert rig.core.estop_state(m.EStopQuery(header=m.Header(stamp=0))).engaged
    engaged_at = rig.t - 1_000_000_000
    for stale in (engaged_at - 1, rig.t - 1_500_000_000, rig.t + 1_500_000_000):
        rig.core.on_estop(m.EStop(header=m.Header(stamp=stale), engaged=False))
    rig.run(0.5, cmd=(1.0, 0.0))
    assert rig.core.counters["estop_releases_refused"] == 3 and rig.sent[-1].v == 0.0
    rig.core.on_estop(m.EStop(header=m.Header(stamp=rig.t), engaged=False))
    rig.run(1.0, cmd=(1.0, 0.0))
    state = rig.core.estop_state(m.EStopQuery(header=m.Header(stamp=0)))
    assert not state.engaged and state.header.stamp == rig.t      # the base's clock
    assert rig.sent[-1].v == pytest.approx(1.0) and not rig.sent[-1].braking


def test_before_its_first_odometry_the_base_takes_no_command_and_no_release():
    core = BaseCore(BaseSettings(), estop_window_s=1.0)
    assert core.command(Rig("fake").twist(0.5)) is None and core.counters["cmd_before_clock"] == 1
    assert core.on_estop(m.EStop(header=m.Header(stamp=5), engaged=True)).braking
    assert core.on_estop(m.EStop(header=m.Header(stamp=6), engaged=False)) is None
    assert core.estop.engaged and core.counters["estop_releases_refused"] == 1
    assert core.tick(1_000).braking


def test_a_base_clock_that_goes_back_starts_over_and_keeps_the_estop():
    rig = Rig("fake")
    rig.run(1.0, cmd=(1.0, 0.0))
    rig.core.on_estop(m.EStop(header=m.Header(stamp=rig.t), engaged=True))
    rig.t = 0                                        # the base controller restarted
    rig.run(0.2)
    assert rig.core.estop.engaged and rig.sent[-1].v == 0.0
    rig.core.on_estop(m.EStop(header=m.Header(stamp=rig.t), engaged=False))   # its new clock
    rig.run(0.2, cmd=(0.5, 0.0))
    assert not rig.core.estop.engaged and rig.sent[-1].v == pytest.approx(0.5)
