"""``rca import``: a robot's rosbag2, written by ``rosbags`` (sqlite3 and MCAP storage), read
into a session as the drivers bridge reads the live topics.  The robot is the simulator as
``rca sim --ros2`` plays it: its sensors in frames of their own, ``/tf_static`` placing
them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from services.cli import main
from services.ros2 import bridge as b
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.sim.ros2 import SimRobot
from shared import messages as m
from shared.camera import PinholeCamera
from shared.codec import decode, encode
from shared.config import load_config
from shared.keys import model_of
from shared.mcapio import SessionWriter, read

pytestmark = pytest.mark.integration      # drives the sim, writes and reads bags (7 s)

CFG = load_config(env={})
SECONDS = 8.0        # enough states for pairs: 36 frame-window pairs on the tour


@pytest.fixture(scope="module")
def drive():
    """8 s of the simulator on the tour (JPEG frames, as a camera's compressed topic): its
    messages, and the robot's ROS samples of them."""
    sim = SimCore(scenarios.load("tour"), CFG, seed=0, jpeg_quality=80)
    robot = SimRobot(PinholeCamera.from_settings(CFG.camera).base_from_camera)
    ours, samples = [], []
    sim.command(m.TwistStamped(header=m.Header(stamp=0), twist=m.Twist(
        linear=m.Vector3(x=0.8))))
    while sim.t_ns < SECONDS * 1e9:
        for msg in sim.step():
            ours.append(msg)
            samples += robot.samples(msg)
    types = {topic: rostype for topic, rostype, _ in robot.advertised(jpeg=True)}
    return ours, samples, types


def write_bag(path, samples, types, storage, skip=(), edit=None):
    with Writer(path, version=9, storage_plugin=storage) as bag:
        conns = {t: bag.add_connection(t, types[t], typestore=b.typestore())
                 for t in types if t not in skip}
        for topic, ros, stamp in samples:
            if topic in conns:
                ros = ros if edit is None else edit(topic, ros)
                bag.write(conns[topic], stamp, b.serialize(ros, types[topic]))
    return path


@pytest.fixture
def config(tmp_path):
    """The robot's camera on its compressed topic, as the drive recorded it."""
    path = tmp_path / "robot.toml"
    path.write_text('[ros2.topics]\nimage = ""\ncompressed = "/camera/image_raw/compressed"\n')
    return str(path)


def imported(path) -> dict[str, list]:
    got: dict[str, list] = {}
    for rec in read([path]):
        name = rec.topic.split("/", 2)[2]
        got.setdefault(name, []).append(decode(model_of(name), rec.data, rec.topic))
    return got


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_a_bag_imports_as_the_sessions_sensor_messages(drive, storage, config, tmp_path,
                                                       capsys):
    ours, samples, types = drive
    bag = write_bag(tmp_path / "bag", samples, types, storage)
    out = tmp_path / "drive.mcap"
    # the config's default reads the raw topic: the bag's compressed one is named
    assert main(["import", str(bag), "-o", str(out)]) == 2
    assert '[ros2.topics] compressed = "/camera/image_raw/compressed"' in \
        capsys.readouterr().err
    assert main(["import", str(bag), "-o", str(out), "--config", config]) == 0
    assert "/imu/data" in capsys.readouterr().out
    got = imported(out)
    for model, key in ((m.Imu, "sensors/imu"), (m.Odometry, "odom"),
                       (m.Image, "sensors/camera/image"), (m.PointCloud, "sensors/points")):
        sent = [x for x in ours if isinstance(x, model)]
        assert [x.header.stamp for x in got[key]] == [x.header.stamp for x in sent], key
    imu = [x for x in ours if isinstance(x, m.Imu)]
    for a, g in zip(imu, got["sensors/imu"]):        # rotated out of imu_link and back
        assert np.allclose(g.linear_acceleration.as_array(),
                           a.linear_acceleration.as_array(), atol=1e-12)
        assert np.allclose(g.angular_velocity.as_array(), a.angular_velocity.as_array(),
                           atol=1e-12)
    frames = [x for x in ours if isinstance(x, m.Image)]
    assert [g.data for g in got["sensors/camera/image"]] == [f.data for f in frames]
    odom = [x for x in ours if isinstance(x, m.Odometry)]
    assert np.allclose([g.pose.position.x for g in got["odom"]],
                       [o.pose.position.x for o in odom], atol=1e-12)
    assert got["sensors/camera/info"][0].width == CFG.camera.width
    assert main(["import", str(bag), "-o", str(out), "--config", config]) == 2   # not over one


def test_a_bag_without_tf_or_with_an_unreadable_encoding_is_refused_by_name(drive, config,
                                                                           tmp_path, capsys):
    _, samples, types = drive
    no_tf = write_bag(tmp_path / "no_tf", samples, types, StoragePlugin.SQLITE3,
                      skip=("/tf_static",))
    assert main(["import", str(no_tf), "-o", str(tmp_path / "a.mcap"), "--config", config]) == 2
    err = capsys.readouterr().err
    assert "every sample refused" in err and "imu_link" in err, err
    assert not (tmp_path / "a.mcap").exists()

    def yuv(topic, ros):          # a copy: the drive's samples are the module's
        return replace(ros, format="yuv422") if topic == "/camera/image_raw/compressed" \
            else ros

    odd = write_bag(tmp_path / "odd", samples, types, StoragePlugin.MCAP, edit=yuv)
    assert main(["import", str(odd), "-o", str(tmp_path / "b.mcap"), "--config", config]) == 2
    err = capsys.readouterr().err
    assert "/camera/image_raw/compressed: every sample refused" in err, err
    assert not (tmp_path / "b.mcap").exists()


def test_the_imported_bag_builds_the_dataset_of_the_drive_itself(drive, config, tmp_path):
    """The drive's own sensor messages as a session (no ground truth, no state: what a real
    vehicle's recorder would hold), against the same drive through a bag: the same pairs,
    patches and labels' inputs."""
    from training.dataset import build_session
    from training.sessions import load_session
    from training.settings import DatasetSettings

    ours, samples, types = drive
    keys = {m.Imu: "sensors/imu", m.Odometry: "odom", m.Image: "sensors/camera/image",
            m.CameraInfo: "sensors/camera/info", m.PointCloud: "sensors/points"}
    own = SessionWriter(tmp_path / "drive.mcap", CFG.vehicle_id)
    for msg in ours:
        if type(msg) in keys:
            own.add(own.keys[keys[type(msg)]], encode(msg), msg.header.stamp)
    own.close()
    bag = write_bag(tmp_path / "bag", samples, types, StoragePlugin.MCAP)
    assert main(["import", str(bag), "-o", str(tmp_path / "bag.mcap"), "--config", config]) == 0
    a, b = (build_session(load_session(tmp_path / f"{n}.mcap"), DatasetSettings())
            for n in ("drive", "bag"))
    assert len(a.rows) > 20
    named = lambda rows: [{k: v for k, v in r.items() if k not in ("session", "window_id")}  # noqa: E731
                          for r in rows]
    assert named(a.rows) == named(b.rows)
    assert np.array_equal(a.patches, b.patches)
    assert np.allclose(a.spectra, b.spectra, rtol=0, atol=1e-12)   # the IMU rotated and back
