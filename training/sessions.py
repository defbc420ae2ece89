"""Recorded sessions (MCAP, as ``rca recorder`` or ``rca sim --record`` write them), read for
training: the camera frames, the camera model, the vehicle state and, in simulation, the
ground truth.  Anything training cannot use is refused with a :class:`DatasetError`."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared import messages as m
from shared.camera import PinholeCamera
from shared.codec import DecodeError, decode
from shared.geometry import quat_to_matrix
from shared.keys import Keys, model_of
from shared.mcapio import read


class DatasetError(ValueError):
    """A session or dataset training cannot use; the message says which and why."""


@dataclass
class States:
    """The vehicle state at IMU rate as arrays (REP-103: odom frame, base-frame rates)."""

    stamps: np.ndarray            # (n,) ns
    position: np.ndarray          # (n, 3)
    orientation: np.ndarray       # (n, 4) x y z w
    rates: np.ndarray             # (n, 3) roll, pitch, yaw rate
    accel: np.ndarray             # (n, 3) gravity removed

    def index_at(self, stamp: int) -> int:
        i = int(np.searchsorted(self.stamps, stamp))
        return min(max(i, 0), len(self.stamps) - 1)

    def pose_at(self, stamp: int) -> tuple[np.ndarray, np.ndarray]:
        """(R odom_from_base 3x3, position) at the state nearest to ``stamp``."""
        i = self.index_at(stamp)
        return quat_to_matrix(self.orientation[i]), self.position[i]


@dataclass
class Session:
    name: str
    path: str
    digest: str
    camera: PinholeCamera
    frames: list[tuple[int, m.Image]]
    states: States
    state_messages: list[m.VehicleState]
    truth_stamps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    truth_class: list[str] = field(default_factory=list)
    truth_region: list[str] = field(default_factory=list)
    imu_stamps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))   # sorted

    @property
    def has_truth(self) -> bool:
        return len(self.truth_stamps) > 0


def digest_of(path: Path) -> str:
    """The file's sha256 (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


def load_session(path: str | Path) -> Session:
    """Read one MCAP file; states are taken from ``state`` or, when it was not recorded,
    estimated from ``sensors/imu`` + ``odom`` with the estimator core."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such session file")
    wanted = {"sensors/camera/image", "sensors/camera/info", "state", "sensors/imu", "odom",
              "sim/ground_truth"}
    got: dict[str, list] = {name: [] for name in wanted}
    count, bad = 0, 0
    for rec in read([p]):
        count += 1
        try:
            name = _name_of(rec.topic)
        except KeyError:
            continue
        if name not in wanted or not rec.valid:
            bad += name in wanted
            continue
        try:
            got[name].append(decode(model_of(name), rec.data, rec.topic))
        except DecodeError:
            bad += 1
    if count == 0:
        raise DatasetError(f"{p}: no readable messages (empty, not MCAP, or corrupt from the "
                           f"start)")
    if not got["sensors/camera/image"]:
        raise DatasetError(f"{p}: no camera images (sensors/camera/image) in {count} messages")
    if not got["sensors/camera/info"]:
        raise DatasetError(f"{p}: no camera_info (sensors/camera/info): the footprints cannot "
                           f"be projected")
    states = got["state"]
    if not states:
        if not got["sensors/imu"] or not got["odom"]:
            raise DatasetError(f"{p}: no vehicle state: neither 'state' nor both "
                               f"'sensors/imu' and 'odom' were recorded")
        states = _estimate(got["sensors/imu"], got["odom"])
    if len(states) < 512:
        raise DatasetError(f"{p}: only {len(states)} vehicle states, not enough for one "
                           f"spectrum window pair")
    camera = _one_camera(p, got["sensors/camera/info"])
    frames = []
    for img in got["sensors/camera/image"]:
        if (img.width, img.height) != (camera.width, camera.height):
            raise DatasetError(f"{p}: an image is {img.width}x{img.height} but camera_info "
                               f"says {camera.width}x{camera.height}")
        frames.append((img.header.stamp, img))
    frames.sort(key=lambda f: f[0])
    states.sort(key=lambda s: s.header.stamp)
    arr = States(
        stamps=np.array([s.header.stamp for s in states], np.int64),
        position=np.array([s.position.as_array() for s in states]),
        orientation=np.array([s.orientation.as_array() for s in states]),
        rates=np.array([s.angular_velocity.as_array() for s in states]),
        accel=np.array([s.linear_acceleration.as_array() for s in states]))
    truth = sorted(got["sim/ground_truth"], key=lambda t: t.header.stamp)
    return Session(name=p.stem, path=str(p), digest=digest_of(p), camera=camera, frames=frames,
                   states=arr, state_messages=states,
                   truth_stamps=np.array([t.header.stamp for t in truth], np.int64),
                   truth_class=[t.terrain_class for t in truth],
                   truth_region=[t.region for t in truth],
                   imu_stamps=np.sort(np.array([i.header.stamp for i in got["sensors/imu"]],
                                               np.int64)))


def _name_of(key: str) -> str:
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != "rca":
        raise KeyError(key)
    return Keys(parts[1]).name_of(key)


def _one_camera(path: Path, infos: list[m.CameraInfo]) -> PinholeCamera:
    first = PinholeCamera.from_info(infos[0])
    for info in infos[1:]:
        cam = PinholeCamera.from_info(info)
        if (cam.width, cam.height) != (first.width, first.height) \
                or not np.allclose(cam.k, first.k) or not np.allclose(cam.d, first.d) \
                or not np.allclose(cam.base_from_camera, first.base_from_camera):
            raise DatasetError(f"{path}: camera_info changes during the session (stamp "
                               f"{info.header.stamp}); split the session at the change")
    return first


def _estimate(imus: list[m.Imu], odoms: list[m.Odometry]) -> list[m.VehicleState]:
    """The states the estimator core makes of the recorded IMU and odometry, fed in stamp order
    (odometry first at equal stamps) through the lock-step loop."""
    from services.estimator.core import EstimatorCore
    from shared.wiring import LockStep

    loop = LockStep([EstimatorCore()])
    out: list[m.VehicleState] = []
    loop.tap("state", out.append)
    events = sorted([(i.header.stamp, 1, "sensors/imu", i) for i in imus]
                    + [(o.header.stamp, 0, "odom", o) for o in odoms], key=lambda e: e[:2])
    for _, _, key, msg in events:
        loop.publish(msg, key)
    return out
