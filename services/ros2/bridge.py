"""The stack on ROS 2's wire (rmw_zenoh, Jazzy and later): the pure part of ``rca ros2``.

What rmw_zenoh's ``docs/design.md`` specifies and this module builds:

- a topic's key: ``<domain>/<topic without its leading />/<pkg>::msg::dds_::<Type>_/<hash>``,
  the hash the RIHS01 hash of the type's description (``RIHS01_9c45…`` for
  ``geometry_msgs/msg/Twist``); Humble's rmw_zenoh puts ``TypeHashNotSupported`` there
  (``rca ros2 --humble`` publishes so), which the subscriptions here accept too (``*``);
- the payload: CDR with its 4-byte encapsulation header (``rosbags`` serialises it and
  gives the hashes: nothing here writes CDR by hand);
- the attachment of every sample, 33 bytes: the sequence number (int64 LE), the source
  timestamp (int64 LE, ns), 0x10, the publisher's 16-byte GID;
- liveliness tokens that make the node and its endpoints visible to ``ros2 node list`` and
  ``ros2 topic list``: ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/%/<node>`` and
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/%/%/<node>/<topic, / as %>/<type>/<hash>/<qos>``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from shared import messages as m

QOS = "::,10:,:,:,,"          # reliable, volatile, keep last 10: rmw_zenoh's defaults elided


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def dds_name(rostype: str) -> str:
    """``nav_msgs/msg/OccupancyGrid`` -> ``nav_msgs::msg::dds_::OccupancyGrid_``."""
    pkg, kind, name = rostype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


#: what Humble's rmw_zenoh puts where later ones put the type hash
NO_HASH = "TypeHashNotSupported"


def type_hash(rostype: str, humble: bool = False) -> str:
    return NO_HASH if humble else typestore().hash_rihs01(rostype)


def topic_key(domain: int, topic: str, rostype: str, hashed: bool = True,
              humble: bool = False) -> str:
    """The key of a ROS topic's samples (``hashed=False``: any hash, for subscribing;
    ``humble``: Humble's, with no hash)."""
    return f"{domain}/{topic.strip('/')}/{dds_name(rostype)}/" + \
        (type_hash(rostype, humble) if hashed else "*")


def mangle(name: str) -> str:
    """A name inside a liveliness token: ``/`` becomes ``%`` (empty: ``%``)."""
    return name.replace("/", "%") or "%"


@dataclass(frozen=True)
class Endpoint:
    topic: str
    rostype: str
    kind: str                  # "MP" (publisher) or "MS" (subscription)
    entity: int


def node_token(domain: int, zid: str, node_id: int, node: str) -> str:
    return f"@ros2_lv/{domain}/{zid}/{node_id}/{node_id}/NN/%/%/{node}"


def endpoint_token(domain: int, zid: str, node_id: int, node: str, ep: Endpoint,
                   humble: bool = False) -> str:
    return (f"@ros2_lv/{domain}/{zid}/{node_id}/{ep.entity}/{ep.kind}/%/%/{node}/"
            f"{mangle(ep.topic)}/{dds_name(ep.rostype)}/{type_hash(ep.rostype, humble)}/{QOS}")


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's sample attachment: sequence number, source timestamp, GID."""
    if len(gid) != 16:
        raise ValueError("a GID has 16 bytes")
    return struct.pack("<qqB", seq, stamp_ns, 16) + gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    if len(data) != 33 or data[16] != 16:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    seq, stamp = struct.unpack_from("<qq", data)
    return seq, stamp, bytes(data[17:])


# --- our messages as ROS 2 messages ---------------------------------------------------------

def _types():
    return typestore().types


def ros_time(ns: int):
    """``builtin_interfaces/msg/Time`` of a stamp in ns."""
    t = _types()
    return t["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000),
                                             nanosec=int(ns % 1_000_000_000))


def _header(h: m.Header, frame: str | None = None):
    return _types()["std_msgs/msg/Header"](stamp=ros_time(h.stamp), frame_id=frame or h.frame_id)


def _vector(v: m.Vector3):
    return _types()["geometry_msgs/msg/Vector3"](x=v.x, y=v.y, z=v.z)


def _quaternion(q: m.Quaternion):
    return _types()["geometry_msgs/msg/Quaternion"](x=q.x, y=q.y, z=q.z, w=q.w)


def _pose(p: m.Pose):
    t = _types()
    return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](
        x=p.position.x, y=p.position.y, z=p.position.z), orientation=_quaternion(p.orientation))


def occupancy_grid(cm: m.Costmap):
    """``nav_msgs/msg/OccupancyGrid`` in base_link: cost 0..1 as 0..100, unknown as -1; row
    y, column x from the origin corner (as our costmap)."""
    return _grid(cm, cm.cost)


def confidence_grid(cm: m.Costmap):
    """The costmap's confidence layer as an ``OccupancyGrid`` (0..1 as 0..100, unseen -1);
    None when the backend gives none."""
    return None if cm.confidence is None else _grid(cm, cm.confidence)


def _grid(cm: m.Costmap, layer: np.ndarray):
    t = _types()
    cost = np.asarray(layer, np.float32)
    rows, cols = cost.shape
    data = np.where(np.isfinite(cost), np.clip(np.rint(cost * 100), 0, 100), -1).astype(np.int8)
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=ros_time(cm.header.stamp), resolution=float(cm.resolution), width=cols,
        height=rows, origin=_pose(m.Pose(position=m.Vector3(x=cm.origin_x, y=cm.origin_y),
                                         orientation=m.Quaternion())))
    return t["nav_msgs/msg/OccupancyGrid"](header=_header(cm.header, "base_link"), info=info,
                                           data=data.ravel())


def odometry(od: m.Odometry):
    t = _types()
    zeros = np.zeros(36, np.float64)
    return t["nav_msgs/msg/Odometry"](
        header=_header(od.header), child_frame_id=od.child_frame_id,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(od.pose), covariance=zeros),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist(od.twist),
                                                         covariance=zeros.copy()))


def imu(msg: m.Imu, frame: str | None = None, base_from: np.ndarray | None = None):
    """``sensor_msgs/msg/Imu``, in its own ``frame`` (default the message's) mounted at
    ``base_from`` (its 4x4 pose in base_link: the rates and forces are rotated into it)."""
    t = _types()
    gyro, acc = msg.angular_velocity.as_array(), msg.linear_acceleration.as_array()
    if base_from is not None:
        r = base_from[:3, :3].T                      # base -> sensor
        gyro, acc = r @ gyro, r @ acc
    unknown = np.zeros(9, np.float64)
    unknown[0] = -1.0                  # REP-145: no orientation estimate in this message
    return t["sensor_msgs/msg/Imu"](
        header=_header(msg.header, frame), orientation=_quaternion(m.Quaternion()),
        orientation_covariance=unknown, angular_velocity=_vector(m.Vector3.from_array(gyro)),
        angular_velocity_covariance=np.zeros(9, np.float64),
        linear_acceleration=_vector(m.Vector3.from_array(acc)),
        linear_acceleration_covariance=np.zeros(9, np.float64))


def twist(tw: m.Twist):
    return _types()["geometry_msgs/msg/Twist"](linear=_vector(tw.linear),
                                               angular=_vector(tw.angular))


def comfort(c: m.Comfort):
    """``std_msgs/msg/Float32MultiArray``: the window's PMI, z, roll, pitch, yaw."""
    t = _types()
    w = c.window
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[t["std_msgs/msg/MultiArrayDimension"](
        label="pmi_window_z_roll_pitch_yaw", size=4, stride=4)], data_offset=0)
    return t["std_msgs/msg/Float32MultiArray"](
        layout=layout, data=np.array([w.z, w.roll, w.pitch, w.yaw], np.float32))


def compressed_image(img: m.Image, quality: int = 80):
    """``sensor_msgs/msg/CompressedImage`` (JPEG; a raw frame is encoded)."""
    img = img.to_jpeg(quality)
    return _types()["sensor_msgs/msg/CompressedImage"](
        header=_header(img.header), format="jpeg", data=np.frombuffer(img.data, np.uint8))


def goal_of(pose_stamped, stamp_ns: int, chair: tuple[float, float], reach: float) -> m.Goal:
    """A ``geometry_msgs/msg/PoseStamped`` on ``/goal_pose`` (rviz's 2D Goal Pose) as our goal
    point; the frame must be odom (or map, taken as odom: we have no map frame), and the
    point within the map: the planner's route memory, ``reach`` metres either way of the
    chair (``chair``, odom x, y)."""
    frame = pose_stamped.header.frame_id or "odom"
    if frame not in ("odom", "map"):
        raise ValueError(f"/goal_pose in frame {frame!r}: only odom (or map) is understood")
    p = pose_stamped.pose.position
    if not (math.isfinite(p.x) and math.isfinite(p.y)):
        raise ValueError("/goal_pose: not a finite position")
    if max(abs(p.x - chair[0]), abs(p.y - chair[1])) > reach:
        raise ValueError(f"/goal_pose ({p.x:.1f}, {p.y:.1f}) is outside the map: the route "
                         f"memory, {2 * reach:g} m square around the chair at "
                         f"({chair[0]:.1f}, {chair[1]:.1f})")
    return m.Goal(header=m.Header(stamp=stamp_ns, frame_id="odom"),
                  point=m.Point2D(x=float(p.x), y=float(p.y)))


def serialize(msg, rostype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, rostype))


def deserialize(data: bytes, rostype: str):
    return typestore().deserialize_cdr(data, rostype)


#: (our key, ROS topic, ROS type, converter); a converter's None publishes nothing.  Under
#: ``/rca/``: never the robot's own ``/odom``, ``/imu`` or ``/cmd_vel`` (``rca base`` commands that)
PUBLISHED = (
    ("terrain/costmap", "/rca/costmap", "nav_msgs/msg/OccupancyGrid", occupancy_grid),
    ("terrain/costmap", "/rca/confidence", "nav_msgs/msg/OccupancyGrid", confidence_grid),
    ("odom", "/rca/odom", "nav_msgs/msg/Odometry", odometry),
    ("sensors/imu", "/rca/imu", "sensor_msgs/msg/Imu", imu),
    ("comfort", "/rca/comfort", "std_msgs/msg/Float32MultiArray", comfort),
    ("sensors/camera/image", "/rca/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
     compressed_image),
    ("cmd_vel", "/rca/cmd_vel", "geometry_msgs/msg/Twist", lambda c: twist(c.twist)),
)
#: ROS topic -> (ROS type, our key)
SUBSCRIBED = {"/goal_pose": ("geometry_msgs/msg/PoseStamped", "goal")}
