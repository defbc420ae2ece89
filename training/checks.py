"""``rca record check``: what training needs of a recorded drive, measured and judged before
hours of training start on it (``rca train all`` runs the same checks first).

Each check measures one thing and says what training needs of it:

- the IMU's rate, its gaps and its timing jitter (the spectrum windows assume
  ``[rates] imu_hz`` and restart at a step off by more than a quarter period);
- the camera's rate (a frame every ``frame_step_s`` at least);
- the camera-to-IMU time offset: the chair's yaw change between consecutive frames, seen
  in the ground the camera sees, against the yaw the state (IMU time) says;
- the share of the drive standing still, and the share at the ride speed (the planner's
  ride units are costs felt at ``ride_speed``: windows outside the band pair with nothing);
- how many footprint patches the drive yields (the dataset build's own count);
- over how many distinct grounds, felt: k-means on the windows' vibration energies;
- exposure: frames over- or under-exposed.

A check that cannot be measured (no turn to time the camera by) is shown, not judged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from learning.patches import STANDSTILL_M_S, DatasetSettings, window_speed
from shared.geometry import yaw_of
from shared.spectra import WINDOW, bins, windows_from_states
from training.sessions import Session

RATE_TOLERANCE = 0.05        # the IMU's rate within 5 % of [rates] imu_hz
MAX_GAP_SHARE = 0.05         # of the drive's time lost in IMU gaps
MAX_OFFSET_S = 0.05          # camera stamps against the IMU's
MAX_STANDSTILL = 0.5         # of the drive's windows
MIN_IN_BAND = 0.25           # of the drive's windows at the ride speed
MIN_PATCHES = 100            # footprint patches the dataset build makes
MIN_GROUNDS = 2              # distinct grounds felt
GROUND_APART = 0.3           # decades of vibration energy between two grounds' centres
GROUND_SHARE = 0.05          # of the windows at the ride speed, for a ground to count
MAX_BAD_EXPOSURE = 0.1       # of the frames looked at
FRAMES_LOOKED_AT = 120       # frames decoded for exposure and the camera's timing
LOOK_REDUCE = 2              # at half size
SPEED_BINS = (0.0, STANDSTILL_M_S, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, math.inf)


@dataclass
class Check:
    name: str
    measured: str
    needs: str
    ok: bool | None          # None: shown, not judged (it could not be measured)

    def __post_init__(self):
        self.ok = None if self.ok is None else bool(self.ok)

    @property
    def verdict(self) -> str:
        return {True: "ok", False: "FAIL", None: "-"}[self.ok]


@dataclass
class Report:
    session: str
    checks: list[Check]
    speeds: dict[str, float]     # share of the windows by speed bin (m/s)

    @property
    def passed(self) -> bool:
        return all(c.ok is not False for c in self.checks)

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.checks if c.ok is False]

    def table(self) -> str:
        rows = [("check", "measured", "training needs", "")] + \
            [(c.name, c.measured, c.needs, c.verdict) for c in self.checks]
        widths = [max(len(r[i]) for r in rows) for i in range(3)]
        lines = [f"{self.session}"] + [("  " + "  ".join(f"{r[i]:<{widths[i]}}" for i in range(3))
                                        + f"  {r[3]}").rstrip() for r in rows]
        lines.append("  speeds: " + ", ".join(f"{k} {v:.0%}" for k, v in self.speeds.items()))
        return "\n".join(lines)


def check_session(session: Session, s: DatasetSettings, imu_hz: float) -> Report:
    """Every check of one loaded session (``training.sessions.load_session``)."""
    from training.dataset import build_session

    imu = session.imu_stamps if len(session.imu_stamps) else session.states.stamps
    checks = _imu_checks(imu, imu_hz)
    frame_stamps = np.array([stamp for stamp, _ in session.frames], np.int64)
    checks.append(_camera_rate(frame_stamps, s))
    looked = _frames_looked_at(session)
    checks.append(_camera_offset(session, looked))
    windows = windows_from_states(session.state_messages)       # as the dataset build
    speeds = np.array([window_speed(w.start_stamp, w.end_stamp, w.path_length)
                       for w in windows])
    checks += _speed_checks(speeds, s)
    built = build_session(session, s, windows=windows) if windows else None
    patches = len(built.rows) if built else 0
    checks.append(Check("footprint patches", f"{patches}", f">= {MIN_PATCHES}",
                        patches >= MIN_PATCHES))
    in_band = [w for w, v in zip(windows, speeds) if s.speed_drop(v) is None]
    checks.append(_grounds(np.array([w.amplitudes for w in in_band])))
    checks.append(_exposure(looked))
    return Report(session.name, checks, _histogram(speeds))


# --- the IMU and the camera's clocks -------------------------------------------------------


def _imu_checks(stamps: np.ndarray, imu_hz: float) -> list[Check]:
    if len(stamps) < 2:
        return [Check("imu rate", f"{len(stamps)} samples", f"{imu_hz:g} Hz", False)]
    steps = np.diff(stamps) * 1e-9
    period = float(np.median(steps))      # the IMU's own: gaps and jitter are of its clock
    gap = steps > 2 * period
    lost = float(steps[gap].sum() - gap.sum() * period)
    span = float(stamps[-1] - stamps[0]) * 1e-9
    p99 = float(np.percentile(np.abs(steps[~gap] - period), 99))
    rate = 1.0 / period
    return [
        Check("imu rate", f"{rate:.1f} Hz", f"{imu_hz:g} Hz +- {RATE_TOLERANCE:.0%}",
              abs(rate - imu_hz) <= RATE_TOLERANCE * imu_hz),
        Check("imu gaps", f"{int(gap.sum())}, {lost:.2f} s lost ({lost / span:.1%})",
              f"<= {MAX_GAP_SHARE:.0%} of the drive", lost <= MAX_GAP_SHARE * span),
        Check("imu jitter", f"p99 {p99 * 1e3:.2f} ms", f"< {period / 4 * 1e3:.2f} ms (a quarter "
              f"period)", p99 < period / 4)]


def _camera_rate(stamps: np.ndarray, s: DatasetSettings) -> Check:
    need = 1.0 / s.frame_step_s
    if len(stamps) < 2:
        return Check("camera rate", f"{len(stamps)} frames", f">= {need:g} Hz", False)
    rate = 1.0 / float(np.median(np.diff(stamps)) * 1e-9)
    return Check("camera rate", f"{rate:.1f} Hz", f">= {need:g} Hz", rate >= need * 0.99)


def _frames_looked_at(session: Session) -> list[tuple[int, np.ndarray]]:
    """Up to FRAMES_LOOKED_AT frames, undistorted gray at half size (``LOOK_REDUCE``), in
    runs of consecutive frames (the camera's timing takes pairs), spread over the drive."""
    n = len(session.frames)
    pairs = max(1, FRAMES_LOOKED_AT // 2)
    firsts = sorted({int(i) for i in np.linspace(0, max(n - 2, 0), pairs)}) if n > 1 else [0]
    picked = sorted({j for i in firsts for j in (i, i + 1) if j < n})
    camera = session.camera.scaled(LOOK_REDUCE)
    return [(session.frames[i][0], camera.undistort_image(cv2.cvtColor(
        session.frames[i][1].to_rgb(LOOK_REDUCE), cv2.COLOR_RGB2GRAY))) for i in picked]


def _camera_offset(session: Session, looked: list[tuple[int, np.ndarray]]) -> Check:
    """The offset (s) to take from the frames' stamps to put them in the IMU's time: each
    pair of consecutive frames' yaw change (the ground's features, tracked and placed on
    the ground plane) against the state's yaw change over the same span, shifted."""
    name, needs = "camera-to-imu offset", f"|offset| <= {MAX_OFFSET_S * 1e3:.0f} ms"
    cam = [(a[0], b[0], turn) for a, b in zip(looked, looked[1:])
           if 0 < b[0] - a[0] <= 0.6e9 and (turn := _yaw_between(session, a[1], b[1])) is not None]
    st = session.states
    yaw = np.unwrap([yaw_of(q) for q in st.orientation])
    t = (st.stamps - st.stamps[0]) * 1e-9
    if len(cam) < 10:
        return Check(name, f"not measured ({len(cam)} frame pairs tracked)", needs, None)
    t0 = np.array([(a - st.stamps[0]) * 1e-9 for a, _, _ in cam])
    t1 = np.array([(b - st.stamps[0]) * 1e-9 for _, b, _ in cam])
    seen = np.array([turn for _, _, turn in cam])
    if np.sum(np.abs(seen) > 0.02) < 5:
        return Check(name, "not measured (the drive hardly turns)", needs, None)
    lags = np.arange(-1.0, 1.0 + 1e-9, 0.005)
    err = np.array([np.mean((seen - (np.interp(t1 - lag, t, yaw) - np.interp(t0 - lag, t, yaw)))
                            ** 2) for lag in lags])
    best = int(np.argmin(err))
    lag = float(lags[best])
    if 0 < best < len(lags) - 1:            # the parabola through the best three
        a, b, c = err[best - 1:best + 2]
        if a - 2 * b + c > 0:
            lag += 0.005 * 0.5 * (a - c) / (a - 2 * b + c)
    late = "late" if lag > 0 else "early"
    return Check(name, f"{lag * 1e3:+.0f} ms (frames {late}; {len(cam)} pairs)", needs,
                 abs(lag) <= MAX_OFFSET_S)


def _yaw_between(session: Session, first: np.ndarray, second: np.ndarray) -> float | None:
    """The chair's yaw change (rad, counter-clockwise) from one frame to the next (gray, as
    ``_frames_looked_at`` gives them): features of
    the lower image tracked (Lucas-Kanade) and placed on the ground plane; the rotation of the
    rigid motion between the two point sets."""
    cam = session.camera.scaled(LOOK_REDUCE)
    a, b = first, second
    mask = np.zeros_like(a)
    mask[int(0.55 * cam.height):, :] = 255
    pts = cv2.goodFeaturesToTrack(a, 200, 0.01, 8, mask=mask)
    if pts is None or len(pts) < 12:
        return None
    moved, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(21, 21), maxLevel=3)
    ok = status.ravel() == 1
    if ok.sum() < 12:
        return None
    ga, hit_a = cam.image_to_ground(pts.reshape(-1, 2)[ok])
    gb, hit_b = cam.image_to_ground(moved.reshape(-1, 2)[ok])
    hit = hit_a & hit_b
    if hit.sum() < 12:
        return None
    fit, inliers = cv2.estimateAffinePartial2D(ga[hit], gb[hit], method=cv2.RANSAC,
                                               ransacReprojThreshold=0.02)
    if fit is None or inliers.sum() < 10:
        return None
    # ground points in the chair's frame turn the other way from the chair
    return -math.atan2(fit[1, 0], fit[0, 0])


# --- speeds, grounds, exposure --------------------------------------------------------------


def _speed_checks(speeds: np.ndarray, s: DatasetSettings) -> list[Check]:
    n = max(len(speeds), 1)
    still = float(np.sum(speeds < STANDSTILL_M_S)) / n
    band = float(np.sum([s.speed_drop(v) is None for v in speeds])) / n
    lo, hi = s.ride_speed_m_s * (1 - s.speed_band), s.ride_speed_m_s * (1 + s.speed_band)
    return [Check("standstill", f"{still:.0%} of {len(speeds)} windows",
                  f"<= {MAX_STANDSTILL:.0%}", len(speeds) > 0 and still <= MAX_STANDSTILL),
            Check("at the ride speed", f"{band:.0%} in {lo:.2f}-{hi:.2f} m/s",
                  f">= {MIN_IN_BAND:.0%}", band >= MIN_IN_BAND)]


def _histogram(speeds: np.ndarray) -> dict[str, float]:
    counts, _ = np.histogram(speeds, bins=SPEED_BINS)
    total = max(len(speeds), 1)
    return {(f"<{hi:g}" if lo == 0 else f">{lo:g}" if math.isinf(hi) else f"{lo:g}-{hi:g}"):
            c / total for lo, hi, c in zip(SPEED_BINS, SPEED_BINS[1:], counts)}


def energies(amplitudes: np.ndarray) -> np.ndarray:
    """Each window's vibration energy per axis (log10, DC left out): the spectra's felt
    roughness, in decades."""
    n = bins(WINDOW)
    a = np.asarray(amplitudes, float).reshape(len(amplitudes), -1, n)[:, :, 1:]
    return np.log10(np.sum(a ** 2, axis=2) + 1e-12)


def _grounds(amplitudes: np.ndarray) -> Check:
    """Distinct grounds felt at the ride speed: k-means on the windows' energies, the
    clusters whose centres lie within GROUND_APART decades of each other joined, those with
    at least GROUND_SHARE of the windows counted."""
    needs = f">= {MIN_GROUNDS}"
    if len(amplitudes) < 10:
        return Check("grounds", f"{len(amplitudes)} windows at the ride speed", needs, False)
    from sklearn.cluster import KMeans

    x = energies(amplitudes)
    k = min(6, len(x) // 5)
    km = KMeans(n_clusters=k, n_init=4, random_state=0).fit(x)
    group = list(range(k))                  # single linkage on the centres
    for i in range(k):
        for j in range(i + 1, k):
            if np.linalg.norm(km.cluster_centers_[i] - km.cluster_centers_[j]) < GROUND_APART:
                old, new = group[j], group[i]
                group = [new if g == old else g for g in group]
    share: dict[int, float] = {}
    for label in km.labels_:
        share[group[label]] = share.get(group[label], 0.0) + 1.0 / len(x)
    counted = sorted((v for v in share.values() if v >= GROUND_SHARE), reverse=True)
    return Check("grounds", f"{len(counted)} ({', '.join(f'{v:.0%}' for v in counted)} of the "
                 f"windows)", needs, len(counted) >= MIN_GROUNDS)


def _exposure(looked: list[tuple[int, np.ndarray]]) -> Check:
    needs = f"<= {MAX_BAD_EXPOSURE:.0%} of the frames"
    if not looked:
        return Check("exposure", "no frames", needs, False)
    over = under = 0
    for _, gray in looked:
        if np.mean(gray >= 250) > 0.2:
            over += 1
        elif np.mean(gray <= 5) > 0.2 or gray.mean() < 25:
            under += 1
    bad = (over + under) / len(looked)
    return Check("exposure", f"{over} over, {under} under of {len(looked)} frames", needs,
                 bad <= MAX_BAD_EXPOSURE)
