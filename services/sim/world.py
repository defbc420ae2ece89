"""The world of a scenario: where each terrain lies, how high the ground is, what it looks like."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import cv2
import numpy as np

from services.sim.scenario import Scenario
from services.sim.terrain import Terrain, TerrainParams

if TYPE_CHECKING:
    from services.sim import ground

REGION_RES = 0.02   # m per cell of the region map
KEEP_WORLDS = 2     # worlds ``world_of`` keeps built


class World:
    """A scenario's ground.  Its regions are laid out at once; what only the simulator
    needs (each terrain's height tiles and textures, the compiled ground, the camera's map)
    is built when first asked, so that a world read for its regions alone (the run
    watcher's) costs a few milliseconds and never starts numba."""

    def __init__(self, scenario: Scenario, seed: int = 0, render_res: float = 0.01):
        self.scenario, self.seed = scenario, seed
        self.size_x, self.size_y = scenario.size
        self.render_res = render_res
        self.params = [TerrainParams(terrain=scenario.background)] + list(scenario.regions)
        self.region_ids = ["background"] + [r.id for r in scenario.regions]
        self.classes = [p.terrain for p in self.params]
        nx, ny = int(np.ceil(self.size_x / REGION_RES)), int(np.ceil(self.size_y / REGION_RES))
        self.region_map = np.zeros((ny, nx), np.int16)
        for i, region in enumerate(scenario.regions, start=1):
            poly = np.array(region.vertices()) / REGION_RES
            cv2.fillPoly(self.region_map, [np.round(poly).astype(np.int32)], int(i))
        self.region_map.flags.writeable = False
        self._bounds = [self._region_bounds(i) for i in range(len(self.params))]
        flat = np.array([p.elevation for p in self.params])
        self.has_steps = any(p.elevation_to is not None for p in self.params) or \
            bool(np.any(flat != 0))

    @functools.cached_property
    def terrains(self) -> list[Terrain]:
        return [Terrain(p, self.seed * 1000 + i) for i, p in enumerate(self.params)]

    @functools.cached_property
    def has_soft_ground(self) -> bool:
        return any(t.sinkage > 0 for t in self.terrains)

    @functools.cached_property
    def ground(self) -> ground.GroundTables:
        """The terrains as the compiled ground takes them (``services.sim.ground``)."""
        return _ground().GroundTables.of(self)

    @functools.cached_property
    def albedo(self) -> np.ndarray:
        """The camera's top-down map of the world (read-only)."""
        albedo = self._render_albedo()
        albedo.flags.writeable = False
        return albedo

    def _region_bounds(self, i: int):
        if i == 0:
            return 0.0, 0.0, self.size_x, self.size_y
        v = np.array(self.scenario.regions[i - 1].vertices())
        return v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max()

    # --- queries (vectorised over points) ---------------------------------------------------

    def region_at(self, x, y) -> np.ndarray:
        """Region index (0: background) at world points."""
        rows, cols = self.region_map.shape
        col = (np.asarray(x, float) * (1 / REGION_RES)).astype(np.int64)
        row = (np.asarray(y, float) * (1 / REGION_RES)).astype(np.int64)
        return self.region_map[np.minimum(np.maximum(row, 0), rows - 1),
                               np.minimum(np.maximum(col, 0), cols - 1)]

    def region_index(self, x: float, y: float) -> int:
        """``region_at`` for one point, without numpy overhead."""
        rows, cols = self.region_map.shape
        col = min(max(int(x / REGION_RES), 0), cols - 1)
        row = min(max(int(y / REGION_RES), 0), rows - 1)
        return int(self.region_map[row, col])

    def elevation(self, x, y) -> np.ndarray:
        """Ground elevation without texture: region elevations, ramps rising linearly from a
        lip at their foot (the lower end: ``lip_vertical`` straight up, the rest 1:2)."""
        kernels = _ground()
        return kernels.at_points(kernels.elevations, self.ground, x, y)

    def height(self, x, y) -> np.ndarray:
        """Full ground height: elevation plus each terrain's surface texture (its random
        field, and its domes or blocks)."""
        kernels = _ground()
        return kernels.at_points(kernels.heights, self.ground, x, y)

    def sinkage(self, x, y) -> np.ndarray:
        """How deep a wheel sinks at world points once it has rolled in (soft ground): the
        class's sinkage scaled by the soft-spot field."""
        kernels = _ground()
        return kernels.at_points(kernels.sinkages, self.ground, x, y)

    def canopy(self, x, y, rng) -> np.ndarray:
        """Height above the ground of lidar returns at world points (vegetation)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        idx = self.region_at(x, y)
        first = idx.flat[0] if idx.size else 0
        if (idx == first).all():
            return np.broadcast_to(self.terrains[first].canopy(x, rng), x.shape).astype(float)
        out = np.zeros(x.shape)
        for i in np.unique(idx):
            mask = idx == i
            out[mask] = self.terrains[i].canopy(x[mask], rng)
        return out

    def terrain_at(self, x: float, y: float) -> Terrain:
        return self.terrains[self.region_index(x, y)]

    # --- appearance -------------------------------------------------------------------------

    def _render_albedo(self) -> np.ndarray:
        """The top-down RGB map the camera sees, row = y, col = x, at ``render_res``: each
        terrain's tile repeated from the map's origin, over the terrain's own cells.  Each
        region is painted within its bounding box only (the background, first, everywhere:
        the regions then paint over it)."""
        res = self.render_res
        nx, ny = int(np.ceil(self.size_x / res)), int(np.ceil(self.size_y / res))
        out = np.zeros((ny, nx, 3), np.uint8)
        scale = REGION_RES / res
        big = cv2.resize(self.region_map, (nx, ny), interpolation=cv2.INTER_NEAREST) \
            if scale != 1 else self.region_map
        for i, t in enumerate(self.terrains):
            box = self._albedo_box(i, scale, big)
            if box is None:
                continue
            r0, r1, c0, c1 = box
            tile = t.texture(res)
            th, tw = tile.shape[:2]
            reps = ((r1 - r0) // th + 2, (c1 - c0) // tw + 2, 1)
            paint = np.tile(tile, reps)[r0 % th:r0 % th + r1 - r0, c0 % tw:c0 % tw + c1 - c0]
            if i == 0:
                out[r0:r1, c0:c1] = paint
            else:
                mask = big[r0:r1, c0:c1] == i
                out[r0:r1, c0:c1][mask] = paint[mask]
        return out

    def _albedo_box(self, i: int, scale: float, big: np.ndarray):
        """Rows and columns (r0, r1, c0, c1) of ``big`` (the region map resized) that hold
        every cell of region ``i``, or None where it has none: found on the region map,
        widened by the nearest-neighbour resize's reach."""
        cells = self.region_map == i
        rows = np.flatnonzero(cells.any(axis=1))
        if not len(rows):
            return None
        cols = np.flatnonzero(cells.any(axis=0))
        ny, nx = big.shape
        pad = int(np.ceil(scale)) + 1
        r0, r1 = max(int(rows[0] * scale) - pad, 0), min(int((rows[-1] + 1) * scale) + pad, ny)
        c0, c1 = max(int(cols[0] * scale) - pad, 0), min(int((cols[-1] + 1) * scale) + pad, nx)
        return r0, r1, c0, c1


def _ground():
    """``services.sim.ground``, imported where a height is first asked (numba takes a
    process about a second to start)."""
    from services.sim import ground

    return ground


_built: dict[tuple[str, int], World] = {}


def world_of(scenario: Scenario, seed: int = 0) -> World:
    """The world of ``scenario`` and ``seed``, built once per process: a world is only read
    (its arrays are made read-only), and the evaluation drives every backend over the same
    one.  The last ``KEEP_WORLDS`` are kept."""
    key = (scenario.model_dump_json(), seed)
    world = _built.pop(key, None)
    if world is None:
        world = World(scenario, seed)
    _built[key] = world
    while len(_built) > KEEP_WORLDS:
        del _built[next(iter(_built))]
    return world
