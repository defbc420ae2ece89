"""The vehicle boundary's one mapping table: a robot's ROS 2 sensor topics <-> the stack's keys.

Each row (:data:`SENSORS`) is a ROS topic (remappable in ``[ros2.topics]`` by the row's
name), its ROS type, our key, the converter each way and the frame rule.  The drivers
bridge (``rca drivers``, ROS in) and the simulator's ROS 2 mode (``rca sim --ros2``, ROS
out) use it; so will ``rca import`` of rosbag2 files.

Frames (REP-103/105): IMU and points are rotated (and, points, moved) into ``base_link``
from ``/tf`` + ``/tf_static``, else from ``[ros2.mounts]``; the camera's optical pose in
``base_link`` (``CameraInfo.camera_in_base``) comes from TF when TF has it, else from the
config's ``[camera.mount]``.  Data in a frame with neither is refused by name.

Time: a ROS header stamp is the sensor time, kept to the nanosecond.  A vehicle's drivers
stamp in its clock (the system clock, or ``/clock`` under simulation) and a bag keeps the
stamps it recorded: both are sensor time to the stack, which never reads the wall clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.ros2 import bridge as b
from shared import geometry
from shared import messages as m

POINT_FIELD_FLOAT32 = 7          # sensor_msgs/msg/PointField.FLOAT32
TF_DEPTH = 16                    # links followed from a frame towards the base frame


def stamp_ns(header) -> int:
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    if ns < 0:
        raise ValueError(f"a negative stamp ({header.stamp.sec} s)")
    return ns


def _matrix(translation, rotation) -> np.ndarray:
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], float)
    if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ValueError(f"not a unit quaternion: {q.round(4).tolist()}")
    t = np.array([translation.x, translation.y, translation.z], float)
    if not np.all(np.isfinite(t)):
        raise ValueError("a non-finite translation")
    return geometry.transform(geometry.quat_to_matrix(q), t)


class Frames:
    """Where each sensor frame sits in the base frame: ``/tf`` and ``/tf_static`` (every
    link, newest kept), else a configured mount (frame -> 4x4 pose in the base frame)."""

    def __init__(self, base_frame: str = "base_link", mounts: dict[str, np.ndarray] | None = None):
        self.base_frame = base_frame
        self.mounts = dict(mounts or {})
        self._parent: dict[str, tuple[str, np.ndarray]] = {}     # child -> (parent, T_parent_child)

    def on_tf(self, tf_message) -> int:
        """Take a ``tf2_msgs/msg/TFMessage``; the number of links it gave."""
        n = 0
        for tr in tf_message.transforms:
            parent, child = tr.header.frame_id.strip("/"), tr.child_frame_id.strip("/")
            if parent and child and parent != child:
                self._parent[child] = (parent, _matrix(tr.transform.translation,
                                                       tr.transform.rotation))
                n += 1
        return n

    def base_from(self, frame: str) -> np.ndarray:
        """The 4x4 pose of ``frame`` in the base frame (maps its points into it)."""
        frame = frame.strip("/")
        if not frame:
            raise ValueError("no frame_id: cannot say where the data is")
        out, at = np.eye(4), frame
        for _ in range(TF_DEPTH):
            if at == self.base_frame:
                return out
            link = self._parent.get(at)
            if link is None:
                break
            out = link[1] @ out
            at = link[0]
        if frame in self.mounts:
            return self.mounts[frame]
        raise ValueError(f"no transform from {frame!r} to {self.base_frame} (none on /tf or "
                         f"/tf_static, and no [ros2.mounts] entry for it)")

    def known(self, frame: str) -> bool:
        try:
            self.base_from(frame)
        except ValueError:
            return False
        return True


def _finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError("a NaN or infinite value")


def _vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], float)


# --- ROS -> ours ------------------------------------------------------------------------------

@dataclass
class Context:
    """What a converter in needs beside the message: the frames and the stack's camera."""

    frames: Frames
    camera_mount: np.ndarray          # the config's optical-in-base pose, when TF has none
    max_points: int = 500_000


def imu_in(msg, ctx: Context) -> m.Imu:
    """``sensor_msgs/msg/Imu`` -> ``sensors/imu`` in base_link (rotated from its frame)."""
    gyro, acc = _vec(msg.angular_velocity), _vec(msg.linear_acceleration)
    _finite(*gyro, *acc)
    r = ctx.frames.base_from(msg.header.frame_id)[:3, :3]
    return m.Imu(header=m.Header(stamp=stamp_ns(msg.header), frame_id="base_link"),
                 angular_velocity=m.Vector3.from_array(r @ gyro),
                 linear_acceleration=m.Vector3.from_array(r @ acc))


IMAGE_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}


def image_in(msg, ctx: Context) -> m.Image:
    """``sensor_msgs/msg/Image`` (rgb8, bgr8, mono8; rows may be padded) -> our image."""
    enc = str(msg.encoding)
    if enc not in IMAGE_ENCODINGS:
        raise ValueError(f"image encoding {enc!r} is not read (only "
                         f"{', '.join(IMAGE_ENCODINGS)}; or send sensor_msgs/CompressedImage)")
    h, w, ch = int(msg.height), int(msg.width), IMAGE_ENCODINGS[enc]
    step = int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    if h <= 0 or w <= 0 or step < w * ch or len(data) < h * step:
        raise ValueError(f"{enc} image {w}x{h} with step {step} has {len(data)} bytes")
    rows = data[:h * step].reshape(h, step)[:, :w * ch]
    pixels = rows.reshape(h, w, ch) if ch > 1 else rows
    return m.Image.from_array(m.Header(stamp=stamp_ns(msg.header), frame_id="camera_optical"),
                              pixels, enc)  # type: ignore[arg-type]


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's start-of-frame marker."""
    if data[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG (no start-of-image marker)")
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            raise ValueError("a JPEG with a broken marker")
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        i += 2 + length
    raise ValueError("a JPEG without a frame header")


def compressed_in(msg, ctx: Context) -> m.Image:
    """``sensor_msgs/msg/CompressedImage`` (JPEG) -> our image, not decoded here."""
    fmt = str(msg.format).lower()
    if "jpeg" not in fmt and "jpg" not in fmt:
        raise ValueError(f"compressed image format {msg.format!r} is not read (only JPEG)")
    data = bytes(np.asarray(msg.data, np.uint8))
    w, h = jpeg_size(data)
    return m.Image(header=m.Header(stamp=stamp_ns(msg.header), frame_id="camera_optical"),
                   height=h, width=w, encoding="jpeg", data=data)


def camera_info_in(msg, ctx: Context) -> m.CameraInfo:
    """``sensor_msgs/msg/CameraInfo`` -> ours: K, plumb_bob D, and the optical frame's pose in
    base_link from TF (else the config's camera mount)."""
    model = str(msg.distortion_model) or "plumb_bob"
    d = np.asarray(msg.d, float)
    if model not in ("plumb_bob", "rational_polynomial") or len(d) not in (0, 4, 5, 8):
        raise ValueError(f"distortion model {model!r} with {len(d)} coefficients is not read "
                         f"(plumb_bob with 4, 5 or 8)")
    k = np.asarray(msg.k, float).reshape(3, 3)
    if not np.all(np.isfinite(k)) or not np.all(np.isfinite(d)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError("camera_info's K or D is not finite, or has no focal length")
    frames = ctx.frames
    pose = frames.base_from(msg.header.frame_id) if frames.known(msg.header.frame_id) \
        else ctx.camera_mount
    r, t = pose[:3, :3], pose[:3, 3]
    return m.CameraInfo(
        header=m.Header(stamp=stamp_ns(msg.header), frame_id="camera_optical"),
        height=int(msg.height), width=int(msg.width), d=d if len(d) else np.zeros(5), k=k,
        camera_in_base=m.Transform(translation=m.Vector3.from_array(t),
                                   rotation=m.Quaternion.from_array(geometry.matrix_to_quat(r))))


def points_in(msg, ctx: Context) -> m.PointCloud:
    """``sensor_msgs/msg/PointCloud2`` (float32 x, y, z) -> points in base_link; points with a
    NaN coordinate (no return) are dropped."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields) or any(
            fields[a].datatype != POINT_FIELD_FLOAT32 for a in "xyz"):
        raise ValueError("a point cloud without float32 x, y, z fields")
    if msg.is_bigendian:
        raise ValueError("a big-endian point cloud")
    n, step = int(msg.height) * int(msg.width), int(msg.point_step)
    if n > ctx.max_points:
        raise ValueError(f"{n} points, more than [limits] max_points {ctx.max_points}")
    data = np.asarray(msg.data, np.uint8)
    if len(data) < n * step or step < 12:
        raise ValueError(f"{n} points of {step} bytes need {n * step} bytes, got {len(data)}")
    dtype = np.dtype({"names": list("xyz"), "formats": ["<f4"] * 3,
                      "offsets": [fields[a].offset for a in "xyz"], "itemsize": step})
    raw = np.frombuffer(data[:n * step].tobytes(), dtype)
    xyz = np.column_stack([raw["x"], raw["y"], raw["z"]]).astype(np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    pose = ctx.frames.base_from(msg.header.frame_id)
    base = xyz @ pose[:3, :3].T + pose[:3, 3]
    return m.PointCloud(header=m.Header(stamp=stamp_ns(msg.header), frame_id="base_link"),
                        points=base.astype(np.float32))


def odometry_in(msg, ctx: Context) -> m.Odometry:
    """``nav_msgs/msg/Odometry`` of the base frame -> ``odom`` (pose in odom, twist in base)."""
    child = msg.child_frame_id.strip("/") or ctx.frames.base_frame
    if child != ctx.frames.base_frame:
        raise ValueError(f"odometry of {child!r}, not of the base frame "
                         f"{ctx.frames.base_frame!r} ([ros2] base_frame)")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    _finite(p.x, p.y, p.z, q.x, q.y, q.z, q.w, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    return m.Odometry(header=m.Header(stamp=stamp_ns(msg.header), frame_id="odom"),
                      child_frame_id="base_link",
                      pose=m.Pose(position=m.Vector3(x=p.x, y=p.y, z=p.z),
                                  orientation=m.Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)),
                      twist=m.Twist(linear=m.Vector3(x=lin.x, y=lin.y, z=lin.z),
                                    angular=m.Vector3(x=ang.x, y=ang.y, z=ang.z)))


# --- ours -> ROS (the simulator as a ROS 2 robot) -------------------------------------------

def _types():
    return b.typestore().types


def _header(stamp: int, frame: str):
    return _types()["std_msgs/msg/Header"](stamp=b.ros_time(stamp), frame_id=frame)


def imu_out(msg: m.Imu, frame: str, base_from: np.ndarray):
    """Our IMU sample as an IMU mounted at ``base_from`` in ``frame`` reads it."""
    return b.imu(msg, frame, base_from)


def image_out(msg: m.Image, frame: str):
    """A raw frame as ``sensor_msgs/msg/Image``, a JPEG one as ``CompressedImage``."""
    t = _types()
    if msg.encoding == "jpeg":
        return t["sensor_msgs/msg/CompressedImage"](
            header=_header(msg.header.stamp, frame), format="jpeg",
            data=np.frombuffer(msg.data, np.uint8))
    ch = 1 if msg.encoding == "mono8" else 3
    return t["sensor_msgs/msg/Image"](
        header=_header(msg.header.stamp, frame), height=msg.height, width=msg.width,
        encoding=msg.encoding, is_bigendian=0, step=msg.width * ch,
        data=np.frombuffer(msg.data, np.uint8))


def camera_info_out(msg: m.CameraInfo, frame: str):
    t = _types()
    k = np.asarray(msg.k, np.float64)
    p = np.zeros((3, 4))
    p[:, :3] = k
    return t["sensor_msgs/msg/CameraInfo"](
        header=_header(msg.header.stamp, frame), height=msg.height, width=msg.width,
        distortion_model="plumb_bob", d=np.asarray(msg.d, np.float64), k=k.ravel(),
        r=np.eye(3).ravel(), p=p.ravel(), binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))


def points_out(msg: m.PointCloud, frame: str, base_from: np.ndarray):
    t = _types()
    inv = np.linalg.inv(base_from)
    xyz = (np.asarray(msg.points, np.float64) @ inv[:3, :3].T + inv[:3, 3]).astype("<f4")
    field = t["sensor_msgs/msg/PointField"]
    fields = [field(name=a, offset=4 * i, datatype=POINT_FIELD_FLOAT32, count=1)
              for i, a in enumerate("xyz")]
    return t["sensor_msgs/msg/PointCloud2"](
        header=_header(msg.header.stamp, frame), height=1, width=len(xyz), fields=fields,
        is_bigendian=False, point_step=12, row_step=12 * len(xyz),
        data=np.frombuffer(xyz.tobytes(), np.uint8), is_dense=True)


def tf_out(stamp: int, links: list[tuple[str, str, np.ndarray]]):
    """``tf2_msgs/msg/TFMessage`` of (parent, child, T_parent_child) links."""
    t = _types()
    out = []
    for parent, child, pose in links:
        q = geometry.matrix_to_quat(pose[:3, :3])
        out.append(t["geometry_msgs/msg/TransformStamped"](
            header=_header(stamp, parent), child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=pose[0, 3], y=pose[1, 3],
                                                           z=pose[2, 3]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))))
    return t["tf2_msgs/msg/TFMessage"](transforms=out)


@dataclass(frozen=True)
class Sensor:
    """One row of the mapping table."""

    name: str                 # its entry in [ros2.topics]
    topic: str                # the default topic, as common drivers publish it
    rostype: str
    key: str | None           # our key (None: TF, which only feeds the frames)
    convert_in: Callable[[Any, Context], m.Stamped] | None
    frame_rule: str
    bulk: bool = False        # large samples: [limits] max_bulk_bytes, newest kept
    latched: bool = False     # transient local (/tf_static): a later subscriber gets the last


SENSORS: tuple[Sensor, ...] = (
    Sensor("image", "/camera/image_raw", "sensor_msgs/msg/Image", "sensors/camera/image",
           image_in, "as is (the camera's optical frame)", bulk=True),
    Sensor("compressed", "/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
           "sensors/camera/image", compressed_in, "as is (the camera's optical frame)",
           bulk=True),
    Sensor("camera_info", "/camera/camera_info", "sensor_msgs/msg/CameraInfo",
           "sensors/camera/info", camera_info_in,
           "the optical frame's pose in base_link from TF, else [camera.mount]"),
    Sensor("imu", "/imu/data", "sensor_msgs/msg/Imu", "sensors/imu", imu_in,
           "rotated into base_link (TF, else [ros2.mounts])"),
    Sensor("points", "/points", "sensor_msgs/msg/PointCloud2", "sensors/points", points_in,
           "moved into base_link (TF, else [ros2.mounts])", bulk=True),
    Sensor("odom", "/odom", "nav_msgs/msg/Odometry", "odom", odometry_in,
           "odom -> base_link ([ros2] base_frame)"),
    Sensor("tf", "/tf", "tf2_msgs/msg/TFMessage", None, None, "feeds the frames"),
    Sensor("tf_static", "/tf_static", "tf2_msgs/msg/TFMessage", None, None, "feeds the frames",
           latched=True),
)
BY_NAME = {s.name: s for s in SENSORS}
