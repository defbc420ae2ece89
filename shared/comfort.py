"""Perceived Motion Intensity (PMI), live in the estimator and offline in the evaluation.

Per axis (Z, roll, pitch, yaw): μ = w_A·A_max + w_J·J_max + w_AJ·A_max·J_max, where
A is the linear acceleration for Z and the angular acceleration for the rotation
axes, J its time derivative, and the maxima are of absolute values.

Jerk from an IMU means differentiating noisy data once (Z) or twice (angular
jerk from the gyro).  Finite differences would turn sensor noise into huge
jerks, so A and J come from a Savitzky-Golay fit: a quadratic fitted by least
squares to the last ``smoothing_s`` of samples (default 0.2 s, 41 samples at
200 Hz) gives the smoothed value, its first and its second derivative at the
window's centre.  The fit is exact for motions up to quadratic in time (a
constant-jerk ramp), it delays the estimate by half the smoothing window, and
it scales white noise by about 2.6 (first derivative) and 50 (second) at the
defaults.  A gap restarts the fit, so no derivative spans missing data.

The window PMI uses the maxima over the last ``window_s`` (default 1 s); the
session PMI uses the maxima over the whole session, the paper's per-run figure.

The default weights are an assumption: de Winkel et al. (2020) give the model's
form but we found no numeric weights to copy.  We weight acceleration fully,
jerk by 0.2 s and the product by 0.05 s per unit, so a 1 m/s² bump with a
10 m/s³ onset scores 1 + 2 + 0.5.  They are configurable per axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

AXES = ("z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class PmiWeights:
    w_a: float = 1.0
    w_j: float = 0.2
    w_aj: float = 0.05


def pmi(a_max: float, j_max: float, w: PmiWeights = PmiWeights()) -> float:
    return w.w_a * a_max + w.w_j * j_max + w.w_aj * a_max * j_max


def savgol_rows(length: int, rate_hz: float) -> np.ndarray:
    """3 x length filter rows: value, first and second derivative at the centre sample."""
    if length < 5 or length % 2 == 0:
        raise ValueError("the smoothing window needs an odd number of samples, at least 5")
    half = length // 2
    t = (np.arange(length) - half) / rate_hz
    fit = np.linalg.pinv(np.vander(t, 3, increasing=True))  # c0 + c1 t + c2 t^2
    return np.vstack([fit[0], fit[1], 2.0 * fit[2]])


@dataclass
class ComfortMeter:
    """Streaming PMI from (stamp, accel z, roll rate, pitch rate, yaw rate) samples."""

    rate_hz: float = 200.0
    window_s: float = 1.0
    smoothing_s: float = 0.2
    weights: dict[str, PmiWeights] = field(default_factory=lambda: {a: PmiWeights() for a in AXES})
    max_gap: float = 2.0

    def __post_init__(self):
        length = int(round(self.smoothing_s * self.rate_hz)) | 1
        self._rows = savgol_rows(length, self.rate_hz)
        self._len = length
        self._buf = np.zeros((2 * length, 4))   # each sample written twice: a contiguous view
        self._stamps = np.zeros(length, np.int64)
        self._count = 0
        self._last = None
        self._period_ns = 1e9 / self.rate_hz
        self._window_ns = int(self.window_s * 1e9)
        # |A| and |J| per axis at each fit centre, a ring that holds more than one window
        cap = int(self.window_s * self.rate_hz * 1.5) + 2
        self._aj = np.zeros((cap, 8))
        self._aj_stamps = np.full(cap, np.iinfo(np.int64).min)
        self._aj_n = 0
        self._session = np.zeros(8)
        self.restarts = 0

    def push(self, stamp: int, accel_z: float, roll_rate: float, pitch_rate: float,
             yaw_rate: float) -> None:
        if self._last is not None:
            step = stamp - self._last
            if step <= 0:
                return
            if step > self.max_gap * self._period_ns:
                self._count = 0
                self.restarts += 1
        self._last = stamp
        i = self._count % self._len
        sample = (accel_z, roll_rate, pitch_rate, yaw_rate)
        self._buf[i] = sample
        self._buf[i + self._len] = sample
        self._stamps[i] = stamp
        self._count += 1
        if self._count < self._len:
            return
        start = self._count % self._len
        fit = self._rows @ self._buf[start:start + self._len]   # 3 x 4: value, d1, d2
        k = self._aj_n % len(self._aj)
        np.abs(fit.ravel()[_AJ], out=self._aj[k])
        self._aj_stamps[k] = self._stamps[(start + self._len // 2) % self._len]
        self._aj_n += 1
        np.maximum(self._session, self._aj[k], out=self._session)

    def window(self) -> dict[str, float]:
        """PMI per axis over the last ``window_s`` (of fit centres)."""
        if self._aj_n == 0:
            return {ax: 0.0 for ax in AXES}
        newest = self._aj_stamps[(self._aj_n - 1) % len(self._aj)]
        recent = self._aj[self._aj_stamps > newest - self._window_ns]
        return self._pmi(recent.max(axis=0))

    def session(self) -> dict[str, float]:
        """PMI per axis from the session's maxima."""
        return self._pmi(self._session)

    def _pmi(self, aj: np.ndarray) -> dict[str, float]:
        a, j = aj[:4].tolist(), aj[4:].tolist()
        return {ax: pmi(a[k], j[k], self.weights[ax]) for k, ax in enumerate(AXES)}


# which entries of the 3 x 4 fit (value, d1, d2 of z, roll, pitch, yaw rates) are A and J:
# Z: A is the acceleration, J its derivative; rotations: A = d(rate)/dt, J = d2(rate)/dt2
_AJ = np.array([0, 5, 6, 7, 4, 9, 10, 11])


def session_pmi(stamps, accel_z, gyro, rate_hz: float = 200.0, **kwargs) -> dict[str, float]:
    """Offline: the session PMI per axis of a series (gyro: n x 3 roll, pitch, yaw rates)."""
    meter = ComfortMeter(rate_hz=rate_hz, **kwargs)
    gyro = np.asarray(gyro, dtype=float)
    for t, az, (wx, wy, wz) in zip(stamps, accel_z, gyro):
        meter.push(int(t), float(az), float(wx), float(wy), float(wz))
    return meter.session()


# --- ISO 2631-1 frequency weighting ----------------------------------------------------------

#: ISO 2631-1:1997 Annex A: (f1, f2, f3, f4, Q4, f5, Q5, f6, Q6) in Hz of each weighting;
#: f3 = None drops the acceleration-velocity transition's numerator, f5 = None the step
ISO_2631_WEIGHTINGS = {
    "Wk": (0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91),   # vertical, seated
    "We": (0.4, 100.0, 1.0, 1.0, 0.63, None, None, None, None),     # rotational, seated
}


def iso2631_gain(freq_hz, weighting: str = "Wk") -> np.ndarray:
    """|H(j 2πf)| of an ISO 2631-1 weighting: band limiting (2nd-order Butterworth high and
    low pass, Q = 1/√2), the acceleration-velocity transition and the upward step, from the
    standard's transfer functions."""
    f1, f2, f3, f4, q4, f5, q5, f6, q6 = ISO_2631_WEIGHTINGS[weighting]
    s = 2j * np.pi * np.asarray(freq_hz, float)
    w1, w2, w4 = 2 * np.pi * f1, 2 * np.pi * f2, 2 * np.pi * f4
    q1 = 1 / np.sqrt(2)
    h = s * s / (s * s + w1 * s / q1 + w1 * w1)                 # high pass
    h = h * w2 * w2 / (s * s + w2 * s / q1 + w2 * w2)           # low pass
    w3 = 2 * np.pi * f3
    h = h * (1 + s / w3) / (1 + s / (q4 * w4) + (s / w4) ** 2)  # a-v transition
    if f5 is not None and f6 is not None and q5 is not None and q6 is not None:
        w5, w6 = 2 * np.pi * f5, 2 * np.pi * f6
        h = h * ((1 + s / (q5 * w5) + (s / w5) ** 2) / (1 + s / (q6 * w6) + (s / w6) ** 2)
                 ) * (w5 / w6) ** 2                             # upward step: (f5/f6)² below
    return np.abs(h)


def weighted(signal, rate_hz: float, weighting: str = "Wk") -> np.ndarray:
    """The signal filtered by an ISO 2631-1 weighting (zero-phase, in the frequency domain;
    the mean is removed first)."""
    x = np.asarray(signal, float)
    x = x - x.mean()
    spec = np.fft.rfft(x)
    freq = np.fft.rfftfreq(len(x), 1.0 / rate_hz)
    return np.fft.irfft(spec * iso2631_gain(freq, weighting), len(x))


def weighted_rms(signal, rate_hz: float, weighting: str = "Wk") -> float:
    """ISO 2631-1 frequency-weighted r.m.s. (m/s² for accelerations, rad/s² for We)."""
    w = weighted(signal, rate_hz, weighting)
    return float(np.sqrt(np.mean(w * w))) if len(w) else float("nan")


def spectrum_weighted_rms(amplitudes, rate_hz: float, weighting: str = "Wk") -> np.ndarray:
    """The ISO 2631-1 weighted r.m.s. of windows from their amplitude spectra
    (``shared.spectra.amplitude_spectrum`` of one axis: ... x bins): Parseval, each interior
    bin a sinusoid of power A²/2, the last (Nyquist) bin A², the mean removed."""
    from shared.spectra import frequencies

    a = np.asarray(amplitudes, float)
    n = 2 * (a.shape[-1] - 1)
    power = (a * iso2631_gain(frequencies(rate_hz, n), weighting)) ** 2
    power[..., 1:-1] /= 2
    power[..., 0] = 0.0
    return np.sqrt(power.sum(axis=-1))


#: the ride unit's full scale: a costmap cost c in ride units means a Wk-weighted r.m.s. of
#: c x this at the training drives' speed; 2 m/s² is where ISO 2631-1 (Annex C) begins
#: "extremely uncomfortable"
RIDE_FULL_SCALE = 2.0
#: ISO 2631-1 (Annex C): below 0.315 m/s² a ride is "not uncomfortable"
COMFORTABLE_RIDE = 0.315


def vdv(signal, rate_hz: float, weighting: str = "Wk") -> float:
    """The vibration dose value, (∫ a_w⁴ dt)^¼ (m/s^1.75)."""
    w = weighted(signal, rate_hz, weighting)
    return float((np.sum(w ** 4) / rate_hz) ** 0.25)


def crest_factor(signal, rate_hz: float, weighting: str = "Wk") -> float:
    """Peak over r.m.s. of the weighted signal (the standard's method is valid below 9)."""
    w = weighted(signal, rate_hz, weighting)
    rms = np.sqrt(np.mean(w * w))
    return float(np.max(np.abs(w)) / rms) if rms > 0 else float("nan")


def aj_series(stamps, accel_z, gyro, rate_hz: float = 200.0,
              smoothing_s: float = 0.2) -> np.ndarray:
    """|A| and |J| per axis at every fit centre of a contiguous series (n x 8: A of Z, roll,
    pitch, yaw, then J), from the same Savitzky-Golay fit as :class:`ComfortMeter`; A of a
    rotation is its angular acceleration (rad/s²)."""
    length = int(round(smoothing_s * rate_hz)) | 1
    rows = savgol_rows(length, rate_hz)
    x = np.column_stack([np.asarray(accel_z, float), np.asarray(gyro, float)])
    if len(x) < length:
        return np.zeros((0, 8))
    windows = np.lib.stride_tricks.sliding_window_view(x, length, axis=0)   # n x 4 x L
    fit = np.einsum("kl,nal->nka", rows, windows)                          # n x 3 x 4
    return np.abs(fit.reshape(len(fit), 12)[:, _AJ])


def robust_pmi(stamps, accel_z, gyro, rate_hz: float = 200.0, q: float = 95.0,
               weights: dict[str, PmiWeights] | None = None) -> dict[str, float]:
    """PMI per axis from the ``q``-th percentile of |A| and |J| instead of their maxima: a
    few seconds on one bad stone no longer decide a run's figure."""
    aj = aj_series(stamps, accel_z, gyro, rate_hz)
    if not len(aj):
        return {ax: float("nan") for ax in AXES}
    p = np.percentile(aj, q, axis=0)
    w = weights or {a: PmiWeights() for a in AXES}
    return {ax: pmi(float(p[k]), float(p[k + 4]), w[ax]) for k, ax in enumerate(AXES)}


def ride_measures(stamps, accel_z, gyro, rate_hz: float = 200.0) -> dict[str, float]:
    """The ISO 2631-1 measures of a ride: Wk r.m.s., VDV and crest factor of the vertical
    acceleration, We r.m.s. of the roll, pitch and yaw accelerations, and the robust PMI."""
    az = np.asarray(accel_z, float)
    if len(az) < 64:
        return {}
    out = {"wk_rms_z": weighted_rms(az, rate_hz, "Wk"), "vdv_z": vdv(az, rate_hz, "Wk"),
           "crest_z": crest_factor(az, rate_hz, "Wk")}
    # angular accelerations: the same fit's first derivative of the rates, signed
    derivative = savgol_rows(int(round(0.2 * rate_hz)) | 1, rate_hz)[1][::-1]
    g = np.asarray(gyro, float)
    for k, ax in enumerate(("roll", "pitch", "yaw")):
        acc = np.convolve(g[:, k], derivative, mode="valid")
        out[f"we_rms_{ax}"] = weighted_rms(acc, rate_hz, "We")
    out.update({f"pmi95_{a}": v for a, v in robust_pmi(stamps, az, gyro, rate_hz).items()})
    return out
