"""The vehicle boundary as processes: ``rca drivers`` and ``rca base --motor ros2`` on a router,
the test playing the ROS 2 robot on rmw_zenoh's keys (assembled by pamoja-ros2, samples
written by pamoja-ros2 and rosbags) and the planner and the user on the stack's keys.

Every step waits for what it caused, in the robot's own clock: the base answers each
``/odom`` reading with one command stamped with it, so the timeout is measured in stamps."""

from __future__ import annotations

import math
import subprocess
import sys
import threading

import numpy as np
import pytest
from pamoja import ros2  # the dev extra: rmw_zenoh keys and CDR by an implementation not ours

from services.ros2 import bridge as b
from shared import geometry
from shared import messages as m
from shared.bus import Bus
from tests.conftest import free_port, loopback_config, read_until, wait_until
from tests.services.base.test_core import read_twist_stamped
from tests.services.drivers.test_core import (
    SIDEWAYS,
    T,
    _cloud,
    cdr,
    header,
    pamoja_imu,
    pamoja_odometry,
    tf,
)
from tests.stack import ROOT

pytestmark = pytest.mark.integration          # real processes on a real router
RCA = [sys.executable, "-m", "services.cli"]


def ros_key(topic: str, rostype: str) -> str:
    """The key an rmw_zenoh publisher of Jazzy puts ``topic`` on, by pamoja-ros2's rules."""
    rihs = b.typestore().hash_rihs01(rostype)
    key = ros2.entity_key(0, topic, rostype, rihs)
    assert key is not None
    return key


class Robot:
    """The test as a ROS 2 robot: its publishers, and the base's commands it receives."""

    def __init__(self, session):
        self.session = session
        self.pubs: dict[str, object] = {}
        self.commands: list[tuple[int, float, float]] = []
        self.arrived = threading.Condition()
        self.cmd_keys: set[str] = set()
        self._sub = session.declare_subscriber(
            "0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/*", self._on_cmd)
        self._seq = 0

    def _on_cmd(self, sample) -> None:
        with self.arrived:
            self.cmd_keys.add(str(sample.key_expr))
            self.commands.append(read_twist_stamped(sample.payload.to_bytes()))
            self.arrived.notify_all()

    def put(self, topic: str, rostype: str, payload: bytes, stamp: int = 0) -> None:
        if topic not in self.pubs:
            self.pubs[topic] = self.session.declare_publisher(ros_key(topic, rostype))
        self._seq += 1
        self.pubs[topic].put(payload, attachment=b.attachment(self._seq, stamp, bytes(16)))

    def odom(self, t: int) -> tuple[int, float, float]:
        """One odometry reading at ``t``: the base's command for it."""
        self.put("/odom", "nav_msgs/msg/Odometry", pamoja_odometry(t, 0.0, 0.0), t)
        with self.arrived:
            assert self.arrived.wait_for(lambda: any(c[0] == t for c in self.commands), 10), t
            return next(c for c in self.commands if c[0] == t)

    def close(self) -> None:
        self._sub.undeclare()
        for pub in self.pubs.values():
            pub.undeclare()


@pytest.fixture(scope="module")
def boundary():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL,
                              cwd=ROOT)
    procs = [subprocess.Popen(RCA + [name, *extra, "--connect", endpoint], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, cwd=ROOT)
             for name, extra in (("drivers", []), ("base", ["--motor", "ros2"]))]
    try:
        read_until(procs[0].stdout, "rca drivers: node /rca_drivers")
        read_until(procs[1].stdout, "rca base: driving the ros2 motor")
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            assert wait_until(lambda: {"drivers", "base"} <= set(bus.alive(0.5)), 20)
            robot = Robot(bus.session)
            try:
                yield endpoint, bus, robot
            finally:
                robot.close()
    finally:
        for p in (*procs, router):
            p.terminate()
            p.wait(timeout=20)


def test_a_robots_ros2_sensors_reach_the_stack_in_base_link_and_bad_ones_are_named(boundary):
    endpoint, bus, robot = boundary
    got: dict[str, list] = {"imu": [], "odom": [], "image": [], "points": []}
    for name, key in (("imu", "sensors/imu"), ("odom", "odom"), ("image", "sensors/camera/image"),
                      ("points", "sensors/points")):
        bus.subscribe(key, got[name].append)
    stats: list[m.Stats] = []
    bus.subscribe("stats/drivers", stats.append)
    mount = geometry.transform(SIDEWAYS, [0.1, 0.0, 0.3])
    lidar = geometry.transform(np.eye(3), [0.2, 0.0, 0.9])
    tf_msg = cdr(b.typestore().types["tf2_msgs/msg/TFMessage"](
        transforms=[*b.deserialize(tf("base_link", "imu_link", mount), "tf2_msgs/msg/TFMessage")
                    .transforms, *b.deserialize(tf("base_link", "lidar_link", lidar),
                                                "tf2_msgs/msg/TFMessage").transforms]),
        "tf2_msgs/msg/TFMessage")
    t0 = 10_000_000_000
    up = SIDEWAYS.T @ np.array([0.0, 0.0, 9.81])
    image = T["sensor_msgs/msg/Image"](header=header(t0, "camera"), height=4, width=4,
                                       encoding="rgb8", is_bigendian=0, step=12,
                                       data=np.full(48, 7, np.uint8))
    yuv = T["sensor_msgs/msg/Image"](header=header(t0, "camera"), height=2, width=2,
                                     encoding="yuv422", is_bigendian=0, step=4,
                                     data=np.zeros(8, np.uint8))
    # TF first (keys are not ordered across each other): until the bridge says it has it
    assert wait_until(lambda: robot.put("/tf_static", "tf2_msgs/msg/TFMessage", tf_msg) or (
        stats and stats[-1].counters.get("tf_links", 0) >= 2), 20), stats[-1:]
    robot.put("/imu/data", "sensor_msgs/msg/Imu", pamoja_imu(t0, "imu_link", [0, 0, 0], up), t0)
    assert wait_until(lambda: got["imu"], 20)

    def refused(topic: str) -> bool:
        return bool(stats) and bool(stats[-1].counters.get(f"refused {topic}"))

    # the camera and the points keep only their newest sample: each bad one is waited for
    robot.put("/imu/data", "sensor_msgs/msg/Imu", pamoja_imu(t0 + 1, "imu_link", [math.nan, 0, 0],
                                                             up), t0 + 1)
    robot.put("/camera/image_raw", "sensor_msgs/msg/Image", cdr(yuv, "sensor_msgs/msg/Image"))
    assert wait_until(lambda: refused("/camera/image_raw"), 20), stats[-1:]
    robot.put("/points", "sensor_msgs/msg/PointCloud2", _cloud("velodyne", np.zeros((2, 3)), t0))
    assert wait_until(lambda: refused("/points") and refused("/imu/data"), 20), stats[-1:]
    robot.put("/camera/image_raw", "sensor_msgs/msg/Image", cdr(image, "sensor_msgs/msg/Image"))
    robot.put("/points", "sensor_msgs/msg/PointCloud2",
              _cloud("lidar_link", np.array([[1.0, 0.0, -0.9]]), t0))
    assert wait_until(lambda: got["image"] and got["points"], 20)
    imu = got["imu"][-1]
    assert imu.header.frame_id == "base_link" and imu.header.stamp == t0
    assert imu.linear_acceleration.as_array() == pytest.approx([0, 0, 9.81], abs=1e-6)
    assert got["image"][-1].to_rgb().max() == 7 and got["image"][-1].header.stamp == t0
    assert np.allclose(got["points"][-1].points, [[1.2, 0.0, 0.0]], atol=1e-6)
    status = subprocess.run(RCA + ["status", "--connect", endpoint, "--wait", "1.5"],
                            capture_output=True, text=True, cwd=ROOT, timeout=60)
    line = next(x for x in status.stdout.splitlines() if x.startswith("drivers:"))
    for name in ("refused /camera/image_raw 1", "refused /imu/data 1", "refused /points 1"):
        assert name in line, status.stdout
    tokens = [str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**",
                                                                       timeout=2.0) if r.ok]
    assert any(t.endswith("/NN/%/%/rca_drivers") for t in tokens)
    assert any("/MS/%/%/rca_drivers/%imu%data/sensor_msgs::msg::dds_::Imu_/RIHS01_" in t
               for t in tokens)


def test_the_base_holds_a_command_brakes_on_timeout_and_latches_the_estop(boundary):
    endpoint, bus, robot = boundary
    cmd_pub, estop_pub = bus.publisher("cmd_vel", block=True), bus.publisher("estop", block=True)
    assert wait_until(lambda: cmd_pub.matched and estop_pub.matched, 20)
    t = 50_000_000_000
    tick = 20_000_000
    assert robot.odom(t)[1:] == (0.0, 0.0)                 # no command yet: stopped
    n = len(robot.commands)
    cmd_pub.put(m.TwistStamped(header=m.Header(stamp=t), state_stamp=t,
                               twist=m.Twist(linear=m.Vector3(x=2.0), angular=m.Vector3(z=0.2))))
    with robot.arrived:                                     # taken at once, clipped to 1.2 m/s
        assert robot.arrived.wait_for(lambda: len(robot.commands) > n, 10)
    assert robot.commands[n] == (t, pytest.approx(1.2), pytest.approx(0.2))
    held = [robot.odom(t + i * tick) for i in range(1, 26)]   # 0.5 s of odometry
    assert all(c[1] == pytest.approx(1.2) for c in held)
    assert robot.odom(t + 26 * tick)[1:] == (0.0, 0.0)     # 0.52 s: the planner is gone: brake
    assert {k.rsplit("/", 1)[1] for k in robot.cmd_keys} == {
        b.typestore().hash_rihs01("geometry_msgs/msg/TwistStamped")}
    t += 30 * tick
    robot.odom(t)
    n = len(robot.commands)
    cmd_pub.put(m.TwistStamped(header=m.Header(stamp=t), state_stamp=t,
                               twist=m.Twist(linear=m.Vector3(x=0.5))))
    with robot.arrived:
        assert robot.arrived.wait_for(lambda: len(robot.commands) > n, 10)
    t += tick
    assert robot.odom(t)[1] == pytest.approx(0.5)
    n = len(robot.commands)
    estop_pub.put(m.EStop(header=m.Header(stamp=0), engaged=True, reason="test"))
    with robot.arrived:                                     # zero at once, before any tick
        assert robot.arrived.wait_for(lambda: len(robot.commands) > n, 10)
    assert robot.commands[n][1:] == (0.0, 0.0)
    state = bus.request("base/estop", m.EStopQuery(header=m.Header(stamp=0)))
    assert state.engaged and state.header.stamp >= 50_000_000_000    # the robot's clock
    cmd_pub.put(m.TwistStamped(header=m.Header(stamp=t), state_stamp=t,
                               twist=m.Twist(linear=m.Vector3(x=0.5))))
    assert robot.odom(t + tick)[1] == 0.0 and robot.odom(t + 2 * tick)[1] == 0.0
    release = subprocess.run(RCA + ["estop", "--release", "--connect", endpoint], text=True,
                             capture_output=True, cwd=ROOT, timeout=60)
    assert "released (the base confirms)" in release.stdout, release.stdout + release.stderr
    t += 3 * tick
    robot.odom(t)
    n = len(robot.commands)
    cmd_pub.put(m.TwistStamped(header=m.Header(stamp=t), state_stamp=t,
                               twist=m.Twist(linear=m.Vector3(x=0.5))))
    with robot.arrived:                                     # commands pass again
        assert robot.arrived.wait_for(lambda: len(robot.commands) > n, 10)
    assert robot.commands[n][1] == pytest.approx(0.5) and robot.odom(t + tick)[1] == 0.5


def test_a_bridge_started_after_a_latched_tf_static_still_gets_the_mounts():
    """``/tf_static`` published once, transient local (zenoh-ext's advanced publisher with a
    cache, as rmw_zenoh publishes it for robot_state_publisher), before the bridge starts."""
    import zenoh.ext

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL,
                              cwd=ROOT)
    drivers = None
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            latched = zenoh.ext.declare_advanced_publisher(
                bus.session, ros_key("/tf_static", "tf2_msgs/msg/TFMessage"),
                cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True,
                sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None,
                                                                    sporadic_heartbeat=None))
            latched.put(tf("base_link", "imu_link", geometry.transform(SIDEWAYS, [0, 0, 0])),
                        attachment=b.attachment(1, 0, bytes(16)))
            imus: list[m.Imu] = []
            bus.subscribe("sensors/imu", imus.append)
            drivers = subprocess.Popen(RCA + ["drivers", "--connect", endpoint],
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True, cwd=ROOT)
            read_until(drivers.stdout, "rca drivers: node /rca_drivers")
            assert wait_until(lambda: "drivers" in bus.alive(0.5), 20)
            robot = Robot(bus.session)
            up = SIDEWAYS.T @ np.array([0.0, 0.0, 9.81])
            try:
                assert wait_until(lambda: robot.put("/imu/data", "sensor_msgs/msg/Imu",
                                                    pamoja_imu(1_000, "imu_link", [0, 0, 0], up),
                                                    1_000) or imus, 20)
            finally:
                robot.close()
                latched.undeclare()
            assert imus[0].linear_acceleration.as_array() == pytest.approx([0, 0, 9.81], abs=1e-6)
    finally:
        for p in (drivers, router):
            if p is not None:
                p.terminate()
                p.wait(timeout=20)
