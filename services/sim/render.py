"""The front camera: the world's top-down map warped into the image by the ground homography.

The image of the ground plane under the vehicle is K[r1 r2 t] applied to the
map, one ``cv2.warpPerspective`` per frame, built with ``shared.camera`` (the
same geometry the terrain service and training use).  Pixels whose ray does
not meet the ground (the half-plane above the horizon) show a sky gradient;
the ground fades into haze with distance.  Each frame gets a slightly
different exposure.  A camera with distortion in the config is distorted after
rendering, so the image is what a real lens would give.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared import geometry
from shared.camera import PinholeCamera

HAZE_FROM = 10.0   # m: the ground starts fading into haze beyond this distance
HAZE_SPAN = 40.0   # m: ...and is sky-coloured this much farther


class Renderer:
    def __init__(self, camera: PinholeCamera, albedo: np.ndarray, res: float, seed: int = 0):
        self.camera = camera
        self.albedo = albedo
        self.res = res
        self.rng = np.random.default_rng(seed)
        w, h = camera.width, camera.height
        self._u = np.arange(w, dtype=np.float32)[None, :]
        self._v = np.arange(h, dtype=np.float32)[:, None]
        t = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
        sky = ((1 - t) * np.array([120, 165, 225], np.float32)
               + t * np.array([215, 225, 235], np.float32)) * np.ones((1, w, 1), np.float32)
        self._sky_u8 = sky.astype(np.uint8)
        self._map_from_px = np.array([[res, 0, res / 2], [0, res, res / 2], [0, 0, 1.0]])
        self._distort = None
        if camera.distorted:
            # where each distorted pixel looks in the ideal image
            grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 2)
            ideal = camera.undistort_points(grid.astype(float)).reshape(h, w, 2)
            self._distort = (ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32))

    def render(self, world_from_base: np.ndarray, ground_z: float) -> np.ndarray:
        """RGB uint8 image for the vehicle pose (4x4, base_link in the world)."""
        cam = self.camera
        world_from_cam = world_from_base @ cam.base_from_camera
        cam_from_world = np.linalg.inv(world_from_cam)
        r, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        # the ray through (u, v) points up when up_cam . K^-1 (u, v, 1) >= 0: linear in u and
        # v.  A ray that meets the ground farther than HAZE_FROM + HAZE_SPAN, or not at all,
        # shows pure sky, so only the rows below the first one with nearer ground are warped
        # (the rows above map behind the camera, where the warp costs the most), and only
        # the rows near the horizon need the per-pixel haze.
        up = r @ np.array([0.0, 0.0, 1.0])
        a, b, c = (float(v) for v in cam.k_inv.T @ up)    # floats: the haze stays float32
        height = max(float(world_from_cam[2, 3]) - ground_z, 1e-3)
        rows = b * np.arange(cam.height) + c
        hi = rows + max(0.0, a * (cam.width - 1))        # the row's largest slope
        sky = np.flatnonzero(hi >= -height / (HAZE_FROM + HAZE_SPAN))
        first = sky.max() + 1 if sky.size else 0
        image: np.ndarray = np.empty((cam.height, cam.width, 3), np.uint8)
        image[:first] = self._sky_u8[:first]
        if first < cam.height:
            # ground plane z = ground_z in the world: X = (x, y, ground_z), rows from `first`
            h = cam.k @ np.column_stack([r[:, 0], r[:, 1], r[:, 2] * ground_z + t])
            shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -first], [0.0, 0.0, 1.0]])
            cv2.warpPerspective(self.albedo, shift @ h @ self._map_from_px,
                                (cam.width, cam.height - first), dst=image[first:],
                                flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=(110, 110, 105))
            band = np.flatnonzero(hi > -height / HAZE_FROM)   # some ground past HAZE_FROM
            band = band[band >= first]
            if band.size:
                v0, v1 = band.min(), band.max() + 1
                along = a * self._u + b * self._v[v0:v1] + c       # >= 0: the ray misses
                dist = height / np.maximum(-along, np.float32(1e-9))
                haze = np.clip((dist - HAZE_FROM) * (1.0 / HAZE_SPAN), 0.0, 1.0)
                image[v0:v1] = cv2.blendLinear(image[v0:v1], self._sky_u8[v0:v1], 1.0 - haze, haze)
        # exposure: a per-frame gain with a slight colour cast
        gain = (1.0 + self.rng.normal(0, 0.04)) * (1.0 + self.rng.normal(0, 0.01, 3))
        image = cv2.transform(image, np.diag(gain).astype(np.float32))
        if self._distort is not None:
            image = cv2.remap(image, *self._distort, interpolation=cv2.INTER_LINEAR)
        return image


def pose_matrix(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    return geometry.transform(geometry.rpy_to_matrix(roll, pitch, yaw), [x, y, z])
