"""``rca calibrate camera|mount`` on checkerboards rendered through our own camera model
(``shared.camera``, distortion included) at known intrinsics and a known mount: what they
recover is what made the images."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import pytest

from services.camera.calibration import load_calibration
from services.cli import main
from shared import geometry
from shared.camera import PinholeCamera
from shared.config import load_config
from tests.stack import ROOT

pytestmark = pytest.mark.slow           # images rendered at 3 x 3 samples a pixel

SUPERSAMPLE = 3
#: a 640 x 512 camera with a lens that bends (barrel distortion and some tangential)
K = np.array([[512.0, 0.0, 322.5], [0.0, 508.0, 254.0], [0.0, 0.0, 1.0]])
D = np.array([-0.21, 0.06, 0.0012, -0.0008, -0.008])
SIZE = (640, 512)


@functools.cache
def _rays() -> np.ndarray:
    """Each sub-pixel of the raw (distorted) image of the camera K, D: its ray in the optical
    frame, z = 1."""
    k, d, (w, h) = K, D, SIZE
    n = SUPERSAMPLE
    u, v = np.meshgrid((np.arange(w * n) + 0.5) / n - 0.5, (np.arange(h * n) + 0.5) / n - 0.5)
    xd, yd = (u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1]
    k1, k2, p1, p2, k3 = d
    x, y = xd.copy(), yd.copy()
    for _ in range(30):           # plumb_bob inverted by fixed-point iteration (OpenCV's way)
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
        y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
    back = cv2.projectPoints(np.dstack([x, y, np.ones_like(x)]).reshape(-1, 1, 3), np.zeros(3),
                             np.zeros(3), k, d)[0].reshape(h * n, w * n, 2)
    assert np.abs(back - np.dstack([u, v])).max() < 1e-3      # the rays land where they began
    return np.dstack([x, y, np.ones_like(x)])


def _render(rays: np.ndarray, r: np.ndarray, t: np.ndarray, board: tuple[int, int],
            square: float) -> np.ndarray:
    """The gray image of a checkerboard (inner corners ``board``, a white margin of one square)
    at pose ``r``, ``t`` (board to optical frame) on a mid-gray background."""
    normal = r[:, 2]
    s = (normal @ t) / (rays @ normal)
    points = rays * s[..., None] - t                     # optical frame, from the board's origin
    bx, by = (points @ r[:, 0]), (points @ r[:, 1])
    cols, rows = board
    sq = np.floor(bx / square) + np.floor(by / square)
    on_board = (bx >= -square) & (bx < cols * square) & (by >= -square) & (by < rows * square)
    margin = (bx >= -2 * square) & (bx < (cols + 1) * square) & (by >= -2 * square) \
        & (by < (rows + 1) * square)
    img = np.full(bx.shape, 128.0)
    img[margin] = 235.0
    img[on_board] = np.where(sq[on_board] % 2 == 0, 20.0, 235.0)
    img[s <= 0] = 128.0
    h, w = img.shape
    n = SUPERSAMPLE
    return img.reshape(h // n, n, w // n, n).mean(axis=(1, 3)).round().astype(np.uint8)


def _views() -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses of a 9x6 board of 4 cm squares, 0.45-0.8 m away, turned up to 35 degrees, over
    the whole image."""
    out = []
    rng = np.random.default_rng(1)
    centre = np.array([4 * 0.04, 2.5 * 0.04, 0.0])
    for _ in range(16):
        rx, ry, rz = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)
        r, _ = cv2.Rodrigues(np.array([rx, ry, rz]))
        z = rng.uniform(0.45, 0.8)
        at = np.array([rng.uniform(-0.3, 0.3) * z, rng.uniform(-0.22, 0.22) * z, z])
        out.append((r, at - r @ centre))
    return out


def test_calibrate_camera_recovers_the_intrinsics_that_rendered_the_views(tmp_path, capsys):
    rays = _rays()
    paths = []
    for i, (r, t) in enumerate(_views()):
        path = tmp_path / f"view{i:02d}.png"
        cv2.imwrite(str(path), _render(rays, r, t, (9, 6), 0.04))
        paths.append(str(path))
    out = tmp_path / "camera.yaml"
    assert main(["calibrate", "camera", *paths, "--board", "9x6", "--square", "0.04",
                 "-o", str(out)]) == 0
    print(capsys.readouterr().out)
    cam = load_calibration(out, load_config(env={}).camera.mount)
    assert (cam.width, cam.height) == SIZE
    for i, j in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert cam.k[i, j] == pytest.approx(K[i, j], rel=0.01), (i, j, cam.k)
    # the lens bends points as the true one does, over the image the views covered
    ideal = np.stack(np.meshgrid(np.linspace(64, 576, 9), np.linspace(52, 460, 7)), -1)
    true = PinholeCamera(K, D, *SIZE, np.eye(4))
    bent = true.distort_points(ideal.reshape(-1, 2))
    assert np.abs(cam.distort_points(ideal.reshape(-1, 2)) - bent).max() < 0.5
    # a file that exists is not overwritten
    assert main(["calibrate", "camera", *paths, "--board", "9x6", "--square", "0.04",
                 "-o", str(out)]) == 2


def test_calibrate_camera_refuses_views_without_the_board(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full(SIZE[::-1], 128, np.uint8))
    assert main(["calibrate", "camera", str(blank), "--board", "9x6", "--square", "0.04",
                 "-o", str(tmp_path / "c.yaml")]) == 2
    assert "found in 0 of 1 images" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


@pytest.mark.parametrize("height, pitch, roll, ahead", [(1.0, 0.14, 0.0, 2.2),
                                                       (0.82, 0.31, -0.03, 1.45)])
def test_calibrate_mount_recovers_the_height_and_pitch_and_writes_them(tmp_path, capsys, height,
                                                                       pitch, roll, ahead):
    """A 7x5 board of 10 cm squares flat on the floor ``ahead`` m in front, seen by the camera
    at the mount; ``--write`` puts the mount into a copy of the shipped config, comments
    kept."""
    config = tmp_path / "wheelchair.toml"
    config.write_text((ROOT / "config" / "wheelchair.toml").read_text())
    mount = load_config(config).camera.mount
    truth = PinholeCamera(K, D, *SIZE, geometry.transform(
        geometry.rpy_to_matrix(roll, pitch, mount.yaw) @ geometry.BODY_FROM_OPTICAL,
        [mount.x, mount.y, height]))
    # the board's frame on the floor: origin at (ahead, 0.35), x along base -y, y along base x
    board_in_base = geometry.transform(np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0],
                                                 [0.0, 0.0, 1.0]]), [ahead, 0.35, 0.0])
    optical_from_board = np.linalg.inv(truth.base_from_camera) @ board_in_base
    image = _render(_rays(), optical_from_board[:3, :3], optical_from_board[:3, 3],
                    (7, 5), 0.1)
    cv2.imwrite(str(tmp_path / "floor.png"), image)
    calibration = tmp_path / "camera.yaml"
    from services.camera.calibration import calibration_yaml
    calibration.write_text(calibration_yaml(truth))
    assert main(["calibrate", "mount", str(tmp_path / "floor.png"), "--calibration",
                 str(calibration), "--board", "7x5", "--square", "0.1", "--config", str(config),
                 "--write"]) == 0
    print(capsys.readouterr().out)
    got = load_config(config).camera.mount
    assert got.z == pytest.approx(height, abs=0.01)
    assert math.degrees(got.pitch) == pytest.approx(math.degrees(pitch), abs=0.5)
    assert math.degrees(got.roll) == pytest.approx(math.degrees(roll), abs=0.5)
    assert (got.x, got.y, got.yaw) == (mount.x, mount.y, mount.yaw)
    assert "# metres above the ground" in config.read_text()        # its comments kept
