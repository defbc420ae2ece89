"""``roughness``: an ablation, costs graded from the points' height steps and roughness.

It was this project's first 3-D baseline.  It reads a lawn's canopy and soil returns as rough
ground (a 2 cm height std already costs 0.9), which the paper's rigid 3-D method does not
(``geometric``); it stays to show what a graded geometric cost gives against RCA's."""

from __future__ import annotations

import numpy as np

from services.terrain.backends import Backend, PointsBackend, register_backend
from services.terrain.config import TerrainSettings

STEP_RADIUS = 0.2   # m: how far around a cell the geometric backend looks for a step


class RoughnessBackend(PointsBackend):
    """Cost graded from height steps and roughness of ``sensors/points``."""

    name = "roughness"
    model_id = "roughness"

    def fill(self, cost, points, projection) -> None:
        rows, cols = cost.shape
        p = points
        res = projection.resolution
        c = np.floor((p[:, 0] - projection.origin_x) / res).astype(np.int64)
        r = np.floor((p[:, 1] - projection.origin_y) / res).astype(np.int64)
        ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
        cell, z = r[ok] * cols + c[ok], p[ok, 2]
        if not cell.size:
            return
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


@register_backend("roughness", colour=(120, 200, 140), role="ablation", rank=1)
def make_roughness(settings: TerrainSettings, model_path: str | None) -> Backend:
    """Height steps and roughness from ``sensors/points``, graded (ablation; needs no model)."""
    return RoughnessBackend(settings)
