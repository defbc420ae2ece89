"""The terrain core: one camera frame in, per-patch costs and a bird's-eye costmap out.

Pure: no Zenoh, no threads.  Per frame:

1. decode the image (raw or JPEG) and undistort it with the camera model;
2. cut the lower half into ``patch_size`` patches every ``stride`` pixels;
3. one batched call of the backend;
4. ``ImageCost``: the costs with their boxes;
5. ``Costmap``: each 0.1 m ground cell of base_link (0..8 m ahead, ±4 m across)
   takes the cost of the patch whose centre is nearest to where the cell lands
   in the image (``shared.camera``, the geometry the simulator renders with);
   cells outside the patches are NaN, unknown.

The projection depends only on the camera, so it is computed once per
``camera/info`` and a frame costs one lookup.  A backend swap requested at any
time takes effect at the start of the next frame: every frame gets exactly one
costmap, from the old backend or the new one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import cv2
import numpy as np

from services.terrain.config import TerrainSettings
from shared import messages as m
from shared.camera import PinholeCamera


class PatchGrid:
    """Patch boxes over the lower half of the image."""

    def __init__(self, width: int, height: int, patch: int, stride: int):
        top = height // 2
        if height - top < patch or width < patch:
            raise ValueError(f"a {width}x{height} image has no room for {patch} px patches")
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


class Backend(ABC):
    name: str = ""
    model_id: str = ""

    @abstractmethod
    def patch_costs(self, image: np.ndarray, grid: PatchGrid) -> np.ndarray | None:
        """Costs of the patches of an undistorted RGB frame (None: see ``grid_costs``)."""

    def grid_costs(self, projection: GroundProjection) -> np.ndarray | None:
        """A costmap made without the image (geometry); None for image backends."""
        return None

    def on_points(self, msg: m.PointCloud) -> None:
        pass


class ModelBackend(Backend):
    """An ONNX model under the contract: ``rca`` (cost head) or ``semantic`` (classes)."""

    def __init__(self, name: str, model):
        self.name, self.model, self.model_id = name, model, model.model_id

    def patches(self, image: np.ndarray, grid: PatchGrid) -> np.ndarray:
        s = self.model.input_size
        out = np.empty((len(grid.boxes), s, s, 3), np.float32)
        for i, (x0, y0, x1, y1) in enumerate(grid.boxes):
            out[i] = cv2.resize(image[y0:y1, x0:x1], (s, s), interpolation=cv2.INTER_AREA)
        out = (out * (1.0 / 255.0) - self.model.mean) / self.model.std
        return np.ascontiguousarray(out.transpose(0, 3, 1, 2))

    def patch_costs(self, image, grid):
        return self.model.run(self.patches(image, grid))


STEP_RADIUS = 0.2   # m: how far around a cell the geometric backend looks for a step


class GeometricBackend(Backend):
    """The paper's 3-D baseline: cost from height steps and roughness of ``sensors/points``,
    in the spirit of CMU's terrainAnalysis (obstacle 0.15 m, ground 0.10 m)."""

    name = "geometric"
    model_id = "geometric"

    def __init__(self, s: TerrainSettings):
        self.s = s
        self.points: np.ndarray | None = None

    def on_points(self, msg: m.PointCloud) -> None:
        self.points = np.asarray(msg.points, np.float64)

    def patch_costs(self, image, grid):
        return None

    def grid_costs(self, projection: GroundProjection) -> np.ndarray:
        rows, cols = projection.index.shape
        cost = np.full((rows, cols), np.nan, np.float32)
        if self.points is None or not len(self.points):
            return cost
        p = self.points
        res = projection.resolution
        c = np.floor((p[:, 0] - projection.origin_x) / res).astype(np.int64)
        r = np.floor((p[:, 1] - projection.origin_y) / res).astype(np.int64)
        ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
        cell, z = r[ok] * cols + c[ok], p[ok, 2]
        if not cell.size:
            return cost
        n = np.bincount(cell, minlength=rows * cols)
        mean = np.bincount(cell, z, minlength=rows * cols) / np.maximum(n, 1)
        var = np.bincount(cell, z * z, minlength=rows * cols) / np.maximum(n, 1) - mean ** 2
        top = np.full(rows * cols, -np.inf)
        low = np.full(rows * cols, np.inf)
        np.maximum.at(top, cell, z)
        np.minimum.at(low, cell, z)
        # a step: the highest point within STEP_RADIUS of the cell over the lowest, so a
        # curb's edge is an obstacle and the top of the curb, flat, is ground again
        top2, low2 = top.reshape(rows, cols), low.reshape(rows, cols)
        k = max(1, int(round(STEP_RADIUS / res)))
        pad_top = np.pad(top2, k, constant_values=-np.inf)
        pad_low = np.pad(low2, k, constant_values=np.inf)
        span = range(2 * k + 1)
        near_top = np.max([pad_top[i:i + rows, j:j + cols] for i in span for j in span], axis=0)
        near_low = np.min([pad_low[i:i + rows, j:j + cols] for i in span for j in span], axis=0)
        step = near_top - near_low
        rough = np.sqrt(np.maximum(var, 0)).reshape(rows, cols)
        s = self.s
        value = np.clip(np.maximum((step - 0.02) / (s.ground_height - 0.02),
                                   rough / s.roughness_scale) * 0.9, 0, 0.9)
        value[step >= s.obstacle_height] = 1.0
        known = n.reshape(rows, cols) > 0
        cost[known] = value[known]
        return cost


class TerrainCore:
    def __init__(self, settings: TerrainSettings, camera: PinholeCamera, backend: Backend):
        self.s = settings
        self.backend = backend
        self._pending: Backend | None = None
        self._points: m.PointCloud | None = None
        self.set_camera(camera)
        self.frames = 0

    def set_camera(self, camera: PinholeCamera) -> None:
        self.camera = camera
        self.grid = PatchGrid(camera.width, camera.height, self.s.patch_size, self.s.stride)
        self.projection = GroundProjection(camera, self.grid, self.s.resolution, self.s.range_m,
                                           self.s.width_m)

    def on_camera_info(self, info: m.CameraInfo) -> None:
        cam = PinholeCamera.from_info(info)
        same = (np.allclose(cam.k, self.camera.k) and np.allclose(cam.d, self.camera.d)
                and np.allclose(cam.base_from_camera, self.camera.base_from_camera)
                and (cam.width, cam.height) == (self.camera.width, self.camera.height))
        if not same:
            self.set_camera(cam)

    def on_points(self, msg: m.PointCloud) -> None:
        self._points = msg
        self.backend.on_points(msg)
        if self._pending is not None:
            self._pending.on_points(msg)

    @property
    def serving(self) -> Backend:
        """The backend of the next frame (the one a pending swap brings, if any)."""
        return self._pending or self.backend

    def swap(self, backend: Backend) -> None:
        """Serve ``backend`` from the next frame on (safe to call from another thread)."""
        if self._points is not None:
            backend.on_points(self._points)
        self._pending = backend

    def on_image(self, image: m.Image) -> tuple[m.ImageCost, m.Costmap]:
        pending, self._pending = self._pending, None
        if pending is not None:
            self.backend = pending
        return self.evaluate(image, self.backend)

    def evaluate(self, image: m.Image, backend: Backend) -> tuple[m.ImageCost, m.Costmap]:
        if (image.width, image.height) != (self.camera.width, self.camera.height):
            raise ValueError(f"image is {image.width}x{image.height}, the camera is "
                             f"{self.camera.width}x{self.camera.height}")
        pixels = self.camera.undistort_image(np.ascontiguousarray(image.to_rgb()))
        costs = backend.patch_costs(pixels, self.grid)
        grid = backend.grid_costs(self.projection)
        if grid is None:
            grid = self.projection.costmap(costs)
        elif costs is None:
            costs = self.projection.patch_means(grid)
        self.frames += 1
        stamp = image.header.stamp
        image_cost = m.ImageCost(
            header=m.Header(stamp=stamp, frame_id=image.header.frame_id or "camera_optical"),
            image_width=image.width, image_height=image.height, boxes=self.grid.boxes,
            cost=np.asarray(costs, np.float32), rows=self.grid.rows, cols=self.grid.cols,
            backend=backend.name, model_id=backend.model_id)
        costmap = m.Costmap(
            header=m.Header(stamp=stamp, frame_id="base_link"), resolution=self.s.resolution,
            origin_x=self.projection.origin_x, origin_y=self.projection.origin_y,
            cost=grid.astype(np.float32), backend=backend.name, model_id=backend.model_id)
        return image_cost, costmap


def make_backend(name: str, settings: TerrainSettings, model_path: str | None = None) -> Backend:
    """The registry of backends: ``rca`` and ``semantic`` load a model under the contract
    (``ContractError`` if it breaks it); ``geometric`` needs none."""
    if name == "geometric":
        return GeometricBackend(settings)
    if name not in ("rca", "semantic"):
        raise ValueError(f"unknown backend {name!r}; backends: rca, semantic, geometric")
    from services.terrain.contract import ContractError, load
    path = model_path or settings.models.get(name)
    if not path:
        raise ContractError(f"no model configured for {name} ([terrain.models] {name} = PATH)")
    model = load(path, settings.threads, settings.class_costs or None)
    if model.kind != name:
        raise ContractError(f"{path}: is a {model.kind} model, not {name}")
    if model.patch_size != settings.patch_size:
        raise ContractError(f"{path}: made for {model.patch_size} px patches, the service "
                            f"cuts {settings.patch_size}")
    return ModelBackend(name, model)


BACKENDS = ("rca", "semantic", "geometric")
