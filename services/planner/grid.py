"""Rolling grids in the odometry frame: a value per cell and the stamp it was seen at."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


class RollingGrid:
    """Cells around the chair in the odometry frame: a value and when it was seen."""

    def __init__(self, size: float, resolution: float):
        self.res = resolution
        self.n = int(round(size / resolution))
        self.value = np.full((self.n, self.n), np.nan, np.float32)
        self.seen = np.zeros((self.n, self.n), np.int64)
        self.ox = self.oy = math.nan   # odom coordinates of cell (0, 0)'s corner (nan: none yet)

    def copy(self) -> RollingGrid:
        out = RollingGrid.__new__(RollingGrid)
        out.res, out.n, out.ox, out.oy = self.res, self.n, self.ox, self.oy
        out.value, out.seen = self.value.copy(), self.seen.copy()
        return out

    def recentre(self, x: float, y: float) -> None:
        half = self.n * self.res / 2
        if math.isnan(self.ox):
            self.ox, self.oy = x - half, y - half
            return
        cx, cy = self.ox + half, self.oy + half
        if abs(x - cx) < half / 4 and abs(y - cy) < half / 4:
            return
        dc = int(round((x - cx) / self.res))
        dr = int(round((y - cy) / self.res))
        self.value = _shift(self.value, dr, dc, np.nan)
        self.seen = _shift(self.seen, dr, dc, 0)
        self.ox += dc * self.res
        self.oy += dr * self.res

    def cells(self, x, y):
        c = np.floor((np.asarray(x) - self.ox) / self.res).astype(np.int64)
        r = np.floor((np.asarray(y) - self.oy) / self.res).astype(np.int64)
        inside = (c >= 0) & (c < self.n) & (r >= 0) & (r < self.n)
        return r, c, inside

    def write(self, x, y, values, stamp: int) -> None:
        r, c, inside = self.cells(x, y)
        self.value[r[inside], c[inside]] = values[inside]
        self.seen[r[inside], c[inside]] = stamp

    def read(self, x, y, now: int, decay_ns: int, default=np.nan, pose=None) -> np.ndarray:
        """The values (float32) at odom points: ``default`` outside the grid, where a cell
        was never seen, or where it is older than ``decay_ns`` at ``now``.  With ``pose``
        (x, y, yaw), (x, y) are base-frame points moved into odom by it, as ``to_odom``
        moves them, in their own precision (float32 points stay float32)."""
        x, y = np.asarray(x), np.asarray(y)
        out = np.empty(x.shape, np.float32)
        if math.isnan(self.ox):
            out.fill(default)
            return out
        if x.dtype != np.float32:
            x, y = x.astype(np.float64, copy=False), y.astype(np.float64, copy=False)
        px, py, yaw = (0.0, 0.0, 0.0) if pose is None else pose
        one = x.dtype.type                     # numpy's arithmetic: a Python float takes
        _read(self.value, self.seen, np.ascontiguousarray(x).reshape(-1),   # the points' type
              np.ascontiguousarray(y).reshape(-1), pose is not None, one(px), one(py),
              one(math.cos(yaw)), one(math.sin(yaw)), one(self.ox), one(self.oy), one(self.res),
              now, decay_ns, np.float32(default), out.reshape(-1))
        return out

    def fresh(self, now: int, decay_ns: int) -> np.ndarray:
        """The whole grid, NaN where a cell was never seen or is older than ``decay_ns``."""
        stale = (now - self.seen > decay_ns) | (self.seen == 0)
        return np.where(stale, np.float32(np.nan), self.value)

    def centre_of(self, r, c):
        """Odometry coordinates of cell centres."""
        return (self.ox + (np.asarray(c) + 0.5) * self.res,
                self.oy + (np.asarray(r) + 0.5) * self.res)


@njit(cache=True)
def _read(value, seen, x, y, moved, px, py, c, s, ox, oy, res, now, decay_ns, default, out):
    """``RollingGrid.read``'s loop: each point (moved by the pose), its cell, its value if
    fresh.  The arithmetic is in the points' type, as numpy's would be."""
    n = value.shape[0]
    for i in range(x.size):
        xi, yi = x[i], y[i]
        if moved:
            xi, yi = px + c * x[i] - s * y[i], py + s * x[i] + c * y[i]
        col, row = np.floor((xi - ox) / res), np.floor((yi - oy) / res)
        if not (0 <= col < n and 0 <= row < n):        # NaN too
            out[i] = default
            continue
        r, k = int(row), int(col)
        v = value[r, k]
        out[i] = v if now - seen[r, k] <= decay_ns and np.isfinite(v) else default


def _shift(a: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    out = np.full_like(a, fill)
    n = a.shape[0]
    if abs(dr) >= n or abs(dc) >= n:
        return out
    src_r = slice(max(dr, 0), n + min(dr, 0))
    dst_r = slice(max(-dr, 0), n + min(-dr, 0))
    src_c = slice(max(dc, 0), n + min(dc, 0))
    dst_c = slice(max(-dc, 0), n + min(-dc, 0))
    out[dst_r, dst_c] = a[src_r, src_c]
    return out
