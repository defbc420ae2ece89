"""Camera geometry: projection, unprojection, ground homographies, distortion, REP-103 frames."""

from __future__ import annotations

import numpy as np
import pytest

from shared import geometry
from shared import messages as m
from shared.camera import PinholeCamera, plane_homography, view_homography
from shared.config import load_config


@pytest.fixture
def cam() -> PinholeCamera:
    return PinholeCamera.from_settings(load_config(env={}).camera)


def test_mount_follows_rep103(cam):
    # the optical axis points forward and, pitched down, slightly toward the ground
    axis = cam.base_from_camera[:3, :3] @ [0, 0, 1]
    assert axis[0] > 0.98 and axis[2] < 0 and abs(axis[1]) < 1e-12
    # a point ahead and to the left lands left of the image centre; higher up lands higher
    ((u_left, _),), _ = cam.project([[5.0, 1.0, 0.0]])
    ((u_right, _),), _ = cam.project([[5.0, -1.0, 0.0]])
    assert u_left < cam.k[0, 2] < u_right
    ((_, v_high),), _ = cam.project([[5.0, 0.0, 1.5]])
    ((_, v_low),), _ = cam.project([[5.0, 0.0, 0.0]])
    assert v_high < v_low


def test_projection_matches_k_r_t(cam):
    pts = np.random.default_rng(0).uniform([1, -3, -0.5], [10, 3, 1.5], (50, 3))
    uv, depth = cam.project(pts)
    homog = np.hstack([pts, np.ones((50, 1))]) @ cam.projection.T
    assert np.allclose(uv, homog[:, :2] / homog[:, 2:3])
    assert np.allclose(cam.unproject(uv, depth), pts)
    rays = cam.rays(uv)
    expected = pts - cam.center
    assert np.allclose(rays, expected / np.linalg.norm(expected, axis=1, keepdims=True))


def test_points_behind_are_nan(cam):
    uv, depth = cam.project([[-2.0, 0.0, 0.0]])
    assert depth[0] < 0 and np.isnan(uv).all()


def test_ground_homography_and_image_to_ground_agree(cam):
    ground = np.random.default_rng(1).uniform([1.5, -2, 0], [8, 2, 0], (40, 3))
    uv, _ = cam.project(ground)
    h = cam.ground_homography()
    mapped = np.hstack([ground[:, :2], np.ones((40, 1))]) @ h.T
    assert np.allclose(mapped[:, :2] / mapped[:, 2:3], uv)
    back, hits = cam.image_to_ground(uv)
    assert hits.all() and np.allclose(back, ground[:, :2])
    # a raised plane (a curb top) works the same way
    h2 = cam.ground_homography(ground_z=0.15)
    uv2, _ = cam.project(ground + [0, 0, 0.15])
    mapped = np.hstack([ground[:, :2], np.ones((40, 1))]) @ h2.T
    assert np.allclose(mapped[:, :2] / mapped[:, 2:3], uv2)


def test_sky_pixels_never_reach_the_ground(cam):
    _, hits = cam.image_to_ground([[640, 0], [640, 1023]])
    assert list(hits) == [False, True]


def test_lower_half_sees_about_eight_metres(cam):
    xy, hits = cam.image_to_ground([[639.5, 512], [639.5, 1023]])
    assert hits.all()
    assert 6.0 < xy[0, 0] < 9.0 and 1.0 < xy[1, 0] < 2.0


def test_plane_homography_on_a_synthetic_plane():
    rng = np.random.default_rng(2)
    n = np.array([0.1, -0.9, 0.3])
    n /= np.linalg.norm(n)
    d = 1.7
    # points on the plane n.X = d, in front of the source camera
    pts = []
    while len(pts) < 30:
        x = rng.uniform([-2, -2, 2], [2, 2, 8])
        x = x + (d - n @ x) * n
        if x[2] > 0.5:
            pts.append(x)
    pts = np.array(pts)
    r = geometry.rpy_to_matrix(0.1, -0.2, 0.3)
    c = np.array([0.3, -0.5, 0.2])          # the new view's centre, source frame
    t = r @ c
    h = plane_homography(r, t, n, d)
    assert np.allclose(pts @ h.T, pts @ r.T - t)
    k = np.array([[700, 0, 320], [0, 710, 240], [0, 0, 1.0]])
    src = pts @ k.T
    src /= src[:, 2:3]
    dst = (pts @ r.T - t) @ k.T
    dst /= dst[:, 2:3]
    mapped = src @ view_homography(k, r, t, n, d).T
    assert np.allclose(mapped / mapped[:, 2:3], dst)


def test_distortion_round_trip_and_undistort_image():
    settings = load_config(env={"RCA_CAMERA_DISTORTION": "[-0.08, 0.02, 0.001, -0.001, 0.0]"},
                           ).camera
    cam = PinholeCamera.from_settings(settings)
    uv = np.random.default_rng(3).uniform([50, 50], [1230, 970], (100, 2))
    assert np.abs(cam.distort_points(uv) - uv).max() > 1.0
    assert np.allclose(cam.undistort_points(cam.distort_points(uv)), uv, atol=1e-3)
    img = np.zeros((1024, 1280, 3), np.uint8)
    assert cam.undistort_image(img).shape == img.shape


def test_camera_info_round_trip(cam):
    info = cam.to_info(m.Header(stamp=7, frame_id="camera_optical"))
    back = PinholeCamera.from_info(info)
    assert np.allclose(back.projection, cam.projection)
    assert (back.width, back.height) == (1280, 1024)


def test_quaternions_and_slerp():
    for rpy in [(0.1, -0.2, 0.3), (0.0, 0.0, 3.1), (1.2, 0.4, -2.0)]:
        q = geometry.rpy_to_quat(*rpy)
        assert np.allclose(geometry.quat_to_matrix(q), geometry.rpy_to_matrix(*rpy))
        assert np.allclose(geometry.matrix_to_rpy(geometry.quat_to_matrix(q)), rpy)
        assert geometry.yaw_of(q) == pytest.approx(rpy[2])
    q0, q1 = geometry.rpy_to_quat(0, 0, 0.0), geometry.rpy_to_quat(0, 0, 1.0)
    assert geometry.yaw_of(geometry.slerp(q0, q1, 0.25)) == pytest.approx(0.25)
    assert np.allclose(geometry.slerp(q0, q1, 1.0), q1)
