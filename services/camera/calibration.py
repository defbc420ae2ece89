"""A camera's intrinsics from a ROS ``camera_calibration`` YAML file (what
``ros2 run camera_calibration cameracalibrator`` writes, and ``camera_info_manager`` reads)::

    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}

The mount is not in it: it comes from the config's ``[camera.mount]``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shared import geometry
from shared.camera import PinholeCamera


class CalibrationError(ValueError):
    """A calibration file that cannot be used, and why."""


def _matrix(raw: dict, name: str, shape: tuple[int, ...]) -> np.ndarray:
    entry = raw.get(name)
    if not isinstance(entry, dict) or "data" not in entry:
        raise CalibrationError(f"no {name} (rows, cols, data)")
    data = np.asarray(entry["data"], float)
    if data.size != int(np.prod(shape)) or not np.all(np.isfinite(data)):
        raise CalibrationError(f"{name}: {data.size} finite numbers expected "
                               f"{int(np.prod(shape))}")
    return data.reshape(shape)


def load_calibration(path: str | Path, mount) -> PinholeCamera:
    """The camera of a calibration file, mounted at ``mount`` (``[camera.mount]``)."""
    import yaml

    try:
        raw = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    try:
        if not isinstance(raw, dict):
            raise CalibrationError("not a camera_calibration YAML mapping")
        width, height = int(raw.get("image_width", 0)), int(raw.get("image_height", 0))
        if width <= 0 or height <= 0:
            raise CalibrationError("image_width and image_height must be positive")
        k = _matrix(raw, "camera_matrix", (3, 3))
        model = raw.get("distortion_model", "plumb_bob")
        d = np.asarray(raw.get("distortion_coefficients", {}).get("data", [0.0] * 5), float)
        if model not in ("plumb_bob", "rational_polynomial") or d.size not in (4, 5, 8):
            raise CalibrationError(f"distortion {model!r} with {d.size} coefficients (plumb_bob "
                                   f"with 4, 5 or 8 is read)")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise CalibrationError("camera_matrix has no focal length")
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    r = geometry.rpy_to_matrix(mount.roll, mount.pitch, mount.yaw) @ geometry.BODY_FROM_OPTICAL
    return PinholeCamera(k, d, width, height, geometry.transform(r, [mount.x, mount.y, mount.z]))


def calibration_yaml(camera: PinholeCamera, name: str = "camera") -> str:
    """``camera`` as a ``camera_calibration`` YAML file (the intrinsics; the mount stays in the
    config)."""
    import yaml

    k = camera.k
    p = np.zeros((3, 4))
    p[:, :3] = k
    return yaml.safe_dump({
        "image_width": camera.width, "image_height": camera.height, "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": k.ravel().tolist()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": len(camera.d), "data": camera.d.tolist()},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).ravel().tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": p.ravel().tolist()}},
        sort_keys=False)
