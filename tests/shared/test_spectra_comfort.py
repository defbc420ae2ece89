"""Spectra and PMI on signals with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from shared.comfort import PmiWeights, pmi, session_pmi
from shared.spectra import WINDOW, SpectrumWindower, amplitude_spectrum, bins, frequencies

RATE = 200.0
PERIOD_NS = 5_000_000


def stream(windower, values, start=0):
    out = []
    for i, (r, p, z) in enumerate(values):
        w = windower.push(start + i * PERIOD_NS, r, p, z, 0.01 * i, 0.0, 0.0, 0.3)
        if w is not None:
            out.append(w)
    return out


def test_sinusoid_peaks_at_its_bin_with_its_amplitude():
    f_bin = 20  # 20 * 200/256 = 15.625 Hz
    t = np.arange(WINDOW) / RATE
    freq = frequencies(RATE)[f_bin]
    x = np.column_stack([0.3 * np.sin(2 * np.pi * freq * t), np.zeros(WINDOW),
                         1.5 * np.cos(2 * np.pi * frequencies(RATE)[7] * t) + 9.0])
    amp = amplitude_spectrum(x).reshape(3, bins())
    assert amp.shape == (3, 129) and amp.dtype == np.float32
    assert np.argmax(amp[0]) == f_bin and amp[0, f_bin] == pytest.approx(0.3, rel=1e-5)
    assert np.argmax(amp[2]) == 7 and amp[2, 7] == pytest.approx(1.5, rel=1e-5)
    assert amp[2, 0] == pytest.approx(0.0, abs=1e-6)   # the mean (gravity, offsets) is removed
    assert amp[1].max() == pytest.approx(0.0, abs=1e-9)


def test_windows_have_the_paper_size_and_stride():
    rng = np.random.default_rng(0)
    w = SpectrumWindower(rate_hz=RATE)
    got = stream(w, rng.normal(size=(1024, 3)))
    assert len(got) == 7                       # at 256, 384, ..., 1024
    assert all(g.amplitudes.shape == (387,) for g in got)
    assert got[1].start_stamp - got[0].start_stamp == 128 * PERIOD_NS
    assert got[0].end_stamp - got[0].start_stamp == 255 * PERIOD_NS
    assert got[0].path_length == pytest.approx(2.55)
    assert got[0].mean_heading == pytest.approx(0.3)
    # the same samples in one batch give the same spectrum
    assert np.array_equal(got[3].amplitudes, amplitude_spectrum(
        np.random.default_rng(0).normal(size=(1024, 3))[384:640]))


def test_a_window_never_spans_a_gap_or_a_rate_change():
    w = SpectrumWindower(rate_hz=RATE)
    x = np.zeros((300, 3))
    first = stream(w, x)
    assert len(first) == 1
    # a 3-period gap restarts: 255 more samples are not enough for a window
    later = stream(w, x[:255], start=(299 + 3) * PERIOD_NS)
    assert later == [] and w.stats.gaps == 1
    # a different rate (100 Hz) never makes a window, and says so
    w2 = SpectrumWindower(rate_hz=RATE)
    for i in range(600):
        assert w2.push(i * 2 * PERIOD_NS, 0, 0, 0, 0, 0, 0, 0) is None
    assert w2.stats.rate_mismatches == 599
    # duplicates and stamps going back are skipped
    w3 = SpectrumWindower(rate_hz=RATE)
    w3.push(10 * PERIOD_NS, 0, 0, 0, 0, 0, 0, 0)
    assert w3.push(10 * PERIOD_NS, 0, 0, 0, 0, 0, 0, 0) is None
    assert w3.push(9 * PERIOD_NS, 0, 0, 0, 0, 0, 0, 0) is None
    assert w3.stats.out_of_order == 2


def test_pmi_of_a_constant_jerk_ramp():
    jerk = 2.0
    t = np.arange(0, 3.0, 1 / RATE)
    got = session_pmi((t * 1e9).astype(np.int64), jerk * t, np.zeros((len(t), 3)))
    # the fit reports at its window's centre, 0.1 s before the newest sample
    a_max, j_max = jerk * (t[-1] - 0.1), jerk
    assert got["z"] == pytest.approx(pmi(a_max, j_max, PmiWeights(1.0, 0.2, 0.05)), rel=1e-9)
    assert got["roll"] == got["pitch"] == got["yaw"] == 0.0


def test_smoothing_rounds_a_kink_by_little():
    t = np.arange(0, 3.0, 1 / RATE)
    az = np.clip(2.0 * (t - 0.5), 0, 3.0)                # ramp 0.5..2.0 s, then hold
    got = session_pmi((t * 1e9).astype(np.int64), az, np.zeros((len(t), 3)))
    assert got["z"] == pytest.approx(pmi(3.0, 2.0), rel=0.01)


def test_pmi_of_a_constant_angular_jerk_and_a_sinusoid():
    t = np.arange(0, 2.0, 1 / RATE)
    stamps = (t * 1e9).astype(np.int64)
    # roll rate quadratic in time: constant angular jerk 0.8 rad/s^3, angular accel 0.8 t
    roll = 0.4 * t ** 2
    # pitch rate sinusoid: alpha = a w cos, jerk = -a w^2 sin
    a, f = 0.2, 0.5
    omega = 2 * np.pi * f
    pitch = a * np.sin(omega * t)
    got = session_pmi(stamps, np.zeros(len(t)), np.column_stack([roll, pitch, np.zeros(len(t))]))
    # the fit reports at the window centre: the last centre is 0.1 s before the end
    t_last = t[-1] - 0.1
    assert got["roll"] == pytest.approx(pmi(0.8 * t_last, 0.8), rel=1e-9)
    # the 0.2 s quadratic fit attenuates the second derivative of a 0.5 Hz sinusoid by ~1 %
    assert got["pitch"] == pytest.approx(pmi(a * omega, a * omega ** 2), rel=0.02)


def test_jerk_of_a_noisy_imu_stays_bounded():
    rng = np.random.default_rng(4)
    t = np.arange(0, 10.0, 1 / RATE)
    az = rng.normal(0, 0.02, len(t))                   # a still vehicle, accelerometer noise
    gyro = rng.normal(0, 0.002, (len(t), 3))
    got = session_pmi((t * 1e9).astype(np.int64), az, gyro)
    naive_jerk = np.abs(np.diff(az)).max() * RATE      # what finite differences would give
    assert naive_jerk > 10
    assert got["z"] < 0.5 and got["roll"] < 0.5


@pytest.mark.parametrize("freq, table", [(0.5, 0.418), (1.0, 0.482), (2.0, 0.531), (4.0, 0.967),
                                         (8.0, 1.036), (16.0, 0.768)])
def test_wk_weighting_matches_the_standards_table(freq, table):
    from shared.comfort import iso2631_gain

    assert iso2631_gain(freq, "Wk") == pytest.approx(table, rel=0.02)


def test_weighted_rms_of_a_sine_is_its_rms_times_the_gain():
    from shared.comfort import crest_factor, iso2631_gain, vdv, weighted_rms

    rate, f, amp = 200.0, 4.0, 1.5
    t = np.arange(0, 20, 1 / rate)
    x = amp * np.sin(2 * np.pi * f * t)
    rms = weighted_rms(x, rate)
    assert rms == pytest.approx(amp / np.sqrt(2) * iso2631_gain(f), rel=1e-3)
    assert crest_factor(x, rate) == pytest.approx(np.sqrt(2), rel=1e-2)
    # VDV of a steady sine: (3/8 · A_w⁴ · T)^¼ with A_w its weighted peak
    peak = amp * iso2631_gain(f)
    assert vdv(x, rate) == pytest.approx((3 / 8 * peak ** 4 * 20) ** 0.25, rel=1e-2)


def test_the_weighted_rms_of_a_window_from_its_spectrum_is_the_time_domain_one():
    """Parseval over a window's amplitude spectrum (the training's ride measure) gives what
    the weighted signal gives, for a sine off any bin, a step and noise."""
    from shared.comfort import spectrum_weighted_rms, weighted_rms

    rate = 200.0
    t = np.arange(WINDOW) / rate
    rng = np.random.default_rng(3)
    signals = [1.5 * np.sin(2 * np.pi * 6.3 * t), np.where(t > 0.6, 0.8, 0.0),
               rng.normal(0, 0.4, WINDOW)]
    for x in signals:
        got = spectrum_weighted_rms(amplitude_spectrum(x[:, None]), rate)
        assert got == pytest.approx(weighted_rms(x, rate), rel=1e-5)


def test_the_offline_fit_gives_the_streaming_session_pmi_and_a_robust_one_below_it():
    from shared.comfort import AXES, aj_series, pmi, robust_pmi

    rng = np.random.default_rng(3)
    n = 3000
    t = np.arange(n) * 5_000_000
    az, gyro = rng.normal(0, 0.4, n), rng.normal(0, 0.03, (n, 3))
    az[1500] += 8.0                                  # one bad stone
    peaks = aj_series(t, az, gyro).max(axis=0)
    live = session_pmi(t, az, gyro)
    for k, a in enumerate(AXES):
        assert pmi(peaks[k], peaks[k + 4]) == pytest.approx(live[a], rel=1e-9)
    robust = robust_pmi(t, az, gyro)
    assert robust["z"] < 0.5 * live["z"]             # the one stone does not decide it
