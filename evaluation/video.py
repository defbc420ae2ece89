"""One MP4 per evaluation run, for the paper's human study: what a person watching the chair
would see, and nothing that says which approach drove.

Each camera frame (5 Hz) becomes a video frame: the front camera with the per-patch costs
the terrain service gave (red is costly), a top-down inset of the scene with the trajectory
so far, and the live PMI trace of the ride (the estimator's ``comfort`` window PMI, Z, roll
and pitch).  Fed by the lock-step loop's sink, written as it goes (nothing is held in
memory), read back by OpenCV.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from shared import messages as m

CAMERA = (640, 512)          # px of the camera view in the video
SIDE = 320                   # px width of the inset and the trace
TRACE_S = 20.0               # seconds of PMI shown
FPS = 5.0


class RunVideo:
    def __init__(self, path: Path, core):
        """``core``: the run's SimCore (its world and scenario give the top-down map)."""
        from services.sim.snapshot import top_down

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = (CAMERA[0] + SIDE, CAMERA[1])
        self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), FPS,
                                      self.size)
        if not self.writer.isOpened():
            raise RuntimeError(f"{self.path}: OpenCV cannot write MP4 here")
        world = core.world
        full = top_down(core, {})
        self._map_scale = SIDE / world.size_x
        h = int(round(world.size_y * self._map_scale))
        self._map = cv2.resize(full, (SIDE, max(1, min(h, CAMERA[1] // 2))),
                               interpolation=cv2.INTER_AREA)
        self._map_h = self._map.shape[0]
        self._size_y = world.size_y
        self._trail: list[tuple[int, int]] = []
        self._trace: list[tuple[float, float, float, float]] = []   # t, z, roll, pitch
        self._image: m.Image | None = None
        self.frames = 0

    def on(self, key: str, msg) -> None:
        """The sink of the run: every message, in order."""
        if key == "sensors/camera/image":
            self._image = msg
        elif key == "terrain/image_cost" and self._image is not None:
            self._frame(self._image, msg)
            self._image = None
        elif key == "sim/ground_truth":
            p = msg.pose.position
            pt = (int(round(p.x * self._map_scale)),
                  int(round(self._map_h * (1 - p.y / self._size_y))))
            if not self._trail or pt != self._trail[-1]:
                self._trail.append(pt)
        elif key == "comfort":
            w = msg.window
            self._trace.append((msg.header.stamp * 1e-9, w.z, w.roll, w.pitch))

    def _frame(self, image: m.Image, cost: m.ImageCost) -> None:
        rgb = image.to_rgb()
        overlay = rgb.copy()
        for (x0, y0, x1, y1), c in zip(cost.boxes, cost.cost):
            if np.isfinite(c):
                colour = (int(255 * c), int(255 * (1 - c)), 0)          # RGB: green to red
                cv2.rectangle(overlay, (int(x0), int(y0)), (int(x1), int(y1)), colour, -1)
        view = cv2.addWeighted(rgb, 0.65, overlay, 0.35, 0)
        view = cv2.resize(cv2.cvtColor(view, cv2.COLOR_RGB2BGR), CAMERA,
                          interpolation=cv2.INTER_AREA)
        canvas = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        canvas[:, :CAMERA[0]] = view
        inset = self._map.copy()
        if len(self._trail) > 1:
            cv2.polylines(inset, [np.array(self._trail, np.int32)], False, (0, 0, 255), 2,
                          cv2.LINE_AA)
        canvas[:self._map_h, CAMERA[0]:] = inset
        self._draw_trace(canvas[self._map_h:, CAMERA[0]:], image.header.stamp * 1e-9)
        cv2.putText(canvas, f"t {image.header.stamp * 1e-9:5.1f} s", (10, 24),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        self.writer.write(canvas)
        self.frames += 1

    def _draw_trace(self, panel: np.ndarray, now: float) -> None:
        h, w = panel.shape[:2]
        cv2.putText(panel, "PMI (1 s window): z roll pitch", (6, 16), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (220, 220, 220), 1, cv2.LINE_AA)
        recent = [r for r in self._trace if r[0] > now - TRACE_S]
        if len(recent) < 2:
            return
        a = np.array(recent)
        top = max(1.0, float(a[:, 1:].max()))
        for k, colour in ((1, (255, 255, 255)), (2, (0, 200, 255)), (3, (255, 120, 0))):
            xs = (w - 1) * (1 - (now - a[:, 0]) / TRACE_S)
            ys = (h - 6) - (h - 30) * a[:, k] / top
            cv2.polylines(panel, [np.column_stack([xs, ys]).astype(np.int32)], False, colour, 1,
                          cv2.LINE_AA)

    def close(self) -> None:
        self.writer.release()


def read_back(path: Path) -> tuple[int, int, int]:
    """(frames, width, height) of a written MP4, as OpenCV reads it."""
    cap = cv2.VideoCapture(str(path))
    try:
        frames = 0
        while True:
            ok, _ = cap.read()
            if not ok:
                break
            frames += 1
        return frames, int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(
            cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        cap.release()
