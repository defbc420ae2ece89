"""Obstacles from geometry, whatever the backend: the planner's ground and obstacle memories.

Each cell's ground is the lowest return it gave within ``decay_time`` (CMU's terrain
analysis keeps a low quantile of the returns gathered over time): the beams that reach a
lawn's soil between the blades set its ground, a curb's top stays a curb's top.  A cell is
blocked where its ground differs from a neighbour's by more than ``max_step`` (a curb the
chair cannot climb; a ramp's slope over one cell stays far below it) or a return in it
stands more than ``obstacle_height`` above the lowest ground around it (a flowerbed's
canopy, a wall).  Pure: the planner core places each scan and feeds it here.
"""

from __future__ import annotations

import numpy as np

from services.planner.config import PlannerSettings
from services.planner.grid import RollingGrid
from shared.ground import around


class ObstacleMap:
    def __init__(self, settings: PlannerSettings):
        self.s = settings
        self.ground = RollingGrid(settings.memory_size, settings.resolution)  # lowest return z
        self.obstacle = RollingGrid(settings.memory_size, settings.resolution)

    def recentre(self, x: float, y: float) -> None:
        self.ground.recentre(x, y)
        self.obstacle.recentre(x, y)

    def fuse(self, world: np.ndarray, stamp: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One scan's returns in odom (N x 3) into the memories: the centres (x, y) of the
        cells it saw and whether each is blocked (empty where it saw none)."""
        g = self.ground
        r, c, inside = g.cells(world[:, 0], world[:, 1])
        if not inside.any():
            return np.empty(0), np.empty(0), np.empty(0, bool)
        r, c, z = r[inside], c[inside], world[inside, 2]
        # only the window the points cover (and the cells a step or the growth reaches)
        r0, c0 = max(0, int(r.min()) - 2), max(0, int(c.min()) - 2)
        r1, c1 = min(g.n, int(r.max()) + 3), min(g.n, int(c.max()) + 3)
        h, w = r1 - r0, c1 - c0
        cell = (r - r0) * w + (c - c0)
        low = np.full(h * w, np.inf)
        np.minimum.at(low, cell, z)
        flat_top = np.full(h * w, -np.inf)
        np.maximum.at(flat_top, cell, z)
        seen = np.isfinite(low).reshape(h, w)
        window = (slice(r0, r1), slice(c0, c1))
        fresh = (stamp - g.seen[window] <= int(self.s.decay_time * 1e9)) & (g.seen[window] > 0)
        ground = np.where(fresh, g.value[window], np.nan)
        ground = np.where(seen, np.fmin(ground, low.reshape(h, w)), ground)
        g.value[window][seen] = ground[seen]
        g.seen[window][seen] = stamp
        low_around, high_around = around(ground)
        with np.errstate(invalid="ignore"):     # NaN (no ground): no step, nothing tall
            step = np.nan_to_num(np.fmax(high_around - ground, ground - low_around), nan=0.0)
            tall = flat_top.reshape(h, w) - low_around > self.s.obstacle_height
        blocked = (step > self.s.max_step) | tall
        # grown by one cell, so that a path's samples cannot slip through a thin obstacle
        grown = np.pad(blocked, 1)
        blocked = np.max([grown[i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=0)
        rows, cols = np.nonzero(seen)
        wx, wy = g.centre_of(rows + r0, cols + c0)
        flags = blocked[rows, cols]
        self.obstacle.write(wx, wy, flags.astype(np.float32), stamp)
        return wx, wy, flags

    def blocked(self, fx, fy, stamp: int) -> np.ndarray:
        """Whether each odom point is on an obstacle (unknown: free)."""
        return self.obstacle.read(fx, fy, stamp, int(self.s.decay_time * 1e9), default=0.0) > 0.5
