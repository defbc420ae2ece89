"""Vibration spectra: the learning signal of RCA, the same code online and offline.

The estimator feeds its state samples to :class:`SpectrumWindower` as they come;
training feeds the recorded ``state`` messages to the same class.  Windows are
n = 256 samples with stride 128 (paper) on roll rate, pitch rate and Z
acceleration.  Each axis's spectrum is the single-sided FFT amplitude
(``2|X_k|/n``, so a sinusoid of amplitude a on a bin shows a) of the window
minus its mean; the three are concatenated: 3 x 129 = 387 values.

A window never spans a gap: a step between stamps outside
``[1 - tolerance, 1 + tolerance]`` sample periods restarts it (counted as a gap
when longer than ``max_gap`` periods, else as a rate mismatch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

AXES = ("roll_rate", "pitch_rate", "accel_z")
WINDOW = 256
STRIDE = 128


def bins(window: int = WINDOW) -> int:
    return window // 2 + 1


def frequencies(rate_hz: float, window: int = WINDOW) -> np.ndarray:
    return np.fft.rfftfreq(window, d=1.0 / rate_hz)


def amplitude_spectrum(samples: np.ndarray) -> np.ndarray:
    """(n, axes) samples -> the axes' amplitude spectra concatenated, float32."""
    x = np.asarray(samples, dtype=np.float64)
    n = x.shape[0]
    amp = np.abs(np.fft.rfft(x - x.mean(axis=0), axis=0)) * (2.0 / n)
    amp[0] /= 2.0
    if n % 2 == 0:
        amp[-1] /= 2.0
    return amp.T.reshape(-1).astype(np.float32)


@dataclass
class Window:
    start_stamp: int
    end_stamp: int
    amplitudes: np.ndarray
    mean_position: np.ndarray  # x, y, z in odom
    mean_heading: float        # rad, circular mean
    path_length: float         # m travelled during the window


@dataclass
class WindowStats:
    samples: int = 0
    windows: int = 0
    gaps: int = 0
    rate_mismatches: int = 0
    out_of_order: int = 0


@dataclass
class SpectrumWindower:
    """Streaming windows over (stamp, roll rate, pitch rate, accel z, pose) samples."""

    rate_hz: float = 200.0
    window: int = WINDOW
    stride: int = STRIDE
    tolerance: float = 0.25
    max_gap: float = 2.0
    stats: WindowStats = field(default_factory=WindowStats)

    def __post_init__(self):
        if not 0 < self.stride <= self.window:
            raise ValueError("stride must be in (0, window]")
        self._period_ns = 1e9 / self.rate_hz
        cap = 2 * self.window
        self._stamps = np.zeros(cap, np.int64)
        self._rows = np.zeros((cap, 7))  # roll rate, pitch rate, accel z | x, y, z, yaw
        self._n = 0
        self._since_emit = 0

    def reset(self) -> None:
        self._n = 0
        self._since_emit = 0

    def push(self, stamp: int, roll_rate: float, pitch_rate: float, accel_z: float,
             x: float, y: float, z: float, yaw: float) -> Window | None:
        """Add one sample; returns a window when one completes."""
        if self._n:
            step = stamp - self._stamps[self._n - 1]
            if step <= 0:
                self.stats.out_of_order += 1
                return None
            ratio = step / self._period_ns
            if ratio > self.max_gap:
                self.stats.gaps += 1
                self.reset()
            elif abs(ratio - 1.0) > self.tolerance:
                self.stats.rate_mismatches += 1
                self.reset()
        if self._n == len(self._stamps):  # keep what the next window needs, contiguous
            keep = self.window - 1
            for arr in (self._stamps, self._rows):
                arr[:keep] = arr[self._n - keep:self._n]
            self._n = keep
        i = self._n
        self._stamps[i] = stamp
        self._rows[i] = (roll_rate, pitch_rate, accel_z, x, y, z, yaw)
        self._n += 1
        self._since_emit += 1
        self.stats.samples += 1
        if self._n >= self.window and self._since_emit >= self.stride:
            self._since_emit = 0
            return self._emit()
        return None

    def _emit(self) -> Window:
        lo, hi = self._n - self.window, self._n
        poses = self._rows[lo:hi, 3:]
        steps = np.diff(poses[:, :2], axis=0)
        self.stats.windows += 1
        return Window(
            start_stamp=int(self._stamps[lo]), end_stamp=int(self._stamps[hi - 1]),
            amplitudes=amplitude_spectrum(self._rows[lo:hi, :3]),
            mean_position=poses[:, :3].mean(axis=0),
            mean_heading=float(np.arctan2(np.sin(poses[:, 3]).mean(), np.cos(poses[:, 3]).mean())),
            path_length=float(np.hypot(steps[:, 0], steps[:, 1]).sum()))


def windows_from_states(states, rate_hz: float = 200.0, window: int = WINDOW,
                        stride: int = STRIDE) -> list[Window]:
    """Offline: the windows of a sequence of ``VehicleState`` messages (e.g. a recording)."""
    from shared.geometry import yaw_of

    w = SpectrumWindower(rate_hz=rate_hz, window=window, stride=stride)
    out = []
    for s in states:
        got = w.push(s.header.stamp, s.angular_velocity.x, s.angular_velocity.y,
                     s.linear_acceleration.z, s.position.x, s.position.y, s.position.z,
                     yaw_of(s.orientation.as_array()))
        if got is not None:
            out.append(got)
    return out
