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
        _read(*self._args(x.reshape(-1), y.reshape(-1), pose, now, decay_ns, default),
              out.reshape(-1))
        return out

    def worst_mean(self, x, y, now: int, decay_ns: int, default=np.nan, pose=None) -> np.ndarray:
        """``read(...).max(axis=-1).mean(axis=-1)``, the same float32s, without the reads:
        points (... x along x across), the worst across, its mean along."""
        x, y = np.asarray(x), np.asarray(y)
        if math.isnan(self.ox):
            return np.full(x.shape[:-2], default, np.float32)
        out = np.empty(x.shape[:-2], np.float32)
        _worst_mean(*self._args(x.reshape(-1, *x.shape[-2:]), y.reshape(-1, *y.shape[-2:]),
                                pose, now, decay_ns, default), out.reshape(-1))
        return out

    def any_above(self, x, y, now: int, decay_ns: int, level: float, default=np.nan,
                  pose=None) -> np.ndarray:
        """``(read(...) > level).any(axis=(-2, -1))`` (points ... x along x across)."""
        x, y = np.asarray(x), np.asarray(y)
        if math.isnan(self.ox):
            return np.full(x.shape[:-2], bool(np.float32(default) > level))
        out = np.empty(x.shape[:-2], bool)
        _any_above(*self._args(x.reshape(-1, *x.shape[-2:]), y.reshape(-1, *y.shape[-2:]),
                               pose, now, decay_ns, default), np.float32(level), out.reshape(-1))
        return out

    def _args(self, x, y, pose, now, decay_ns, default) -> tuple:
        """The kernels' arguments: the points as float32 or float64, and the pose's and the
        grid's numbers in the points' type (numpy's arithmetic: a Python float takes the
        array's type)."""
        if x.dtype != np.float32:
            x, y = x.astype(np.float64, copy=False), y.astype(np.float64, copy=False)
        one = x.dtype.type
        px, py, yaw = (0.0, 0.0, 0.0) if pose is None else pose
        return (self.value, self.seen, x, y, pose is not None, one(px), one(py),
                one(math.cos(yaw)), one(math.sin(yaw)), one(self.ox), one(self.oy),
                one(self.res), now, decay_ns, np.float32(default))

    def fresh(self, now: int, decay_ns: int) -> np.ndarray:
        """The whole grid, NaN where a cell was never seen or is older than ``decay_ns``."""
        stale = (now - self.seen > decay_ns) | (self.seen == 0)
        return np.where(stale, np.float32(np.nan), self.value)

    def centre_of(self, r, c):
        """Odometry coordinates of cell centres."""
        return (self.ox + (np.asarray(c) + 0.5) * self.res,
                self.oy + (np.asarray(r) + 0.5) * self.res)


@njit(cache=True, inline="always")
def _value(value, seen, x, y, moved, px, py, c, s, ox, oy, res, now, decay_ns, default):
    """One point (moved by the pose), its cell, its value if fresh, else ``default``."""
    if moved:
        x, y = px + c * x - s * y, py + s * x + c * y
    n = value.shape[0]
    col, row = np.floor((x - ox) / res), np.floor((y - oy) / res)
    if not (0 <= col < n and 0 <= row < n):        # NaN too
        return default
    r, k = int(row), int(col)
    v = value[r, k]
    return v if now - seen[r, k] <= decay_ns and np.isfinite(v) else default


@njit(cache=True)
def _read(value, seen, x, y, moved, px, py, c, s, ox, oy, res, now, decay_ns, default, out):
    for i in range(x.size):
        out[i] = _value(value, seen, x[i], y[i], moved, px, py, c, s, ox, oy, res, now,
                        decay_ns, default)


@njit(cache=True)
def _worst_mean(value, seen, x, y, moved, px, py, c, s, ox, oy, res, now, decay_ns, default,
                out):
    paths, along, across = x.shape
    worst = np.empty(along, np.float32)
    for p in range(paths):
        for i in range(along):
            top = _value(value, seen, x[p, i, 0], y[p, i, 0], moved, px, py, c, s, ox, oy,
                         res, now, decay_ns, default)
            for k in range(1, across):
                v = _value(value, seen, x[p, i, k], y[p, i, k], moved, px, py, c, s, ox, oy,
                           res, now, decay_ns, default)
                if top == top and (v != v or v > top):     # np.max: a NaN wins
                    top = v
            worst[i] = top
        out[p] = pairwise_sum(worst) / np.float32(along)


@njit(cache=True)
def _any_above(value, seen, x, y, moved, px, py, c, s, ox, oy, res, now, decay_ns, default,
               level, out):
    paths, along, across = x.shape
    for p in range(paths):
        out[p] = False
        for i in range(along):
            for k in range(across):
                if _value(value, seen, x[p, i, k], y[p, i, k], moved, px, py, c, s, ox, oy,
                          res, now, decay_ns, default) > level:
                    out[p] = True
                    break
            if out[p]:
                break


@njit(cache=True)
def _block_sum(a, lo, n):
    """numpy's sum of up to 128 numbers: eight accumulators, then the rest (fewer than 8:
    one after the other)."""
    if n < 8:
        res = a[lo]
        for i in range(lo + 1, lo + n):
            res += a[i]
        return res
    r = a[lo:lo + 8].copy()
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a):
    """``np.sum(a)`` of a 1-D array of one or more numbers, the same float in the same type:
    numpy halves a longer run (on a multiple of eight) until the pieces are blocks of 128
    or fewer, and adds the halves' sums.  The halving runs on an explicit stack (numba's
    cache cannot hold a function that calls itself)."""
    tasks = np.empty((192, 3), np.int64)        # (lo, n, 0: to sum / 1: add the last two)
    sums = np.empty(64, a.dtype)
    tasks[0] = (0, a.size, 0)
    top, count = 1, 0
    while top:
        top -= 1
        lo, n, add = tasks[top]
        if add:
            count -= 1
            sums[count - 1] += sums[count]
        elif n <= 128:
            sums[count] = _block_sum(a, lo, n)
            count += 1
        else:
            half = n // 2
            half -= half % 8
            tasks[top] = (lo, n, 1)                       # after both halves
            tasks[top + 1] = (lo + half, n - half, 0)     # then the right half
            tasks[top + 2] = (lo, half, 0)                # the left half first
            top += 3
    return sums[0]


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
