"""Mean vibration spectra per terrain: the simulator and the estimator core in lock-step.

Drives a straight line at 1 m/s across lanes of terrain, feeds the simulated IMU
and odometry through ``EstimatorCore``, labels each spectrum window with the
terrain under the chair (ground truth), and draws the mean amplitude per axis.

    python scripts/terrain_spectra.py docs/images/spectra_asphalt_gravel.png
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from services.estimator.core import EstimatorCore
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from shared import messages as m
from shared.config import load_config
from shared.spectra import AXES, frequencies

COLOURS = {"asphalt": (60, 60, 60), "gravel": (0, 120, 255), "pavers": (40, 40, 200),
           "grass": (40, 160, 40), "tactile": (0, 200, 220)}


def mean_spectra(terrains=("asphalt", "gravel"), seconds_each=25.0, seed=0):
    length = 2 + seconds_each * len(terrains) + 2
    regions = [{"id": t, "terrain": t, "rect": [2 + i * seconds_each, 0,
                                               2 + (i + 1) * seconds_each, 6]}
               for i, t in enumerate(terrains)]
    scene = scenarios.parse({"name": "lanes", "size": [length, 6], "start": [1, 3.03, 0],
                             "background": "asphalt", "regions": regions,
                             "route": [[length - 1, 3.03]]})
    sim, est = SimCore(scene, load_config(env={}), seed=seed, render=False), EstimatorCore()
    truth: list[tuple[int, str]] = []
    spectra: dict[str, list[np.ndarray]] = {t: [] for t in terrains}
    while not sim.route_done:
        for msg in sim.step():
            if isinstance(msg, m.GroundTruth):
                truth.append((msg.header.stamp, msg.region))
            out = est.on_imu(msg) if isinstance(msg, m.Imu) else \
                est.on_odom(msg) if isinstance(msg, m.Odometry) else []
            for s in (x for x in out if isinstance(x, m.Spectrum)):
                inside = {r for t, r in truth if s.start_stamp <= t <= s.end_stamp}
                if len(inside) == 1 and (region := inside.pop()) in spectra:
                    spectra[region].append(s.amplitudes.reshape(3, -1))
    return {t: np.mean(v, axis=0) for t, v in spectra.items() if v}


def plot(means: dict[str, np.ndarray], path: str) -> None:
    w, h, pad = 420, 300, 50
    freqs = frequencies(200.0)
    canvas = np.full((h + 2 * pad, 3 * (w + pad) + pad, 3), 255, np.uint8)
    top = max(float(v.max()) for v in means.values())
    for a, axis in enumerate(AXES):
        x0 = pad + a * (w + pad)
        cv2.rectangle(canvas, (x0, pad), (x0 + w, pad + h), (0, 0, 0), 1)
        cv2.putText(canvas, axis + (" (m/s^2)" if axis == "accel_z" else " (rad/s)"),
                    (x0, pad - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for f in (0, 25, 50, 75, 100):
            fx = x0 + int(f / 100 * w)
            cv2.putText(canvas, f"{f}", (fx - 8, pad + h + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (0, 0, 0), 1, cv2.LINE_AA)
        local = max(float(v[a].max()) for v in means.values()) or top
        for name, spec in means.items():
            pts = np.column_stack([x0 + freqs / 100 * w,
                                   pad + h - spec[a] / local * (h - 10)]).astype(np.int32)
            cv2.polylines(canvas, [pts], False, COLOURS.get(name, (0, 0, 0)), 2, cv2.LINE_AA)
        cv2.putText(canvas, f"max {local:.3g}", (x0 + w - 90, pad + 15), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for i, name in enumerate(means):
        cv2.putText(canvas, name, (pad + 120 * i, h + 2 * pad - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    COLOURS.get(name, (0, 0, 0)), 2, cv2.LINE_AA)
    cv2.putText(canvas, "Hz", (canvas.shape[1] - 40, h + 2 * pad - 8), cv2.FONT_HERSHEY_SIMPLEX,
                0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(path, canvas)


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "spectra.png"
    means = mean_spectra()
    for name, spec in means.items():
        print(f"{name}: mean amplitude per axis {np.round(spec.mean(axis=1), 5).tolist()}")
    plot(means, out)
    print(out)
