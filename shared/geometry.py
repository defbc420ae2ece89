"""Rotations in REP-103 conventions: quaternions ``[x, y, z, w]``, fixed-axis roll-pitch-yaw.

``rpy_to_matrix(roll, pitch, yaw) = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; positive pitch
turns the x axis down, positive yaw turns it left.
"""

from __future__ import annotations

import math

import numpy as np

#: columns are the optical axes (x right, y down, z forward) in the body frame (x fwd, y left, z up)
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0],
                              [-1.0, 0.0, 0.0],
                              [0.0, -1.0, 0.0]])


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    pitch = float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))
    return float(np.arctan2(r[2, 1], r[2, 2])), pitch, float(np.arctan2(r[1, 0], r[0, 0]))


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion ``[x, y, z, w]`` with ``w >= 0``."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        qs = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        qs = [0.0] * 4
        qs[i] = s / 4
        qs[j] = (r[j, i] + r[i, j]) / s
        qs[k] = (r[k, i] + r[i, k]) / s
        qs[3] = (r[k, j] - r[j, k]) / s
    q = np.array(qs)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return matrix_to_quat(rpy_to_matrix(roll, pitch, yaw))


def planar(pose) -> tuple[float, float, float]:
    """(x, y, yaw) of a ``messages.Pose``."""
    return pose.position.x, pose.position.y, yaw_of(pose.orientation.as_array())


def yaw_of(q) -> float:
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def up_in_body(q) -> tuple[float, float, float]:
    """The world's z axis seen in the body frame: Rᵀ (0, 0, 1) for orientation ``q``."""
    x, y, z, w = q
    return 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)


def slerp(q0, q1, t: float) -> tuple[float, float, float, float]:
    """Spherical interpolation between unit quaternions, ``t`` in [0, 1] (scalar math: fast)."""
    x0, y0, z0, w0 = q0
    x1, y1, z1, w1 = q1
    dot = x0 * x1 + y0 * y1 + z0 * z1 + w0 * w1
    if dot < 0:
        x1, y1, z1, w1, dot = -x1, -y1, -z1, -w1, -dot
    if dot > 1.0 - 1e-7:  # nearly equal: normalised lerp (error ~ angle^3)
        a, b = 1.0 - t, t
    else:
        theta = math.acos(dot)
        sin = math.sin(theta)
        a, b = math.sin((1 - t) * theta) / sin, math.sin(t * theta) / sin
    q = (a * x0 + b * x1, a * y0 + b * y1, a * z0 + b * z1, a * w0 + b * w1)
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def transform(r: np.ndarray, t) -> np.ndarray:
    """4x4 homogeneous transform from a rotation and a translation."""
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out
