"""The camera driver's node: OpenCV captures on a thread of its own (a V4L2 device, or a
video file read at the configured rate), each frame stamped with the system clock when it
is taken (as ROS 2 camera drivers stamp) and handed to the core; its messages go out on the
camera keys.  A device keeps capturing at its own rate and the newest frame is sent when
one is due; a file ends the service when it ends (``loop``: it starts again)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from services.camera.core import CameraCore
from shared.wiring import CoreNode

log = logging.getLogger("rca.camera")


def open_capture(source: str):
    """``cv2.VideoCapture`` of ``/dev/videoN``, a device index or a video file; an error
    that names it when it cannot be opened."""
    import cv2

    device = int(source) if source.isdigit() else source
    capture = cv2.VideoCapture(device, cv2.CAP_V4L2) if str(source).startswith("/dev/video") \
        else cv2.VideoCapture(device)
    if not capture.isOpened():
        raise ValueError(f"cannot open the camera {source!r} (a V4L2 device such as /dev/video0, "
                         f"its index, or a video file)")
    return capture


class CameraNode:
    def __init__(self, bus, core: CameraCore, source: str, rate_hz: float, loop: bool = False,
                 clock: Callable[[], int] = time.time_ns):
        self.core, self.source, self.period, self.loop, self.clock = \
            core, source, 1.0 / rate_hz, loop, clock
        self.capture = open_capture(source)
        self.is_file = not (source.isdigit() or source.startswith("/dev/"))
        self.node = CoreNode(bus, core)
        self.done = False               # the source ended: the service ends (run_service)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rca-camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_due = time.monotonic()
        while not self._stop.is_set():
            if self.is_file:
                self._stop.wait(max(0.0, next_due - time.monotonic()))
            ok, frame = self.capture.read()
            if not ok:
                if self.is_file and self.loop:
                    self.capture.release()
                    self.capture = open_capture(self.source)
                    continue
                log.warning("camera: %s gave no frame: %s", self.source,
                            "the file ended" if self.is_file else "the device stopped")
                self.done = True
                return
            now = time.monotonic()
            if now < next_due:           # a device faster than the rate: this one is skipped
                continue
            next_due = max(next_due + self.period, now)
            self.node.call("camera frame", lambda f: self.core.frame(f, self.clock()), frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.capture.release()
        self.node.close()
