"""``rca ros2`` against rmw_zenoh's wire format, read with an implementation no one here
wrote (rosbags' CDR and RIHS01 hashes) and the examples of rmw_zenoh's design.md.  Not run
against a live ROS 2 graph (none here)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from shared import messages as m
from shared.bus import Bus
from tests.conftest import free_port, loopback_config, read_until, wait_until
from tests.stack import ROOT

pytest.importorskip("rosbags")
from services.ros2 import bridge as b  # noqa: E402

RCA = [sys.executable, "-m", "services.cli"]


def test_the_wire_format_is_rmw_zenohs():
    # design.md's example hash of geometry_msgs/msg/Twist and its key layout
    assert b.topic_key(0, "/cmd_vel", "geometry_msgs/msg/Twist") == (
        "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")
    assert b.topic_key(3, "/rca/costmap", "nav_msgs/msg/OccupancyGrid", hashed=False) == \
        "3/rca/costmap/nav_msgs::msg::dds_::OccupancyGrid_/*"
    zid = "8b20917502ee955ac4476e0266340d5c"
    assert b.node_token(0, zid, 0, "talker") == f"@ros2_lv/0/{zid}/0/0/NN/%/%/talker"
    token = b.endpoint_token(0, zid, 0, "talker",
                             b.Endpoint("/chatter", "std_msgs/msg/String", "MP", 10))
    assert token == (f"@ros2_lv/0/{zid}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::"
                     f"String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f"
                     f"6b1a18/::,10:,:,:,,")
    att = b.attachment(7, 123_456_789, bytes(range(16)))
    assert len(att) == 33 and att[16] == 0x10
    assert b.parse_attachment(att) == (7, 123_456_789, bytes(range(16)))


def test_costmap_to_occupancy_grid_keeps_cells_unknowns_and_origin():
    cost = np.full((80, 80), np.nan, np.float32)
    cost[2, 5], cost[40, 70] = 0.0, 0.734
    cm = m.Costmap(header=m.Header(stamp=3_500_000_001, frame_id="base_link"), resolution=0.1,
                   origin_x=0.0, origin_y=-4.0, cost=cost, backend="rca")
    data = b.serialize(b.occupancy_grid(cm), "nav_msgs/msg/OccupancyGrid")
    assert data[:4] == b"\x00\x01\x00\x00"              # CDR little endian encapsulation
    grid = b.deserialize(data, "nav_msgs/msg/OccupancyGrid")
    assert (grid.info.width, grid.info.height) == (80, 80)
    assert grid.info.resolution == pytest.approx(0.1)
    assert grid.info.origin.position.y == pytest.approx(-4.0)
    assert (grid.header.stamp.sec, grid.header.stamp.nanosec) == (3, 500_000_001)
    cells = np.asarray(grid.data).reshape(80, 80)       # row y, column x, as ROS
    assert cells[2, 5] == 0 and cells[40, 70] == 73 and cells[0, 0] == -1


@pytest.mark.integration            # the router and the bridge as their own processes
def test_a_ros_peer_sees_the_node_the_costmap_and_odom_and_its_goal_reaches_the_planner():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL,
                              cwd=ROOT)
    bridge = subprocess.Popen(RCA + ["ros2", "--connect", endpoint], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        read_until(bridge.stdout, "rca ros2: node /rca")
        cfg = loopback_config(connect=endpoint, mode="client")
        with Bus(cfg, "tester", stats=False) as bus:
            ros = bus.session                       # the "ROS peer": plain zenoh keys
            got: dict[str, list] = {"grid": [], "odom": []}
            subs = [ros.declare_subscriber(
                "0/rca/costmap/nav_msgs::msg::dds_::OccupancyGrid_/*",
                lambda s: got["grid"].append((s.payload.to_bytes(), s.attachment.to_bytes()))),
                ros.declare_subscriber("0/rca/odom/nav_msgs::msg::dds_::Odometry_/*",
                                       lambda s: got["odom"].append(s.payload.to_bytes()))]
            goals: list[m.Goal] = []
            bus.subscribe("goal", goals.append)
            cost_pub, odom_pub = bus.publisher("terrain/costmap"), bus.publisher("odom")
            assert wait_until(lambda: cost_pub.matched and odom_pub.matched, 20)
            cost = np.full((80, 80), 0.25, np.float32)

            sent: list[int] = []

            def publish():
                stamp = time.time_ns()
                sent.append(stamp)
                cost_pub.put(m.Costmap(header=m.Header(stamp=stamp, frame_id="base_link"),
                                       resolution=0.1, origin_x=0.0, origin_y=-4.0, cost=cost,
                                       backend="rca"))
                odom_pub.put(m.Odometry(header=m.Header(stamp=stamp, frame_id="odom"),
                                        pose=m.Pose(position=m.Vector3(x=2.5),
                                                    orientation=m.Quaternion())))
                return True

            assert wait_until(lambda: publish() and got["grid"] and got["odom"], 20)
            tokens = [str(r.ok.key_expr) for r in ros.liveliness().get("@ros2_lv/0/**",
                                                                       timeout=2.0) if r.ok]
            # a ROS tool puts a goal as rviz's 2D Goal Pose would
            t = b.typestore().types
            pose = t["geometry_msgs/msg/PoseStamped"](
                header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
                    sec=1, nanosec=0), frame_id="map"),
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=12.0, y=-3.0, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
            key = b.topic_key(0, "/goal_pose", "geometry_msgs/msg/PoseStamped")
            payload = b.serialize(pose, "geometry_msgs/msg/PoseStamped")
            ros_pub = ros.declare_publisher(key)
            assert wait_until(lambda: ros_pub.put(payload, attachment=b.attachment(
                1, time.time_ns(), bytes(16))) or goals, 10)
            ros_pub.undeclare()
            for s in subs:
                s.undeclare()
    finally:
        for p in (bridge, router):
            p.terminate()
            p.wait(timeout=20)
    grid = b.deserialize(got["grid"][-1][0], "nav_msgs/msg/OccupancyGrid")
    assert grid.header.frame_id == "base_link" and set(np.asarray(grid.data)) == {25}
    seq, _, _ = b.parse_attachment(got["grid"][-1][1])
    assert seq >= 1
    odom = b.deserialize(got["odom"][-1], "nav_msgs/msg/Odometry")
    assert odom.pose.pose.position.x == pytest.approx(2.5)
    assert any(tok.endswith("/NN/%/%/rca") for tok in tokens), tokens
    assert any("/MP/%/%/rca/%rca%costmap/nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_" in tok
               for tok in tokens)
    assert any("/MS/%/%/rca/%goal_pose/geometry_msgs::msg::dds_::PoseStamped_/" in tok
               for tok in tokens)
    assert goals[-1].point.x == pytest.approx(12.0) and goals[-1].point.y == pytest.approx(-3.0)
    assert goals[-1].header.stamp in sent      # the stack's time: the newest stamp it saw


def test_the_confidence_layer_goes_out_as_its_own_occupancy_grid():
    cost = np.array([[0.2, np.nan], [0.9, 0.5]], np.float32)
    cm = m.Costmap(header=m.Header(stamp=5, frame_id="base_link"), resolution=0.1,
                   origin_x=0.0, origin_y=-0.1, cost=cost, backend="rca",
                   confidence=np.array([[0.95, np.nan], [0.1, 0.5]], np.float32))
    topics = [topic for key, topic, *_ in b.PUBLISHED if key == "terrain/costmap"]
    assert topics == ["/rca/costmap", "/rca/confidence"]
    assert list(np.asarray(b.confidence_grid(cm).data)) == [95, -1, 10, 50]
    assert list(np.asarray(b.occupancy_grid(cm).data)) == [20, -1, 90, 50]
    assert b.confidence_grid(cm.model_copy(update={"confidence": None})) is None


def _rviz_pose(x: float, y: float, frame: str = "odom"):
    """A ``PoseStamped`` as rviz's 2D Goal Pose sends it."""
    t = b.typestore().types
    return t["geometry_msgs/msg/PoseStamped"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
            sec=1, nanosec=0), frame_id=frame),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))


def _rviz_goal(x: float, y: float) -> bytes:
    return b.serialize(_rviz_pose(x, y), "geometry_msgs/msg/PoseStamped")


@pytest.mark.integration            # the bridge as its own process
def test_on_the_secure_bus_only_the_ros2_identity_sees_the_topics_and_puts_goal_pose(tmp_path):
    """The bridge on a TLS router with the generated rules: a ROS peer with the ``ros2``
    certificate sees ``/rca/costmap`` and its ``/goal_pose`` becomes the goal; a ``user``
    sees no ROS topic, and its ``/goal_pose`` reaches nobody (its own ``goal`` does)."""
    import zenoh

    from shared import security
    from shared.transport import zenoh_config

    certs = tmp_path / "certs"
    security.init_certs(certs)
    endpoint = f"tls/127.0.0.1:{free_port()}"

    def cfg(listen: bool = False):
        c = loopback_config(connect=None if listen else endpoint,
                            listen=endpoint if listen else None,
                            mode="router" if listen else "client")
        c.zenoh.certs = str(certs)
        return c

    with Bus(cfg(listen=True), "router", mode="router"):
        bridge = subprocess.Popen(RCA + ["ros2", "--connect", endpoint, "--certs",
                                         str(certs / "wheelchair" / "ros2")],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  cwd=ROOT)
        peer = zenoh.open(zenoh_config(cfg(), "client", "ros2"))
        stranger = zenoh.open(zenoh_config(cfg(), "client", "user"))
        try:
            read_until(bridge.stdout, "rca ros2: node /rca")
            grids: dict[str, list] = {"ros2": [], "user": []}
            subs = [s.declare_subscriber("0/rca/costmap/**",
                                         lambda x, who=who: grids[who].append(x))
                    for who, s in (("ros2", peer), ("user", stranger))]
            with Bus(cfg(), "terrain", stats=False) as terrain, \
                    Bus(cfg(), "planner", stats=False) as planner, \
                    Bus(cfg(), "user", stats=False) as user:
                goals: list[m.Goal] = []
                planner.subscribe("goal", goals.append)
                cost_pub = terrain.publisher("terrain/costmap")
                stamps: list[int] = []

                def costmap() -> bool:
                    stamps.append(len(stamps) + 1_000_000_000)
                    cost_pub.put(m.Costmap(header=m.Header(stamp=stamps[-1],
                                                           frame_id="base_link"),
                                           resolution=0.1, origin_x=0.0, origin_y=-4.0,
                                           cost=np.full((8, 8), 0.5, np.float32),
                                           backend="rca"))
                    return len(grids["ros2"]) >= 3

                assert wait_until(costmap, 20), "the ROS peer sees no /rca/costmap"
                key = b.topic_key(0, "/goal_pose", "geometry_msgs/msg/PoseStamped")
                stranger.put(key, _rviz_goal(5.0, 5.0))            # refused at the router
                sync = user.publisher("goal")           # the user's own goal, on its link
                assert wait_until(lambda: sync.matched, 10)
                sync.put(m.Goal(header=m.Header(stamp=stamps[-1]), point=m.Point2D(x=99, y=0)))
                assert wait_until(lambda: len(goals) == 1, 10)
                peer.put(key, _rviz_goal(12.0, -3.0))
                assert wait_until(lambda: len(goals) == 2, 10), "the peer's /goal_pose is lost"
            for sub in subs:
                sub.undeclare()
        finally:
            peer.close()
            stranger.close()
            bridge.terminate()
            bridge.wait(timeout=20)
    assert [(g.point.x, g.point.y) for g in goals] == [(99.0, 0.0), (12.0, -3.0)]
    assert grids["user"] == []


def test_humble_keys_and_tokens_carry_no_type_hash():
    ep = b.Endpoint("/rca/costmap", "nav_msgs/msg/OccupancyGrid", "MP", 1)
    assert b.topic_key(0, "/rca/costmap", "nav_msgs/msg/OccupancyGrid", humble=True) == \
        "0/rca/costmap/nav_msgs::msg::dds_::OccupancyGrid_/TypeHashNotSupported"
    assert "::OccupancyGrid_/TypeHashNotSupported/" in b.endpoint_token(0, "z", 0, "rca", ep, True)
    assert "::OccupancyGrid_/RIHS01_" in b.endpoint_token(0, "z", 0, "rca", ep)


def test_a_goal_pose_must_be_finite_in_odom_and_within_the_map():
    """The map is the planner's route memory around the chair (40 m square by default):
    rviz's 2D Goal Pose anywhere in it is a goal; a point past it, in another frame or not
    finite is refused with what is wrong."""
    def pose(x: float, y: float, frame: str = "map"):
        return _rviz_pose(x, y, frame)

    chair = (30.0, -5.0)
    goal = b.goal_of(pose(49.0, -24.0), 7, chair, reach=20.0)
    assert (goal.point.x, goal.point.y, goal.header.stamp) == (49.0, -24.0, 7)
    for bad, says in ((pose(51.0, -5.0), "outside the map"), (pose(30.0, 15.5), "outside"),
                      (pose(31.0, -5.0, "base_link"), "frame"),
                      (pose(float("nan"), 0.0), "finite")):
        with pytest.raises(ValueError, match=says):
            b.goal_of(bad, 7, chair, reach=20.0)


def test_the_core_turns_keys_into_ros_samples_and_a_goal_pose_into_a_goal():
    """The bridge's core alone (no bus): a costmap with a confidence layer is two samples, an
    odometry moves the map's centre, and a /goal_pose is a goal stamped with the newest
    stamp seen, or refused with the reason."""
    from services.ros2.core import Ros2Core

    core = Ros2Core(reach=20.0)
    pose = "geometry_msgs/msg/PoseStamped"
    with pytest.raises(ValueError, match="no sensor time"):
        core.on_goal_pose(_rviz_goal(1.0, 1.0), pose)
    cm = m.Costmap(header=m.Header(stamp=5, frame_id="base_link"), resolution=0.1,
                   origin_x=0.0, origin_y=-0.4, cost=np.full((8, 8), 0.25, np.float32),
                   confidence=np.ones((8, 8), np.float32), backend="rca")
    samples = core.on_costmap(cm)
    assert [(s.topic, s.stamp) for s in samples] == [("/rca/costmap", 5), ("/rca/confidence", 5)]
    grid = b.deserialize(samples[0].payload, samples[0].rostype)
    assert set(np.asarray(grid.data)) == {25}
    core.on_odom(m.Odometry(header=m.Header(stamp=9, frame_id="odom"),
                            pose=m.Pose(position=m.Vector3(x=30.0, y=-5.0))))
    goal = core.on_goal_pose(_rviz_goal(45.0, -20.0), pose)
    assert (goal.point.x, goal.point.y, goal.header.stamp) == (45.0, -20.0, 9)
    with pytest.raises(ValueError, match="outside the map"):
        core.on_goal_pose(_rviz_goal(0.0, 0.0), pose)
    with pytest.raises(ValueError, match="not a geometry_msgs"):
        core.on_goal_pose(b"\x00\x01junk", pose)
