"""The dataset's pairing of patches with the vibration they cause, as the drive goes.

``training/dataset.py`` pairs each frame (one every ``frame_step_s``) with the spectrum
windows whose start falls within ``horizon_s`` after it, through the same footprint rules
(:func:`training.dataset.footprints`: ahead, in range, heading, in the image, not hidden,
the closest ``closest``).  Here the windows come one at a time, in start order, as the
estimator publishes them: a frame waits until a window starts ``horizon_s`` after it (every
window it could pair with is then known), and its pairs come out then, exactly those the
dataset build would make.  Pure: no bus, no threads; learning on the vehicle feeds it
frames and windows and takes the pairs.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from learning.patches import DatasetSettings, Drops, crop, footprints
from shared.camera import PinholeCamera


@dataclass
class Pair:
    frame_stamp: int
    window_start: int
    patch: np.ndarray            # store_size x store_size x 3, uint8, the camera view
    amplitudes: np.ndarray       # the window's spectrum
    distance_m: float
    uv: np.ndarray


@dataclass
class _Frame:
    stamp: int
    rotation: np.ndarray         # base_link -> odom at the frame
    position: np.ndarray
    pixels: np.ndarray           # undistorted rgb


@dataclass
class StreamingPairs:
    camera: PinholeCamera
    settings: DatasetSettings = field(default_factory=DatasetSettings)
    drops: Drops = field(default_factory=Drops)

    def __post_init__(self):
        self._frames: deque[_Frame] = deque()
        self._windows: list[tuple[int, np.ndarray, float, np.ndarray]] = []
        self._next_frame: int | None = None

    def wants(self, stamp: int) -> bool:
        """Whether a frame of this stamp would be kept (so one not kept is never decoded)."""
        return self._next_frame is None or stamp >= self._next_frame

    @property
    def waiting(self) -> int:
        """Frames kept whose horizon is still open."""
        return len(self._frames)

    def on_frame(self, stamp: int, rotation: np.ndarray, position: np.ndarray,
                 pixels: np.ndarray) -> None:
        """A camera frame (undistorted rgb) and the vehicle's pose at its stamp; one every
        ``frame_step_s`` is kept, as the dataset build keeps them."""
        if not self.wants(stamp):
            return
        self._next_frame = stamp + int(self.settings.frame_step_s * 1e9)
        self._frames.append(_Frame(stamp, rotation, position, pixels))

    def on_window(self, start: int, centre: np.ndarray, heading: float, amplitudes: np.ndarray,
                  speed: float) -> list[Pair]:
        """A spectrum window (its start stamp, mean position in odom, mean heading, mean speed
        ``learning.patches.window_speed``); the pairs of every frame whose horizon it closes.
        A window the settings' speed rule drops pairs with nothing (and is counted)."""
        horizon = int(self.settings.horizon_s * 1e9)
        out = []
        while self._frames and start >= self._frames[0].stamp + horizon:
            out += self._pairs(self._frames.popleft())
        why = self.settings.speed_drop(speed)
        if why is not None:
            self.drops.add(why)
            return out
        self._windows.append((start, np.asarray(centre, float), float(heading),
                              np.asarray(amplitudes, np.float32)))
        oldest = self._frames[0].stamp if self._frames else start
        self._windows = [w for w in self._windows if w[0] > oldest]
        return out

    def flush(self) -> list[Pair]:
        """The end of the drive: the frames still waiting, with the windows there are."""
        out = []
        while self._frames:
            out += self._pairs(self._frames.popleft())
        return out

    def _pairs(self, frame: _Frame) -> list[Pair]:
        horizon = int(self.settings.horizon_s * 1e9)
        future = [w for w in self._windows if frame.stamp < w[0] < frame.stamp + horizon]
        if not future:
            return []
        yaw = math.atan2(frame.rotation[1, 0], frame.rotation[0, 0])
        kept = footprints(self.camera, frame.rotation, frame.position, yaw,
                          np.array([w[1] for w in future]), np.array([w[2] for w in future]),
                          self.settings, self.drops)
        return [Pair(frame.stamp, future[fp.window][0], crop(frame.pixels, fp.uv, self.settings),
                     future[fp.window][3], fp.distance, fp.uv) for fp in kept]
