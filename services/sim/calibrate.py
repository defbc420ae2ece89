"""``rca sim --calibrate``: how each class of ground feels, measured on straight strips.

Each class is laid as a 16 m strip on its own and driven straight by the
scripted route at 0.5 and 1 m/s; the estimator's ``state`` over the middle of
the strip (steady speed) gives, as a vibration study would report it:

- the ISO 2631-1 Wk-weighted r.m.s. of the vertical acceleration (m/s²) and its
  unweighted r.m.s.;
- the r.m.s. roll and pitch rates (rad/s);
- the dominant frequency of the vertical acceleration (the peak of its
  spectrum above 1 Hz);
- the speed actually driven (soft ground slows the chair);
- the exponent n of vibration ~ speed^n between the two speeds.

A threshold strip (asphalt, then a 1:20 kerb ramp with a lip at its foot) gives the
vibration dose value (VDV, ISO 2631-1) of the 2 s around the crossing of the lip, with
the lip and without it, at both speeds.

Only these strips are used to calibrate the simulator, never a scored scene.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from services.estimator.core import EstimatorCore
from services.sim.core import SimCore
from services.sim.scenario import Region, Scenario
from shared.comfort import vdv, weighted_rms
from shared.config import VehicleConfig
from shared.wiring import LockStep

#: the classes, as a label and the region's parameters
STRIPS: tuple[tuple[str, dict], ...] = (
    ("asphalt", {"terrain": "asphalt"}),
    ("asphalt, worn 0.9 (cracked)", {"terrain": "asphalt", "wear": 0.9}),
    ("concrete slabs, wear 0.2", {"terrain": "concrete", "wear": 0.2}),
    ("concrete slabs, wear 0.9", {"terrain": "concrete", "wear": 0.9}),
    ("pavers, wear 0.1", {"terrain": "pavers", "wear": 0.1}),
    ("pavers, wear 0.9", {"terrain": "pavers", "wear": 0.9}),
    ("cobbles (10 cm setts)", {"terrain": "cobbles"}),
    ("tactile (5.1 mm domes, 50 mm)", {"terrain": "tactile"}),
    ("lawn, 6 cm", {"terrain": "grass", "grass_height": 0.06}),
    ("shrubs, 25 cm", {"terrain": "grass", "grass_height": 0.25}),
    ("mulch (wood chips)", {"terrain": "mulch"}),
    ("gravel 1.5 cm", {"terrain": "gravel", "stone_size": 0.015}),
    ("gravel 4.5 cm", {"terrain": "gravel", "stone_size": 0.045}),
)
SPEEDS = (0.5, 1.0)
LENGTH = 16.0          # m of strip
SETTLE = 4.0           # m driven before measuring (up to speed, sunk in)
LIPS = (0.0, 0.013)    # m: none, and the most ADA 2010 §303 allows (bevelled)
LIP_AT = 8.0           # m along the threshold strip: the foot of the kerb ramp
CASTOR_AHEAD = 0.45    # m: the castors lead base_link by this much


@dataclass
class Feel:
    ground: str
    speed_cmd: float
    wk_rms_az: float       # m/s², ISO 2631-1 Wk
    rms_az: float          # m/s², unweighted
    rms_roll_rate: float   # rad/s
    rms_pitch_rate: float  # rad/s
    dominant_hz: float
    speed: float           # m/s driven


def strip(params: dict, speed: float) -> Scenario:
    return Scenario(name=f"strip_{params['terrain']}", size=(LENGTH + 2.0, 4.0),
                    start=(0.5, 2.0, 0.0), background=params["terrain"],
                    regions=[Region(id="strip", rect=(0.0, 0.0, LENGTH + 2.0, 4.0), **params)],
                    route=[(LENGTH + 1.5, 2.0)], route_speed=speed)


def measure(ground: str, params: dict, speed: float, cfg: VehicleConfig, seed: int = 0) -> Feel:
    sim = SimCore(strip(params, speed), cfg, seed=seed, render=False)
    est = EstimatorCore.from_config(cfg)
    rows: list[tuple] = []
    loop = LockStep([sim, est])
    loop.tap("state", lambda s: rows.append(
        (s.header.stamp, s.position.x, s.linear_acceleration.z, s.angular_velocity.x,
         s.angular_velocity.y)))
    limit = (LENGTH / speed + 30.0) * 1e9
    while not sim.route_done and sim.t_ns < limit:
        loop.step(sim)
    a = np.array(rows, float)
    keep = (a[:, 1] >= SETTLE) & (a[:, 1] <= LENGTH - 0.5)
    a = a[keep]
    rate = cfg.rates.imu_hz
    az = a[:, 2] - a[:, 2].mean()
    spec = np.abs(np.fft.rfft(az * np.hanning(len(az))))
    freq = np.fft.rfftfreq(len(az), 1.0 / rate)
    band = freq > 1.0
    duration = (a[-1, 0] - a[0, 0]) * 1e-9
    return Feel(ground=ground, speed_cmd=speed, wk_rms_az=weighted_rms(az, rate, "Wk"),
                rms_az=float(np.sqrt(np.mean(az * az))),
                rms_roll_rate=float(np.sqrt(np.mean(a[:, 3] ** 2))),
                rms_pitch_rate=float(np.sqrt(np.mean(a[:, 4] ** 2))),
                dominant_hz=float(freq[band][np.argmax(spec[band])]),
                speed=float((a[-1, 1] - a[0, 1]) / duration) if duration > 0 else 0.0)


def calibrate(cfg: VehicleConfig, speeds=SPEEDS, strips=STRIPS, seed: int = 0) -> list[Feel]:
    return [measure(g, p, v, cfg, seed) for g, p in strips for v in speeds]


@dataclass
class Threshold:
    lip: float             # m
    speed_cmd: float
    vdv: float             # m/s^1.75, Wk, over the 2 s around the crossing


def threshold_strip(lip: float, speed: float) -> Scenario:
    """Asphalt, then at LIP_AT a 1:20 kerb ramp 1.2 m long with ``lip`` at its foot, then a
    raised deck."""
    return Scenario(name="strip_threshold", size=(LENGTH + 2.0, 4.0), start=(0.5, 2.0, 0.0),
                    background="asphalt",
                    regions=[Region(id="ramp", terrain="ramp", rect=(LIP_AT, 0.0, LIP_AT + 1.2, 4.0),
                                    elevation=0.0, elevation_to=0.06, lip=lip),
                             Region(id="deck", terrain="asphalt", elevation=0.06,
                                    rect=(LIP_AT + 1.2, 0.0, LENGTH + 2.0, 4.0))],
                    route=[(LENGTH + 1.5, 2.0)], route_speed=speed)


def measure_threshold(lip: float, speed: float, cfg: VehicleConfig, seed: int = 0) -> Threshold:
    sim = SimCore(threshold_strip(lip, speed), cfg, seed=seed, render=False)
    est = EstimatorCore.from_config(cfg)
    rows: list[tuple] = []
    loop = LockStep([sim, est])
    loop.tap("state", lambda s: rows.append((s.header.stamp, s.position.x,
                                             s.linear_acceleration.z)))
    while not sim.route_done and sim.t_ns < (LENGTH / speed + 30.0) * 1e9:
        loop.step(sim)
    a = np.array(rows, float)
    crossing = a[np.argmax(a[:, 1] + CASTOR_AHEAD >= LIP_AT), 0]
    around = np.abs(a[:, 0] - crossing) <= 1e9
    az = a[around, 2] - a[around, 2].mean()
    return Threshold(lip=lip, speed_cmd=speed, vdv=vdv(az, cfg.rates.imu_hz, "Wk"))


def thresholds(cfg: VehicleConfig, speeds=SPEEDS, lips=LIPS, seed: int = 0) -> list[Threshold]:
    return [measure_threshold(lip, v, cfg, seed) for lip in lips for v in speeds]


def exponents(feels: list[Feel]) -> dict[str, float]:
    """n in Wk RMS ~ speed^n per ground, between its slowest and fastest run (by the speed
    actually driven)."""
    out = {}
    for g in dict.fromkeys(f.ground for f in feels):
        runs = sorted((f for f in feels if f.ground == g), key=lambda f: f.speed)
        lo, hi = runs[0], runs[-1]
        if len(runs) > 1 and hi.speed > lo.speed > 0 and lo.wk_rms_az > 0:
            out[g] = math.log(hi.wk_rms_az / lo.wk_rms_az) / math.log(hi.speed / lo.speed)
    return out


def table(feels: list[Feel]) -> list[str]:
    """The markdown table, with the speed exponent per ground."""
    n = exponents(feels)
    lines = ["| ground | cmd m/s | Wk RMS az m/s² | RMS az m/s² | roll rate rad/s | "
             "pitch rate rad/s | dominant Hz | speed m/s | n (Wk ~ v^n) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for f in feels:
        exp = f"{n[f.ground]:.2f}" if f.ground in n and f.speed_cmd == max(SPEEDS) else ""
        lines.append(f"| {f.ground} | {f.speed_cmd:.1f} | {f.wk_rms_az:.3f} | {f.rms_az:.3f} | "
                     f"{f.rms_roll_rate:.3f} | {f.rms_pitch_rate:.3f} | {f.dominant_hz:.1f} | "
                     f"{f.speed:.2f} | {exp} |")
    return lines


def threshold_table(runs: list[Threshold]) -> list[str]:
    lines = ["| lip mm | cmd m/s | VDV Wk az m/s^1.75, 2 s around the lip |", "|---|---|---|"]
    lines += [f"| {t.lip * 1000:.0f} | {t.speed_cmd:.1f} | {t.vdv:.3f} |" for t in runs]
    return lines


def as_json(feels: list[Feel], lips: list[Threshold]) -> dict:
    return {"runs": [asdict(f) for f in feels], "exponents": exponents(feels),
            "thresholds": [asdict(t) for t in lips]}
