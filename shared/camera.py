"""The pinhole camera: projection K[R|t], unprojection and ground-plane homographies.

One module for every user of the camera geometry: the simulator renders with
it, the terrain service projects costs onto the ground with it, training crops
footprints with it.  Pixel coordinates ``(u, v)`` are of the undistorted
(ideal pinhole) image unless a function says otherwise; ``(0, 0)`` is the centre
of the top-left pixel.  The ground is the plane z = 0 of ``base_link``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shared import geometry
from shared import messages as m


class PinholeCamera:
    """Intrinsics ``k`` (3x3), plumb_bob distortion ``d`` and the camera-in-base pose.

    ``base_from_camera`` (4x4) maps optical-frame points (x right, y down, z
    forward) to ``base_link``: ``p_base = R p_cam + t``.
    """

    def __init__(self, k, d, width: int, height: int, base_from_camera):
        self.k = np.asarray(k, dtype=float).reshape(3, 3)
        self.d = np.asarray(d, dtype=float).ravel()
        self.width, self.height = int(width), int(height)
        self.base_from_camera = np.asarray(base_from_camera, dtype=float)
        r, t = self.base_from_camera[:3, :3], self.base_from_camera[:3, 3]
        self.r_cb = r.T                      # camera from base
        self.t_cb = -r.T @ t
        self.k_inv = np.linalg.inv(self.k)
        self._undistort_maps: tuple[Any, Any] | None = None

    # --- construction ---------------------------------------------------------------------

    @classmethod
    def from_settings(cls, cam) -> PinholeCamera:
        """From the config's ``[camera]`` section (``shared.config.CameraSettings``)."""
        k = [[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]]
        mount = cam.mount
        r = geometry.rpy_to_matrix(mount.roll, mount.pitch, mount.yaw) @ geometry.BODY_FROM_OPTICAL
        return cls(k, cam.distortion, cam.width, cam.height,
                   geometry.transform(r, [mount.x, mount.y, mount.z]))

    @classmethod
    def from_info(cls, info: m.CameraInfo) -> PinholeCamera:
        tr = info.camera_in_base
        r = geometry.quat_to_matrix(tr.rotation.as_array())
        return cls(info.k, info.d, info.width, info.height,
                   geometry.transform(r, tr.translation.as_array()))

    def same_as(self, other: PinholeCamera) -> bool:
        """The same intrinsics, distortion, size and mount (what a new ``camera/info``
        must change before anything computed from the camera is made again)."""
        return (np.allclose(self.k, other.k) and np.allclose(self.d, other.d)
                and np.allclose(self.base_from_camera, other.base_from_camera)
                and (self.width, self.height) == (other.width, other.height))

    def scaled(self, factor: int) -> PinholeCamera:
        """The same camera on an image ``factor`` times smaller (a decode at reduced scale):
        focal lengths and the principal point scale (pixel centres at +0.5), distortion,
        which acts on normalised coordinates, does not."""
        if factor == 1:
            return self
        s = 1.0 / factor
        k = self.k.copy()
        k[0, 0] *= s
        k[1, 1] *= s
        k[0, 2] = (k[0, 2] + 0.5) * s - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * s - 0.5
        return PinholeCamera(k, self.d, -(-self.width // factor), -(-self.height // factor),
                             self.base_from_camera)

    def to_info(self, header: m.Header) -> m.CameraInfo:
        r, t = self.base_from_camera[:3, :3], self.base_from_camera[:3, 3]
        return m.CameraInfo(
            header=header, height=self.height, width=self.width, d=self.d.copy(), k=self.k.copy(),
            camera_in_base=m.Transform(translation=m.Vector3.from_array(t),
                                       rotation=m.Quaternion.from_array(geometry.matrix_to_quat(r))))

    # --- projection -----------------------------------------------------------------------

    @property
    def extrinsic(self) -> np.ndarray:
        """[R|t], 3x4: base_link points to camera coordinates."""
        return np.hstack([self.r_cb, self.t_cb[:, None]])

    @property
    def projection(self) -> np.ndarray:
        """P = K[R|t], 3x4."""
        return self.k @ self.extrinsic

    def project(self, points_base) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 base_link points: pixel coordinates (Nx2) and depth along z (N,).

        Points with depth <= 0 are behind the camera; their pixels are NaN.
        """
        p = np.asarray(points_base, dtype=float).reshape(-1, 3)
        cam = p @ self.r_cb.T + self.t_cb
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = cam @ self.k.T
            uv = uvw[:, :2] / uvw[:, 2:3]
        uv[depth <= 0] = np.nan
        return uv, depth

    def in_image(self, uv) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        return ((uv[:, 0] >= -0.5) & (uv[:, 0] < self.width - 0.5)
                & (uv[:, 1] >= -0.5) & (uv[:, 1] < self.height - 0.5))

    def rays(self, uv) -> np.ndarray:
        """Unit direction (Nx3, base_link) of the ray through each pixel."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        homog = np.hstack([uv, np.ones((len(uv), 1))])
        d = homog @ self.k_inv.T @ self.r_cb      # (R_cb^T applied row-wise) -> base frame
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @property
    def center(self) -> np.ndarray:
        """Optical centre in base_link."""
        return self.base_from_camera[:3, 3].copy()

    def unproject(self, uv, depth) -> np.ndarray:
        """Base_link points at ``depth`` (camera z) along each pixel's ray."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        homog = np.hstack([uv, np.ones((len(uv), 1))])
        cam = (homog @ self.k_inv.T) * np.asarray(depth, dtype=float).reshape(-1, 1)
        return (cam - self.t_cb) @ self.r_cb       # R_cb^T (cam - t_cb)

    # --- the ground plane -----------------------------------------------------------------

    def ground_homography(self, ground_z: float = 0.0) -> np.ndarray:
        """H (3x3) taking ground points (x, y, 1) of the plane z = ground_z to pixels."""
        p = self.projection
        return np.column_stack([p[:, 0], p[:, 1], p[:, 2] * ground_z + p[:, 3]])

    def image_to_ground(self, uv, ground_z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Ground points (Nx2, x y in base_link) seen at pixels, and whether the ray hits it.

        A pixel at or above the horizon never reaches the ground: its point is NaN.
        """
        rays = self.rays(uv)
        c = self.center
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (ground_z - c[2]) / rays[:, 2]
        hits = np.isfinite(s) & (s > 0)
        xy = c[:2] + rays[:, :2] * s[:, None]
        xy[~hits] = np.nan
        return xy, hits

    # --- distortion -----------------------------------------------------------------------

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.d != 0))

    def distort_points(self, uv) -> np.ndarray:
        """Ideal pixels to where the real (distorted) lens puts them."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if not self.distorted:
            return uv.copy()
        import cv2
        norm = np.hstack([uv, np.ones((len(uv), 1))]) @ self.k_inv.T
        pts, _ = cv2.projectPoints(norm.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.k, self.d)
        return pts.reshape(-1, 2)

    def undistort_points(self, uv) -> np.ndarray:
        """Distorted (raw image) pixels to ideal pixels."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if not self.distorted:
            return uv.copy()
        import cv2
        return cv2.undistortPoints(uv.reshape(-1, 1, 2), self.k, self.d, P=self.k).reshape(-1, 2)

    def undistort_image(self, image: np.ndarray) -> np.ndarray:
        """The ideal pinhole image; the remap tables are built once and cached."""
        if not self.distorted:
            return image
        import cv2
        if self._undistort_maps is None:
            self._undistort_maps = cv2.initUndistortRectifyMap(
                self.k, self.d, None, self.k, (self.width, self.height), cv2.CV_16SC2)
        map1, map2 = self._undistort_maps
        return cv2.remap(image, map1, map2, interpolation=cv2.INTER_LINEAR)


def plane_homography(r, t, n, d: float) -> np.ndarray:
    """H = R - t nᵀ / d, the homography a plane induces between two views.

    Points X on the plane nᵀX = d (d > 0, source camera frame) move to
    X' = R X - t in the new view, where t = R c for the new centre c.
    """
    r = np.asarray(r, dtype=float)
    return r - np.outer(np.asarray(t, float), np.asarray(n, float)) / float(d)


def view_homography(k, r, t, n, d: float, k_new=None) -> np.ndarray:
    """Pixel homography p_b ~ K' H K⁻¹ p_c (the paper's bird's-eye view: p_b = λ K H K⁻¹ p_c)."""
    k = np.asarray(k, dtype=float)
    k_new = k if k_new is None else np.asarray(k_new, dtype=float)
    return k_new @ plane_homography(r, t, n, d) @ np.linalg.inv(k)
