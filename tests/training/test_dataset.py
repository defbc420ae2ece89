"""Footprints into the image (p_c = K[R|t] p_w) and the bird's-eye homography."""

import math

import cv2
import numpy as np
import pytest

from learning.patches import (
    DatasetSettings,
    Drops,
    Footprint,
    bev_homography,
    bev_patch,
    footprints,
)
from shared import geometry
from shared.camera import PinholeCamera
from shared.config import load_config


@pytest.fixture
def camera():
    return PinholeCamera.from_settings(load_config(env={}).camera)


def test_footprints_are_the_camera_projection_of_the_future_poses(camera):
    s = DatasetSettings(closest=3)
    yaw = 0.5
    r_ob = geometry.rpy_to_matrix(0.0, 0.0, yaw)
    p_ob = np.array([5.0, 2.0, 0.0])
    local = np.array([[d, 0.1 * d, 0.0] for d in (1.5, 2.5, 3.5, 4.5, 5.5)]
                     + [[3.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    headings = np.array([yaw] * 5 + [yaw + math.radians(60), yaw])
    world = local @ r_ob.T + p_ob
    drops = Drops()
    kept = footprints(camera, r_ob, p_ob, yaw, world, headings, s, drops)
    # p_c = K [R|t] p, by hand
    for fp in kept:
        cam = camera.r_cb @ local[fp.window] + camera.t_cb
        uvw = camera.k @ cam
        np.testing.assert_allclose(fp.uv, uvw[:2] / uvw[2], atol=1e-6)
    assert [fp.window for fp in kept] == [1, 2, 3]      # 1.5 m: the box leaves the image
    assert drops.outside_image == 1
    assert drops.behind_or_heading == 2                 # the turned one and the one behind
    assert drops.beyond_closest == 1


def test_footprints_hidden_behind_a_rise_are_dropped(camera):
    s = DatasetSettings(closest=5)
    local = np.array([[2.5, 0.0, 0.8], [4.0, 0.0, 0.0]])   # a 0.8 m bump in front of 4 m
    drops = Drops()
    kept = footprints(camera, np.eye(3), np.zeros(3), 0.0, local, np.zeros(2), s, drops)
    assert [fp.window for fp in kept] == [0] and drops.hidden == 1


def _ground_image(camera, square_xy, side=0.2, res=0.005):
    """The camera's view of a dark plane with one bright square, rendered through the ground
    homography (what the simulator does)."""
    extent = 10.0
    n = int(extent / res)
    ground = np.zeros((n, n, 3), np.uint8)
    x0, y0 = square_xy
    # ground image: column = x / res, row = (y + extent / 2) / res
    c0, r0 = int((x0 - side / 2) / res), int((y0 - side / 2 + extent / 2) / res)
    ground[r0:r0 + int(side / res), c0:c0 + int(side / res)] = 255
    ground_from_px = np.array([[res, 0, 0], [0, res, -extent / 2], [0, 0, 1.0]])
    h = camera.ground_homography() @ ground_from_px
    return cv2.warpPerspective(ground, h, (camera.width, camera.height), flags=cv2.INTER_LINEAR)


def test_birds_eye_homography_maps_the_ground_plane_to_a_top_down_view(camera):
    s = DatasetSettings(patch_size=256, bev_height_m=1.0, bev_ground_m=1.0)
    centre = np.array([3.0, 0.2, 0.0])
    h = bev_homography(camera, centre, s)
    f = s.patch_size * s.bev_height_m / s.bev_ground_m
    c0 = (s.patch_size - 1) / 2
    for dx, dy in [(0, 0), (0.3, 0), (0, 0.3), (-0.2, -0.25)]:
        uv, _ = camera.project(centre + [dx, dy, 0])
        p = h @ np.array([*uv[0], 1.0])
        # forward is up in the bird's-eye image, left is left
        np.testing.assert_allclose(p[:2] / p[2], [c0 - f * dy, c0 - f * dx], atol=1e-6)
    # and on pixels: a 0.2 m square 0.25 m ahead of the footprint lands where it should
    image = _ground_image(camera, (3.25, 0.2))
    patch = bev_patch(image, camera, Footprint(0, 3.0, camera.project(centre)[0][0], centre),
                      DatasetSettings(patch_size=256, store_size=256))
    bright = np.argwhere(patch[..., 0] > 128)
    assert len(bright)
    np.testing.assert_allclose(bright.mean(0), [c0 - f * 0.25, c0], atol=3)  # row, column
    side = bright.max(0) - bright.min(0) + 1
    np.testing.assert_allclose(side, [0.2 * f, 0.2 * f], atol=4)            # 1:1, no skew
