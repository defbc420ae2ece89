"""``geometric``: the paper's 3-D baseline, the world as rigid 3-D objects [chao2021].

After CMU's terrain analysis, the usual implementation: the points are binned in 0.2 m
planar voxels (``planarVoxelSize``), a voxel's ground is the 0.25 quantile of its returns'
heights (``quantileZ``), and a voxel with a return more than ``obstacle_height`` above its
ground is an obstacle.  Everything else is ground, costed only by its geometry: the range of
the ground heights over the voxel and its eight neighbours (a slope, a step), free below
``ground_height`` (CMU's ``groundHeightThre``, 0.1 m) and rising to 1 at ``obstacle_height``.
Nothing comes from the scatter of the returns, so a lawn whose soil the beams reach is
ground like asphalt, and the method "tends to generate a straight-line path wherever
terrain heights permit" (the paper, of [chao2021]).
"""

from __future__ import annotations

import numpy as np

from services.terrain.backends import Backend, PointsBackend, register_backend
from services.terrain.config import TerrainSettings
from shared.ground import around

VOXEL = 0.2        # m: CMU terrainAnalysis planarVoxelSize
QUANTILE = 0.25    # CMU terrainAnalysis quantileZ: the ground of a voxel


class GeometricBackend(PointsBackend):
    """Rigid 3-D: obstacles above ``obstacle_height``, ground costed by slope and steps."""

    name = "geometric"
    model_id = "geometric"

    def fill(self, cost, points, projection) -> None:
        rows, cols = cost.shape
        p, res = points, projection.resolution
        k = max(1, int(round(VOXEL / res)))                 # costmap cells per voxel side
        vr, vc = -(-rows // k), -(-cols // k)
        c = np.floor((p[:, 0] - projection.origin_x) / (res * k)).astype(np.int64)
        r = np.floor((p[:, 1] - projection.origin_y) / (res * k)).astype(np.int64)
        ok = (c >= 0) & (c < vc) & (r >= 0) & (r < vr)
        voxel, z = r[ok] * vc + c[ok], p[ok, 2]
        if not voxel.size:
            return
        order = np.lexsort((z, voxel))
        voxel, z = voxel[order], z[order]
        count = np.bincount(voxel, minlength=vr * vc)
        has = count > 0
        first = np.searchsorted(voxel, np.arange(vr * vc))
        ground = np.full(vr * vc, np.nan)
        ground[has] = z[first[has] + (QUANTILE * (count[has] - 1)).astype(np.int64)]
        top = np.full(vr * vc, -np.inf)
        np.maximum.at(top, voxel, z)
        near_lo, near_hi = around(ground.reshape(vr, vc))
        s = self.s
        value = np.clip((near_hi - near_lo - s.ground_height)
                        / (s.obstacle_height - s.ground_height), 0.0, 1.0)
        value[(top - ground).reshape(vr, vc) > s.obstacle_height] = 1.0
        value[~has.reshape(vr, vc)] = np.nan
        cost[:] = np.repeat(np.repeat(value, k, axis=0), k, axis=1)[:rows, :cols]


@register_backend("geometric", colour=(60, 170, 40), rank=1)
def make_geometric(settings: TerrainSettings, model_path: str | None) -> Backend:
    """Rigid 3-D from ``sensors/points``: obstacles, and ground costed by slope and steps
    (paper baseline; needs no model)."""
    return GeometricBackend(settings)
