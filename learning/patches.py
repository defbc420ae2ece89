"""Patches under the wheels: where the footprints the chair will drive over lie in a camera
frame, and the patches cut around them (front view, and bird's-eye through the ground
plane's homography).

The pure geometry that both the dataset build (``training/dataset.py``, steps 1-4 in
its docstring) and the learner on the vehicle (``services/adapt``) use: numpy and OpenCV,
no files and no torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from shared.camera import PinholeCamera, view_homography


@dataclass
class DatasetSettings:
    patch_size: int = 256          # w = h, px of the undistorted image (paper)
    store_size: int = 64           # stored patch side (the network input or more)
    frame_step_s: float = 1.0      # one frame per this much sensor time
    max_heading_deg: float = 30.0  # θ
    closest: int = 4               # m
    min_range_m: float = 1.0
    max_range_m: float = 8.0
    horizon_s: float = 15.0        # footprints up to this far in the future
    bev: bool = True
    bev_height_m: float = 1.0      # virtual camera over the footprint
    bev_ground_m: float = 1.0      # ground side of a bird's-eye patch
    ride_speed_m_s: float = 1.0    # the planner's [planner] ride_speed: its ride units' speed
    speed_band: float = 0.25       # windows kept: mean speed within ride_speed x (1 +- this)

    def speed_drop(self, speed: float) -> str | None:
        """Why a spectrum window of this mean speed (m/s) pairs with nothing (the name of its
        :class:`Drops` count), or None: a window felt standing still, or far from the speed
        the planner's ride units are defined at, is not the cost of that ground."""
        if speed < STANDSTILL_M_S:
            return "standstill"
        if abs(speed - self.ride_speed_m_s) > self.speed_band * self.ride_speed_m_s:
            return "outside_speed_band"
        return None


STANDSTILL_M_S = 0.05              # a window's mean speed below this: standing still


def window_speed(start_stamp: int, end_stamp: int, path_length: float) -> float:
    """A spectrum window's mean speed (m/s): the path it covered over its span."""
    span = (end_stamp - start_stamp) * 1e-9
    return path_length / span if span > 0 else 0.0


@dataclass
class Drops:
    standstill: int = 0            # windows (the rest count footprints)
    outside_speed_band: int = 0    # windows
    behind_or_heading: int = 0
    outside_image: int = 0
    hidden: int = 0
    beyond_closest: int = 0
    bev_outside_image: int = 0

    def add(self, reason: str) -> None:
        """Count one drop of this reason (a field's name)."""
        setattr(self, reason, getattr(self, reason) + 1)


@dataclass
class Footprint:
    window: int
    distance: float
    uv: np.ndarray
    base: np.ndarray


def footprints(camera: PinholeCamera, r_ob: np.ndarray, p_ob: np.ndarray, yaw: float,
               centres: np.ndarray, headings: np.ndarray, s: DatasetSettings,
               drops: Drops) -> list[Footprint]:
    """The kept footprints of one frame: ``centres`` (k x 3, odom) of the candidate windows,
    the vehicle's pose ``r_ob``/``p_ob`` at the frame.  Counts what it drops in ``drops``."""
    if not len(centres):
        return []
    base = (np.asarray(centres, float) - p_ob) @ r_ob         # R^T (p_w - p)
    dist = np.hypot(base[:, 0], base[:, 1])
    dh = np.abs(np.angle(np.exp(1j * (np.asarray(headings) - yaw))))
    ok = (base[:, 0] > 0) & (dist >= s.min_range_m) & (dist <= s.max_range_m) \
        & (dh <= math.radians(s.max_heading_deg))
    drops.behind_or_heading += int((~ok).sum())
    uv, depth = camera.project(base)
    half = s.patch_size / 2
    kept: list[Footprint] = []
    for i in np.flatnonzero(ok)[np.argsort(dist[ok], kind="stable")]:
        u, v = uv[i]
        if not (depth[i] > 0 and half - 0.5 <= u <= camera.width - half - 0.5
                and half - 0.5 <= v <= camera.height - half - 0.5):
            drops.outside_image += 1
            continue
        if _hidden(camera.center, base[i], base[dist < dist[i]]):
            drops.hidden += 1
            continue
        if len(kept) == s.closest:
            drops.beyond_closest += 1
            continue
        kept.append(Footprint(int(i), float(dist[i]), uv[i].copy(), base[i].copy()))
    return kept


def _hidden(eye: np.ndarray, target: np.ndarray, between: np.ndarray, lateral: float = 0.5,
            margin: float = 0.02) -> bool:
    """Whether ground points nearer than ``target`` (base frame) rise above the sight line."""
    if not len(between):
        return False
    d = target[:2] - eye[:2]
    span = float(np.hypot(*d))
    rel = between[:, :2] - eye[:2]
    along = rel @ d / span
    across = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / span
    near = (along > 0) & (along < span) & (across < lateral)
    sight = eye[2] + (target[2] - eye[2]) * along / span
    return bool(np.any(between[near, 2] > sight[near] + margin))


def crop(image: np.ndarray, uv: np.ndarray, s: DatasetSettings) -> np.ndarray:
    x0 = int(round(uv[0] - s.patch_size / 2 + 0.5))
    y0 = int(round(uv[1] - s.patch_size / 2 + 0.5))
    patch = image[y0:y0 + s.patch_size, x0:x0 + s.patch_size]
    return cv2.resize(patch, (s.store_size, s.store_size), interpolation=cv2.INTER_AREA)


def bev_homography(camera: PinholeCamera, ground_point: np.ndarray, s: DatasetSettings
                   ) -> np.ndarray:
    """Pixel homography from the camera to a virtual nadir camera ``bev_height_m`` above
    ``ground_point`` (base frame) whose ``patch_size`` image spans ``bev_ground_m``:
    ``K_b H K⁻¹`` with ``H = R - t nᵀ/d`` (``shared.camera.plane_homography``)."""
    # virtual optical axes in base: x right (-y), y down the image (-x: up = forward), z down
    r_vb = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    centre_v = np.array([ground_point[0], ground_point[1], ground_point[2] + s.bev_height_m])
    r = r_vb @ camera.r_cb.T                              # source camera -> virtual camera
    c = camera.r_cb @ centre_v + camera.t_cb              # virtual centre in source coords
    t = r @ c
    up_cam = camera.r_cb @ np.array([0.0, 0.0, 1.0])
    n = -up_cam                                           # ground normal, away from the camera
    d = float(n @ (camera.r_cb @ np.array([0, 0, ground_point[2]]) + camera.t_cb))
    f = s.patch_size * s.bev_height_m / s.bev_ground_m
    c0 = (s.patch_size - 1) / 2
    k_b = np.array([[f, 0, c0], [0, f, c0], [0, 0, 1.0]])
    return view_homography(camera.k, r, t, n, d, k_new=k_b)


def bev_patch(image: np.ndarray, camera: PinholeCamera, fp: Footprint, s: DatasetSettings
              ) -> np.ndarray | None:
    h = bev_homography(camera, fp.base, s)
    corners = np.array([[0, 0], [s.patch_size - 1, 0], [0, s.patch_size - 1],
                        [s.patch_size - 1, s.patch_size - 1]], float)
    src = cv2.perspectiveTransform(corners.reshape(-1, 1, 2), np.linalg.inv(h)).reshape(-1, 2)
    if not camera.in_image(src).all():
        return None
    warped = cv2.warpPerspective(image, h, (s.patch_size, s.patch_size), flags=cv2.INTER_LINEAR)
    return cv2.resize(warped, (s.store_size, s.store_size), interpolation=cv2.INTER_AREA)
