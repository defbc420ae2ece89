"""The compiled ground (``services.sim.ground``) against OpenCV's bilinear sampling and the
geometry of a disc over a joint."""

from __future__ import annotations

import math

import cv2
import numpy as np

from services.sim import ground
from services.sim.terrain import TILE, _periodic, random_surface


def test_a_tile_is_sampled_as_opencv_samples_it_and_repeats():
    tile = _periodic(random_surface(np.random.default_rng(3), 64e-6, 2.0))
    rng = np.random.default_rng(4)
    # at quarter pixels: exact in float32 here and a few tiles away
    u, v = rng.integers(0, 4 * TILE, (2, 5 * 4096)) / 4
    theirs = cv2.remap(tile, u.astype(np.float32).reshape(5, -1),
                       v.astype(np.float32).reshape(5, -1), cv2.INTER_LINEAR).ravel()
    tiles = tile[None]
    ours = np.array([ground.sample(tiles, 0, a, b) for a, b in zip(u, v)])
    assert np.abs(ours - theirs).max() <= 1e-6 * np.abs(tile).max()
    again = np.array([ground.sample(tiles, 0, a + 3 * TILE, b - 2 * TILE) for a, b in zip(u, v)])
    assert np.abs(again - ours).max() <= 1e-6 * np.abs(tile).max()


def flat_blocks(joint: float, depth: float) -> ground.GroundTables:
    """A world of one ground: square 0.25 m blocks, level (no lift, no chamfer), no texture."""
    n = 8
    blocks = np.array([[0.25, 0.25, joint, depth, 0.0, 0.0, 0.0, 0.0]])
    return ground.GroundTables(
        region_map=np.zeros((100, 100), np.int16), cells_per_m=50.0,
        kind=np.array([ground.BLOCKS]), tiles=np.zeros((1, n + 1, n + 1), np.float32),
        tile_res=0.01, soft=np.zeros((1, n + 1, n + 1), np.float32), soft_res=0.02,
        sinkage=np.zeros(1), tactile=np.zeros((1, 4)), blocks=blocks,
        elevation=np.zeros((1, 11)))


def test_a_joint_is_its_depth_below_the_blocks():
    g = flat_blocks(joint=0.01, depth=0.008)
    x = np.array([0.255, 0.30, 0.49, 0.505])        # in a joint, on a block, on it, in one
    out = np.empty(4)
    ground.heights(g, x, np.full(4, 0.1), out)
    assert out.tolist() == [-0.008, 0.0, 0.0, -0.008]


def test_a_disc_over_a_joint_rests_on_its_edges():
    """A wheel of radius r centred over a joint of width j drops r - sqrt(r^2 - (j/2)^2),
    less than the joint is deep; one beside the joint rests on the blocks."""
    joint, depth, step = 0.04, 0.02, 0.001
    g = flat_blocks(joint, depth)
    radius = np.array([0.09])
    along = np.arange(-60, 61) * step
    patch = np.zeros((1, 1))                       # one disc: no contact patch to average
    drop = 0.09 - math.sqrt(0.09 ** 2 - (joint / 2) ** 2)
    assert drop < depth
    out = np.empty(1)
    for x, expected in ((0.25 + joint / 2, -drop), (0.40, 0.0)):
        ground.contact_heights(g, x, 0.1, 0.0, np.zeros(1), step, np.zeros(1), np.zeros((1, 1)),
                               along, patch, radius, np.array([0.06]), np.zeros(1), out)
        assert abs(out[0] - expected) < 2e-4
