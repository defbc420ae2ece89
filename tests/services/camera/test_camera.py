"""``rca camera``: a camera without ROS.  Its calibration file, its core, and a video file
driving it into a running terrain service over a real router."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from services.camera.calibration import CalibrationError, calibration_yaml, load_calibration
from services.camera.core import CameraCore
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from shared import messages as m
from shared.bus import Bus
from shared.camera import PinholeCamera
from shared.config import load_config
from tests.conftest import free_port, loopback_config, read_until, wait_until
from tests.stack import ROOT

CFG = load_config(env={})
RCA = [sys.executable, "-m", "services.cli"]
WEBCAM = PinholeCamera([[500.0, 0, 319.5], [0, 502.0, 241.0], [0, 0, 1]],
                       [-0.1, 0.02, 0.0, 0.0, 0.0], 640, 480, np.eye(4))


def test_a_camera_calibration_file_is_read_with_the_configs_mount(tmp_path):
    path = tmp_path / "webcam.yaml"
    path.write_text(calibration_yaml(WEBCAM, "webcam"))
    cam = load_calibration(path, CFG.camera.mount)
    assert (cam.width, cam.height) == (640, 480) and cam.k == pytest.approx(WEBCAM.k)
    assert cam.d == pytest.approx(WEBCAM.d)
    assert cam.base_from_camera == pytest.approx(PinholeCamera.from_settings(CFG.camera)
                                                 .base_from_camera)
    for text, why in (("image_width: 640\nimage_height: 480\n", "no camera_matrix"),
                      ("[1, 2]\n", "not a camera_calibration YAML mapping"),
                      ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, "
                       "data: [1, 2]}\n", "camera_matrix: 2 finite numbers expected 9")):
        path.write_text(text)
        with pytest.raises(CalibrationError, match=why):
            load_calibration(path, CFG.camera.mount)


def test_the_core_sends_frames_with_their_info_once_a_second_and_refuses_another_size():
    core = CameraCore(WEBCAM)
    bgr = np.zeros((480, 640, 3), np.uint8)
    bgr[..., 0] = 200                                      # blue, in OpenCV's order
    kinds = [[type(x).__name__ for x in core.frame(bgr, t * 200_000_000)] for t in range(7)]
    assert kinds[0] == ["CameraInfo", "Image"] and kinds[5] == ["CameraInfo", "Image"]
    assert all(k == ["Image"] for k in kinds[1:5] + kinds[6:])
    img = core.frame(bgr, 2_000_000_000)[-1]
    assert img.encoding == "rgb8" and img.to_rgb()[0, 0].tolist() == [0, 0, 200]
    with pytest.raises(ValueError, match="the camera gives 1280x720 frames, the calibration is "
                                         "640x480"):
        core.frame(np.zeros((720, 1280, 3), np.uint8), 3_000_000_000)


@pytest.mark.integration              # the router, the terrain service and the camera driver
def test_a_video_file_drives_rca_camera_into_a_running_terrain_service(tmp_path):
    sim = SimCore(scenarios.load("scene5_gravel"), CFG, seed=0)
    video = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (1280, 1024))
    for _ in range(3):
        writer.write(cv2.cvtColor(sim.render_now(), cv2.COLOR_RGB2BGR))
        for _ in range(40):
            sim.step()
    writer.release()
    calibration = tmp_path / "camera.yaml"
    calibration.write_text(calibration_yaml(PinholeCamera.from_settings(CFG.camera)))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL,
                              cwd=ROOT)
    terrain = subprocess.Popen(RCA + ["terrain", "--backend", "rca", "--connect", endpoint],
                               stderr=subprocess.DEVNULL, cwd=ROOT)
    camera = None
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            costmaps: list[m.Costmap] = []
            images: list[m.Image] = []
            bus.subscribe("terrain/costmap", costmaps.append)
            bus.subscribe("sensors/camera/image", images.append)
            assert wait_until(lambda: "terrain" in bus.alive(0.5), 60)
            camera = subprocess.Popen(RCA + ["camera", str(video), "--calibration",
                                             str(calibration), "--loop", "--connect", endpoint],
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, cwd=ROOT)
            read_until(camera.stdout, "rca camera:")
            assert wait_until(lambda: len(costmaps) >= 6, 60), (len(images), len(costmaps))
            assert "camera" in bus.alive(0.5)
    finally:
        for p in (camera, terrain, router):
            if p is not None:
                p.terminate()
                p.wait(timeout=20)
    assert {c.header.stamp for c in costmaps} <= {i.header.stamp for i in images}
    seen = costmaps[-1].cost[np.isfinite(costmaps[-1].cost)]     # the ground the camera sees
    assert seen.size > 500 and costmaps[-1].backend == "rca" and np.all(seen >= 0)
