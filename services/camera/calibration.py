"""A camera's intrinsics from a ROS ``camera_calibration`` YAML file (what
``ros2 run camera_calibration cameracalibrator`` writes, and ``camera_info_manager`` reads)::

    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}

The mount is not in it: it comes from the config's ``[camera.mount]``."""

from __future__ import annotations

import math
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


# --- calibrating: a checkerboard's views -------------------------------------------------------


def board_points(board: tuple[int, int], square: float) -> np.ndarray:
    """The inner corners of a ``board`` (columns x rows of inner corners) with squares of
    ``square`` m, in the board's plane (z = 0), row by row as OpenCV finds them."""
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """The board's inner corners (N x 1 x 2, sub-pixel) in a gray image, or None."""
    import cv2

    found, corners = cv2.findChessboardCorners(
        gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)


def calibrate_intrinsics(images: list[np.ndarray], board: tuple[int, int], square: float
                         ) -> tuple[np.ndarray, np.ndarray, float, list[int]]:
    """Intrinsics ``k``, plumb_bob distortion ``d`` (k1 k2 p1 p2 k3) and the RMS reprojection
    error (px) from gray views of a checkerboard, and the indices of the views it was found
    in (OpenCV's ``calibrateCamera``)."""
    import cv2

    if not images:
        raise CalibrationError("no images")
    size = images[0].shape[::-1]
    found, used = [], []
    for i, gray in enumerate(images):
        if gray.shape[::-1] != size:
            raise CalibrationError(f"image {i} is {gray.shape[1]}x{gray.shape[0]}, the first "
                                   f"{size[0]}x{size[1]}")
        corners = find_corners(gray, board)
        if corners is not None:
            found.append(corners)
            used.append(i)
    if len(found) < 5:
        raise CalibrationError(f"the {board[0]}x{board[1]} board was found in {len(found)} of "
                               f"{len(images)} images; 5 at least, at different angles")
    obj = [board_points(board, square)] * len(found)
    rms, k, d, _, _ = cv2.calibrateCamera(obj, found, size, None, None)
    return k, d.ravel()[:5], float(rms), used


def mount_from_board(gray: np.ndarray, camera: PinholeCamera, board: tuple[int, int],
                     square: float, thickness: float = 0.0) -> tuple[float, float, float]:
    """The camera's height above the ground (m), pitch and roll (rad, REP-103: positive pitch
    looks down) from a view of a checkerboard lying flat on the floor (``thickness`` m
    thick), with the camera's intrinsics: the board's plane is the ground."""
    import cv2

    corners = find_corners(gray, board)
    if corners is None:
        raise CalibrationError(f"the {board[0]}x{board[1]} board is not in the image")
    ok, rvec, tvec = cv2.solvePnP(board_points(board, square), corners, camera.k, camera.d,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP found no pose of the board")
    r, _ = cv2.Rodrigues(rvec)
    normal = r[:, 2]                          # the board's z axis, in the optical frame
    centre = -r.T @ tvec.ravel()              # the camera in the board's frame
    if centre[2] < 0:                         # up: from the floor towards the camera
        normal, centre = -normal, -centre
    up = geometry.BODY_FROM_OPTICAL @ normal  # in the camera body's frame (x forward, z up)
    pitch = -math.asin(max(-1.0, min(1.0, float(up[0]))))
    roll = math.atan2(float(up[1]), float(up[2]))
    return float(centre[2]) + thickness, pitch, roll
