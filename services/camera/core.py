"""The camera driver's core: a captured frame in, the stack's camera keys out.

Pure: a BGR frame (as OpenCV captures it) and its stamp become ``sensors/camera/image``
(rgb8, or JPEG at ``jpeg_quality``) and, with the first frame and once a second of stamps
after, ``sensors/camera/info`` (the calibration and the config's mount).  A frame of
another size than the calibration's is refused, naming both.
"""

from __future__ import annotations

import numpy as np

from shared import messages as m
from shared.camera import PinholeCamera

INFO_EVERY_NS = 1_000_000_000


class CameraCore:
    INPUTS: dict = {}
    OUTPUTS = ("sensors/camera/image", "sensors/camera/info")

    def __init__(self, camera: PinholeCamera, jpeg_quality: int | None = None):
        self.camera, self.jpeg_quality = camera, jpeg_quality
        self._info_at: int | None = None
        self.counters = {"frames": 0}

    def frame(self, bgr: np.ndarray, stamp: int) -> list[m.Message]:
        h, w = bgr.shape[:2]
        if (w, h) != (self.camera.width, self.camera.height):
            raise ValueError(f"the camera gives {w}x{h} frames, the calibration is "
                             f"{self.camera.width}x{self.camera.height}")
        header = m.Header(stamp=stamp, frame_id="camera_optical")
        out: list[m.Message] = []
        if self._info_at is None or stamp - self._info_at >= INFO_EVERY_NS or stamp < self._info_at:
            self._info_at = stamp
            out.append(self.camera.to_info(header))
        pixels = bgr if bgr.ndim == 2 else bgr[..., ::-1]
        out.append(m.Image.from_array(header, pixels, "mono8" if bgr.ndim == 2 else "rgb8",
                                      jpeg_quality=self.jpeg_quality))
        self.counters["frames"] += 1
        return out
