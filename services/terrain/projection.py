"""Where the patches lie in the image and where each ground cell of the costmap lands in
it: the geometry the terrain core and its backends share (it depends on the camera only)."""

from __future__ import annotations

import numpy as np

from shared.camera import PinholeCamera


class PatchGrid:
    """Patch boxes over the lower half of the image."""

    def __init__(self, width: int, height: int, patch: int, stride: int):
        top = height // 2
        if height - top < patch or width < patch:
            raise ValueError(f"a {width}x{height} camera is too small for {patch} px patches "
                             f"over the lower half of the image ([terrain] patch_size): the "
                             f"smallest it serves is {patch}x{2 * patch}")
        xs = list(range(0, width - patch + 1, stride))
        ys = list(range(top, height - patch + 1, stride))
        self.rows, self.cols = len(ys), len(xs)
        self.boxes = np.array([[x, y, x + patch, y + patch] for y in ys for x in xs], np.int32)
        self.centres = (self.boxes[:, :2] + self.boxes[:, 2:]) / 2.0 - 0.5
        self.patch = patch


class GroundProjection:
    """Which patch each ground cell of the costmap falls in (-1: none, unknown)."""

    def __init__(self, camera: PinholeCamera, grid: PatchGrid, resolution: float,
                 range_m: float, width_m: float):
        self.resolution = resolution
        self.origin_x, self.origin_y = 0.0, -width_m / 2
        nx, ny = int(round(range_m / resolution)), int(round(width_m / resolution))
        cx = self.origin_x + (np.arange(nx) + 0.5) * resolution
        cy = self.origin_y + (np.arange(ny) + 0.5) * resolution
        gx, gy = np.meshgrid(cx, cy)                      # rows = y, cols = x
        pts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        uv, depth = camera.project(pts)
        d = uv[:, None, :] - grid.centres[None, :, :]              # cells x patches x 2
        with np.errstate(invalid="ignore"):
            within = (np.abs(d) <= grid.patch / 2).all(axis=2) & (depth > 0)[:, None]
        dist = np.where(within, np.hypot(d[..., 0], d[..., 1]), np.inf)
        index = np.where(within.any(axis=1), np.argmin(dist, axis=1), -1)
        self.index = index.reshape(ny, nx)
        self.n_patches = len(grid.boxes)

    @property
    def shape(self) -> tuple[int, int]:
        """The costmap's (rows, cols): rows along y (across), cols along x (ahead)."""
        return self.index.shape

    def costmap(self, patch_costs: np.ndarray) -> np.ndarray:
        table = np.append(np.asarray(patch_costs, np.float32), np.float32(np.nan))
        return table[self.index]                          # -1 picks the NaN at the end

    def patch_means(self, grid_costs: np.ndarray) -> np.ndarray:
        """Per patch, the mean of the known cells that land in it (NaN if none)."""
        idx = self.index.ravel()
        vals = np.asarray(grid_costs, np.float64).ravel()
        keep = (idx >= 0) & np.isfinite(vals)
        sums = np.bincount(idx[keep], vals[keep], minlength=self.n_patches)
        counts = np.bincount(idx[keep], minlength=self.n_patches)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (sums / counts).astype(np.float32)
