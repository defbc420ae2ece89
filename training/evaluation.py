"""``rca eval``: the paper's closed-loop experiment in simulation (scenes x backends x runs).

Each run drives a scenario's goals with the stack's own cores in lock-step
(``services.planner.closed_loop.drive``: sim -> estimator -> terrain -> planner),
deterministic for its seed, or through the real processes (``--transport
zenoh``).  Per run: PMI per axis (``shared.comfort``), success, time, path length
over the straight line, clearance to obstacles, terrain shares, peak commanded
acceleration and jerk.  Nothing is tuned here: the models and the planner come
as they are.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from services.sim.core import wheel_share
from shared import geometry
from shared.comfort import ride_measures, session_pmi, vdv, weighted_rms

SCENES = ("scene1_curb_ramp", "scene2_tactile", "scene3_grass_shortcut",
          "scene4_grass_shortcut_b", "scene5_gravel")
AXES = ("z", "roll", "pitch", "yaw")
STEP = 0.04          # m: a ground step the chair cannot climb (the sim's MAX_STEP)
RATE_HZ = 200.0      # the state's rate (the IMU's)
MIN_PAIRS = 3        # paired runs below which no interval is given


@dataclass
class RunResult:
    scene: str
    backend: str
    seed: int
    transport: str
    success: bool
    reached: bool
    curb_contacts: int
    time_s: float
    path_m: float
    straight_m: float
    path_ratio: float
    min_clearance_m: float | None
    pmi: dict[str, float]
    terrain_share: dict[str, float]
    peak_accel: float            # m/s², commanded linear
    peak_jerk: float             # m/s³
    status: str = ""
    ride: dict[str, float] = field(default_factory=dict)     # shared.comfort.ride_measures
    ride_by_terrain: dict[str, dict[str, float]] = field(default_factory=dict)
    wheel_share: dict[str, float] = field(default_factory=dict)   # any wheel on it, of time
    trajectory: list = field(default_factory=list, repr=False)

    def row(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in (
            "pmi", "terrain_share", "trajectory", "ride", "ride_by_terrain", "wheel_share")}
        d.update({f"pmi_{a}": self.pmi.get(a) for a in AXES})
        d.update({k: round(v, 4) for k, v in self.ride.items()})
        d.update({f"share_{k}": v for k, v in sorted(self.terrain_share.items())})
        d.update({f"wheels_{k}": v for k, v in sorted(self.wheel_share.items())})
        d.update({f"wk_rms_z_{k}": round(v["wk_rms_z"], 4)
                  for k, v in sorted(self.ride_by_terrain.items())})
        return d


def path_length(traj) -> float:
    p = np.asarray(traj, float).reshape(-1, 2)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def command_peaks(commands) -> tuple[float, float]:
    """Peak |dv/dt| and |d²v/dt²| of the commanded linear velocity."""
    if len(commands) < 3:
        return 0.0, 0.0
    c = np.asarray(commands, float)
    t = c[:, 0] * 1e-9
    keep = np.concatenate([[True], np.diff(t) > 1e-6])
    t, v = t[keep], c[keep, 1]
    a = np.diff(v) / np.diff(t)
    j = np.diff(a) / np.diff(t[1:]) if len(a) > 1 else np.zeros(1)
    return float(np.max(np.abs(a))), float(np.max(np.abs(j)))


def clearance(world, traj, res: float = 0.05) -> float | None:
    """Smallest distance from the path to a ground step the chair cannot climb (None: the
    world has none)."""
    import cv2

    if not world.has_steps or len(traj) < 1:
        return None
    xs = np.arange(0, world.size_x, res) + res / 2
    ys = np.arange(0, world.size_y, res) + res / 2
    gx, gy = np.meshgrid(xs, ys)
    z = np.asarray(world.elevation(gx.ravel(), gy.ravel()), float).reshape(gx.shape)
    step = np.zeros_like(z, bool)
    step[:, 1:] |= np.abs(np.diff(z, axis=1)) > STEP
    step[1:, :] |= np.abs(np.diff(z, axis=0)) > STEP
    if not step.any():
        return None
    dist = cv2.distanceTransform((~step).astype(np.uint8), cv2.DIST_L2, 5) * res
    p = np.asarray(traj, float)
    col = np.clip((p[:, 0] / res).astype(int), 0, len(xs) - 1)
    row = np.clip((p[:, 1] / res).astype(int), 0, len(ys) - 1)
    return float(dist[row, col].min())


def terrain_share(world, traj) -> dict[str, float]:
    """Share of the path length on each terrain class."""
    p = np.asarray(traj, float).reshape(-1, 2)
    if len(p) < 2:
        return {}
    seg = np.hypot(*np.diff(p, axis=0).T)
    mid = (p[1:] + p[:-1]) / 2
    kinds = [world.classes[world.region_index(x, y)] for x, y in mid]
    total = seg.sum() or 1.0
    out: dict[str, float] = {}
    for k, s in zip(kinds, seg):
        out[k] = out.get(k, 0.0) + float(s) / total
    return {k: round(v, 4) for k, v in sorted(out.items())}


def by_terrain(imu: np.ndarray, terrain: list) -> dict[str, dict[str, float]]:
    """Wk r.m.s. and VDV of the vertical acceleration on each terrain class the chair rode
    (the samples under it, by the ground truth's class), and the seconds spent there."""
    if not len(terrain) or len(imu) < 64:
        return {}
    stamps = np.array([t for t, _ in terrain], np.int64)
    kinds = np.array([k for _, k in terrain])
    under = kinds[np.clip(np.searchsorted(stamps, imu[:, 0].astype(np.int64), "right") - 1, 0,
                          len(kinds) - 1)]
    out = {}
    for k in sorted(set(under)):
        sel = under == k
        if sel.sum() >= 64:
            out[str(k)] = {"wk_rms_z": weighted_rms(imu[sel, 1], RATE_HZ),
                           "vdv_z": vdv(imu[sel, 1], RATE_HZ), "seconds": sel.sum() / RATE_HZ}
    return out


def result_of(scene, backend: str, seed: int, transport: str, run) -> RunResult:
    """Score one run (``closed_loop.Run`` or the same fields from the zenoh transport)."""
    imu = np.asarray(run.imu, float).reshape(-1, 5)
    enough = len(imu) > 300
    pmi = session_pmi(imu[:, 0].astype(np.int64), imu[:, 1], imu[:, 2:5]) if enough \
        else {a: float("nan") for a in AXES}
    ride = ride_measures(imu[:, 0], imu[:, 1], imu[:, 2:5], RATE_HZ) if enough else {}
    points = [tuple(scene.start[:2])] + [tuple(g) for g in scene.goals]
    straight = path_length(points)
    length = path_length(run.trajectory)
    accel, jerk = command_peaks(run.commands)
    return RunResult(
        scene=scene.name, backend=backend, seed=seed, transport=transport,
        success=bool(run.reached and run.curb_contacts == 0), reached=bool(run.reached),
        curb_contacts=int(run.curb_contacts), time_s=round(run.seconds, 2),
        path_m=round(length, 2), straight_m=round(straight, 2),
        path_ratio=round(length / straight, 3) if straight else float("nan"),
        min_clearance_m=clearance(run.world, run.trajectory),
        pmi={a: float(pmi[a]) for a in AXES}, terrain_share=terrain_share(run.world,
                                                                           run.trajectory),
        peak_accel=round(accel, 3), peak_jerk=round(jerk, 3), status=run.status,
        ride=ride, ride_by_terrain=by_terrain(imu, getattr(run, "terrain", [])),
        wheel_share=wheel_share(run.world, getattr(run, "poses", [])),
        trajectory=[(round(x, 3), round(y, 3)) for x, y in run.trajectory])


def run_lockstep(scene, backend: str, seed: int, cfg, limit_s: float,
                 record: Path | None = None, video: Path | None = None) -> RunResult:
    """One run in lock-step with every core built from ``cfg``; ``record``: an MCAP file of
    every message, as the recorder would write it; ``video``: an MP4 of the run."""
    from services.planner.closed_loop import drive

    sinks = []
    writer = film = None
    if record is not None:
        from services.recorder.mcapio import SessionWriter
        from shared.codec import encode

        writer = SessionWriter(record, cfg.vehicle_id)
        sinks.append(lambda key, msg: writer.add(writer.keys[key], encode(msg),
                                                 msg.header.stamp))
    if video is not None:
        from services.sim.core import SimCore
        from training.video import RunVideo

        film = RunVideo(video, SimCore(scene, cfg, seed=seed, render=False))
        sinks.append(film.on)

    def sink(key, msg):
        for s in sinks:
            s(key, msg)
    try:
        run = drive(scene, backend, seed=seed, limit_s=limit_s, cfg=cfg,
                    sink=sink if sinks else None)
    finally:
        if writer is not None:
            writer.close()
        if film is not None:
            film.close()
    return result_of(scene, backend, seed, "lockstep", run)


class _BusRun:
    """What ``run_zenoh`` gathers from the bus: the fields of ``closed_loop.Run``."""

    def __init__(self, world):
        import threading

        self.imu: list = []
        self.commands: list = []
        self.terrain: list = []
        self.poses: list = []
        self.trajectory: list = []
        self.reached, self.curb_contacts, self.seconds, self.status = False, 0, 0.0, ""
        self.world = world
        self._blocked = False
        self._lock = threading.Lock()     # the bus's subscriptions call from their threads

    def watch(self, bus) -> None:
        bus.subscribe("state", self.on_state)
        bus.subscribe("sim/ground_truth", self.on_truth)
        bus.subscribe("planner/status", self.on_status, keep=1)
        bus.subscribe("cmd_vel", self.on_cmd)

    def on_state(self, o) -> None:
        with self._lock:
            self.imu.append((o.header.stamp, o.linear_acceleration.z, o.angular_velocity.x,
                             o.angular_velocity.y, o.angular_velocity.z))

    def on_cmd(self, c) -> None:
        with self._lock:
            self.commands.append((c.header.stamp, c.twist.linear.x, c.twist.angular.z))

    def on_truth(self, t) -> None:
        with self._lock:
            if t.blocked and not self._blocked:
                self.curb_contacts += 1
            self._blocked = t.blocked
            self.terrain.append((t.header.stamp, t.terrain_class))
            self.poses.append(geometry.planar(t.pose))
            p = t.pose.position
            if not self.trajectory or math.hypot(p.x - self.trajectory[-1][0],
                                                 p.y - self.trajectory[-1][1]) > 0.05:
                self.trajectory.append((p.x, p.y))
            self.seconds = t.header.stamp * 1e-9

    def on_status(self, st) -> None:
        self.status = f"{st.state}: {st.reason}"


def run_zenoh(scene, backend: str, seed: int, cfg, limit_s: float,
              scenario: str | None = None, speed: float = 1.0) -> RunResult:
    """The same run through the real processes: ``rca up`` on a router of its own, with the
    same config and model, watched from here on the bus; its ``--summary`` says whether and
    when the goal was reached."""
    import socket
    import subprocess
    import sys
    import tempfile

    from services.sim.world import World
    from services.terrain.config import TerrainSettings
    from shared.bus import Bus
    from shared.config import load_config

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    run = _BusRun(World(scene, seed))
    model = cfg.section("terrain", TerrainSettings).models.get(backend)
    with tempfile.TemporaryDirectory() as tmp:
        summary_path = Path(tmp) / "summary.json"
        command = [sys.executable, "-m", "services.cli", "up", "--scenario",
                   scenario or scene.name, "--backend", backend, "--seed", str(seed),
                   "--router", endpoint, "--speed", str(speed), "--timeout",
                   str(limit_s / speed + 30), "--summary", str(summary_path)]
        command += ["--config", cfg.source] if cfg.source != "defaults" else []
        command += ["--model", str(Path(model).resolve())] if model else []
        with open(Path(tmp) / "up.log", "w+") as log:
            up = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
            watch = load_config(env={})
            watch.zenoh.mode, watch.zenoh.connect = "client", [endpoint]
            try:
                with Bus(watch, "eval", stats=False, wait_s=30, identity="viewer") as bus:
                    run.watch(bus)
                    code = up.wait(timeout=limit_s / speed + 120)
            finally:
                if up.poll() is None:
                    up.kill()
                    up.wait()
            log.seek(0)
            text = log.read()
        if not summary_path.is_file():
            raise RuntimeError(f"rca up exited {code} without a summary: {text[-2000:]}")
        summary = json.loads(summary_path.read_text())
    run.reached = bool(summary["reached"])
    if run.reached:
        run.seconds = float(summary["goal_time_s"])
    return result_of(scene, backend, seed, "zenoh", run)


# --- the report -------------------------------------------------------------------------------


RIDE = ("wk_rms_z", "vdv_z", "crest_z", "we_rms_roll", "we_rms_pitch", "we_rms_yaw",
        "pmi95_z", "pmi95_roll", "pmi95_pitch", "pmi95_yaw")
#: what the paired intervals are computed for: (label, value of a run)
COMPARED = tuple((f"PMI {a}", lambda r, a=a: r.pmi.get(a)) for a in AXES) + (
    ("Wk RMS z", lambda r: r.ride.get("wk_rms_z")), ("PMI95 z", lambda r: r.ride.get("pmi95_z")))


def _mean_std(values) -> tuple[float, float]:
    v = np.array([np.nan if x is None else x for x in values], float)
    if not np.isfinite(v).any():
        return float("nan"), float("nan")
    return float(np.nanmean(v)), float(np.nanstd(v))


def summarise(results: list[RunResult]) -> dict:
    """Mean and spread over runs per scene and backend."""
    out: dict = {}
    metrics = ("time_s", "path_ratio", "min_clearance_m", "peak_accel", "peak_jerk")
    for r in results:
        out.setdefault(r.scene, {}).setdefault(r.backend, []).append(r)
    table = {}
    for scene, by_backend in out.items():
        for backend, runs in by_backend.items():
            row: dict = {"runs": len(runs), "success": sum(r.success for r in runs)}
            for a in AXES:
                row[f"pmi_{a}"] = _mean_std(r.pmi[a] for r in runs)
            for k in metrics:
                row[k] = _mean_std(getattr(r, k) for r in runs)
            for k in RIDE:
                row[k] = _mean_std(r.ride.get(k) for r in runs)
            for name in ("terrain_share", "wheel_share"):
                shares: dict[str, float] = {}
                for r in runs:
                    for k, share in getattr(r, name).items():
                        shares[k] = shares.get(k, 0.0) + share / len(runs)
                row[name] = {k: round(v, 3) for k, v in sorted(shares.items())}
            kinds = sorted({k for r in runs for k in r.ride_by_terrain})
            row["wk_by_terrain"] = {k: _mean_std(r.ride_by_terrain[k]["wk_rms_z"] for r in runs
                                                 if k in r.ride_by_terrain) for k in kinds}
            table.setdefault(scene, {})[backend] = row
    return table


def paired(results: list[RunResult], reference: str = "rca") -> dict:
    """Per scene, baseline and compared value: the mean of ``reference`` minus the baseline,
    paired by seed, with a bootstrap 95 % interval (scipy.stats.bootstrap, percentile,
    9999 resamples, fixed seed), and the verdict: "lower" or "higher" where the interval
    excludes 0, else "tie"."""
    from scipy.stats import bootstrap

    runs: dict = {}
    for r in results:
        runs.setdefault(r.scene, {}).setdefault(r.backend, {})[r.seed] = r
    out: dict = {}
    for scene, by_backend in runs.items():
        if reference not in by_backend:
            continue
        for base in (b for b in by_backend if b != reference):
            seeds = sorted(set(by_backend[reference]) & set(by_backend[base]))
            for label, value in COMPARED:
                d = np.array([value(by_backend[reference][s]) - value(by_backend[base][s])
                              for s in seeds
                              if value(by_backend[reference][s]) is not None
                              and value(by_backend[base][s]) is not None], float)
                d = d[np.isfinite(d)]
                if not len(d):
                    continue
                if len(d) < MIN_PAIRS:
                    lo = hi = float("nan")
                    verdict = f"n/a (fewer than {MIN_PAIRS} paired runs)"
                else:
                    if np.ptp(d) > 0:
                        ci = bootstrap((d,), np.mean, confidence_level=0.95, n_resamples=9999,
                                       method="percentile", random_state=0).confidence_interval
                        lo, hi = float(ci.low), float(ci.high)
                    else:
                        lo = hi = float(d.mean())
                    verdict = "lower" if hi < 0 else "higher" if lo > 0 else "tie"
                out.setdefault(scene, {}).setdefault(base, {})[label] = {
                    "diff": float(d.mean()), "low": lo, "high": hi, "n": int(len(d)),
                    "verdict": verdict}
    return out


def targets(table: dict, pairs: dict | None = None) -> dict:
    """The targets, checked: every run succeeds; RCA's mean PMI lowest on Z, roll and pitch
    of RCA and the paper's baselines; RCA lower than every paper baseline with the 95 %
    interval excluding 0, per axis; RCA's time over the fastest backend.  Ablations are
    reported, not targets."""
    from services.terrain.backends import role

    wins, slow = {}, {}
    for scene, rows in table.items():
        others = [b for b in rows if role(b) == "baseline"]
        if "rca" not in rows or not others:
            continue
        wins[scene] = all(rows["rca"][f"pmi_{a}"][0] < min(rows[b][f"pmi_{a}"][0]
                                                          for b in others)
                          for a in ("z", "roll", "pitch"))
        fastest = min(rows[b]["time_s"][0] for b in rows)
        slow[scene] = round(rows["rca"]["time_s"][0] / fastest, 3)
    every = all(r["success"] == r["runs"] for rows in table.values() for r in rows.values())
    lower = {a: sorted(s for s, by_base in (pairs or {}).items()
                       if any(role(b) == "baseline" for b in by_base)
                       and all(c.get(f"PMI {a}", {}).get("verdict") == "lower"
                               for b, c in by_base.items() if role(b) == "baseline"))
             for a in ("z", "roll", "pitch")}
    return {"all_succeed": every, "rca_lowest_pmi": wins,
            "rca_lowest_pmi_scenes": sum(wins.values()), "rca_time_over_fastest": slow,
            "rca_lower_ci": lower}


def _pm(v, digits=3) -> str:
    mean, std = v
    if not np.isfinite(mean):
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def colour(backend: str) -> tuple[int, int, int]:
    """The backend's colour (BGR) from the registry: the paper's RCA blue, semantic red, 3-D
    green."""
    from services.terrain.backends import registry

    reg = registry().get(backend)
    return reg.colour if reg else (255, 0, 255)


def _write_tables(results: list[RunResult], out: Path, settings: dict, table: dict,
                  check: dict, pairs: dict) -> None:
    rows = [r.row() for r in results]
    columns = sorted({k for r in rows for k in r}, key=lambda k: (k.startswith("share_"), k))
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)
    (out / "results.json").write_text(json.dumps(
        {"settings": settings, "targets": check, "summary": table, "paired": pairs,
         "runs": [asdict(r) for r in results]}, indent=1, default=float))


def _draw_trajectories(results: list[RunResult], out: Path, scenes: dict) -> None:
    """Top-down trajectories per scene, the first seed of each backend."""
    import cv2

    from services.sim.core import SimCore
    from services.sim.snapshot import top_down
    from shared.config import load_config

    for name, scene in scenes.items():
        core = SimCore(scene, load_config(env={}), seed=0, render=False)
        first = min(x.seed for x in results if x.scene == name)
        paths = {r.backend: r.trajectory for r in results if r.scene == name and r.seed == first}
        img = top_down(core, paths, [colour(b) for b in paths])
        y = 20
        for b in paths:
            cv2.putText(img, b, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour(b), 2, cv2.LINE_AA)
            y += 22
        cv2.imwrite(str(out / f"{name}.png"), img)


def _draw_pmi(table: dict, backends: list[str], out: Path) -> None:
    """PMI per axis, normalised per scene across backends (the paper's PMI figure)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(table)
    fig, axes = plt.subplots(1, len(AXES), figsize=(4 * len(AXES), 3.4), sharey=True)
    width = 0.8 / max(1, len(backends))
    for ax, a in zip(axes, AXES):
        for i, b in enumerate(backends):
            vals = []
            for s in names:
                top = max(table[s][x][f"pmi_{a}"][0] for x in table[s])
                vals.append(table[s][b][f"pmi_{a}"][0] / top if b in table[s] and top else 0)
            ax.bar(np.arange(len(names)) + i * width, vals, width, label=b,
                   color=np.array(colour(b)[::-1]) / 255)
        ax.set_xticks(np.arange(len(names)) + width * (len(backends) - 1) / 2)
        ax.set_xticklabels([s.split("_")[0] for s in names])
        ax.set_title(f"PMI {a} (normalised)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "pmi.png", dpi=90)
    plt.close(fig)


def _in_words(pairs: dict, names: list[str]) -> list[str]:
    """Where RCA wins, ties and loses, scene by scene and baseline by baseline, on the
    paper's axes."""
    words = {"lower": "lower", "tie": "no different", "higher": "higher"}
    lines = []
    for scene in names:
        parts = []
        for base, rows in pairs.get(scene, {}).items():
            said = {}
            for a in ("z", "roll", "pitch"):
                v = rows.get(f"PMI {a}", {}).get("verdict", "n/a")
                said.setdefault(words.get(v, v), []).append(a)
            parts.append(f"against {base}: " + ", ".join(f"{w} on {'/'.join(ax)}"
                                                       for w, ax in said.items()))
        if parts:
            lines.append(f"- **{scene}**: RCA's PMI " + "; ".join(parts) + ".")
    return lines + ["", "(\"lower\" and \"higher\" only where the 95 % interval of the "
                    "paired difference excludes 0.)"]


def _ci_table(by_base: dict) -> list[str]:
    lines = ["| RCA minus | value | mean difference | 95 % interval | n | verdict |",
             "|---|---|---|---|---|---|"]
    for base, rows in by_base.items():
        for label, c in rows.items():
            lines.append(f"| {base} | {label} | {c['diff']:+.3f} | [{c['low']:+.3f}, "
                         f"{c['high']:+.3f}] | {c['n']} | {c['verdict']} |")
    return lines


def _scene_section(scene: str, rows: dict, by_base: dict) -> list[str]:
    lines = [f"### {scene}", "", f"![{scene}]({scene}.png)", "",
             "| backend | success | PMI z | PMI roll | PMI pitch | PMI yaw | Wk RMS z m/s² | "
             "VDV z m/s^1.75 | crest z | PMI95 z | We RMS roll / pitch rad/s² | time s | "
             "path / straight | min clearance m | terrain share | a wheel on, of the time | "
             "Wk RMS z by terrain |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for b, row in rows.items():
        share = ", ".join(f"{k} {v:.0%}" for k, v in row["terrain_share"].items())
        wheels = ", ".join(f"{k} {v:.0%}" for k, v in row["wheel_share"].items())
        wk = ", ".join(f"{k} {v[0]:.2f}" for k, v in row["wk_by_terrain"].items())
        lines.append(
            f"| {b} | {row['success']}/{row['runs']} | "
            + " | ".join(_pm(row[f"pmi_{a}"], 2) for a in AXES)
            + f" | {_pm(row['wk_rms_z'], 3)} | {_pm(row['vdv_z'], 2)} | "
              f"{_pm(row['crest_z'], 1)} | {_pm(row['pmi95_z'], 2)} | "
              f"{_pm(row['we_rms_roll'], 2)} / {_pm(row['we_rms_pitch'], 2)} | "
              f"{_pm(row['time_s'], 1)} | {_pm(row['path_ratio'], 2)} | "
              f"{_pm(row['min_clearance_m'], 2)} | {share} | {wheels} | {wk} |")
    if by_base:
        lines += [""] + _ci_table(by_base)
    return lines + [""]


def _report_text(table: dict, backends: list[str], settings: dict, check: dict,
                 pairs: dict, n_runs: int) -> str:
    names = list(table)
    lower = check["rca_lower_ci"]
    lines = ["# Closed-loop evaluation", "",
             f"{n_runs} runs: {len(names)} scene(s) x {len(backends)} backend(s) x "
             f"{settings['runs']} run(s) (seeds {settings['seed']}..."
             f"{settings['seed'] + settings['runs'] - 1}), transport {settings['transport']}.  "
             f"Config: {settings.get('config', 'defaults')}.  Models: {settings['models']}.", "",
             "## In plain words", ""]
    lines += _in_words(pairs, names)
    lines += ["", f"RCA's PMI is lower than both paper baselines, with the 95 % interval excluding 0, "
              f"in {len(lower['z'])} of {len(names)} scene(s) on Z, {len(lower['roll'])} on "
              f"roll and {len(lower['pitch'])} on pitch.  The paper's claim is that RCA gives the "
              f"lowest PMI of the three approaches (its PMI figure, from 3 runs per scene and "
              f"approach, without intervals).", "",
              "## Targets", "",
              f"- every run succeeds (goal, no curb contact): **{check['all_succeed']}**",
              f"- RCA lowest mean PMI on Z, roll and pitch: **{check['rca_lowest_pmi_scenes']} "
              f"of {len(check['rca_lowest_pmi'])}** scenes ({check['rca_lowest_pmi']})",
              f"- RCA lower with intervals excluding 0: {lower}",
              f"- RCA time over the fastest backend: {check['rca_time_over_fastest']}", "",
              "## PMI per axis", "", "![PMI](pmi.png)", "",
              "PMI per axis, each scene's values divided by its largest (the paper's figure). "
              "PMI95 is the same formula on the 95th percentiles of |A| and |J| instead of "
              "their maxima; Wk and We are the ISO 2631-1 weightings, VDV the vibration dose "
              "value.", "",
              "## Scenes (mean ± std over runs)", ""]
    for scene in names:
        lines += _scene_section(scene, table[scene], pairs.get(scene, {}))
    lines += ["Raw numbers: `runs.csv` (one row per run) and `results.json`.", ""]
    return "\n".join(lines)


def write_report(results: list[RunResult], out: Path, scenes: dict, settings: dict
                 ) -> tuple[Path, dict]:
    """The report, and the targets as checked in it."""
    from services.terrain.backends import backend_names

    out.mkdir(parents=True, exist_ok=True)
    table = summarise(results)
    pairs = paired(results)
    check = targets(table, pairs)
    present = {b for rows in table.values() for b in rows}
    backends = [b for b in backend_names() if b in present] + sorted(present - set(backend_names()))
    _write_tables(results, out, settings, table, check, pairs)
    _draw_trajectories(results, out, scenes)
    _draw_pmi(table, backends, out)
    path = out / "report.md"
    path.write_text(_report_text(table, backends, settings, check, pairs, len(results)))
    return path, check


# --- the human study ---------------------------------------------------------------------------


def write_study(results: list[RunResult], videos: dict, folder: Path) -> Path:
    """``key.csv`` (which video is which run, with its PMI) and ``rankings.csv``, the template
    people fill in: one row per video, grouped by scene, the rank column empty."""
    folder.mkdir(parents=True, exist_ok=True)
    by_task = {(r.scene, r.seed, r.backend): r for r in results}
    rows = sorted(((videos[t].name, by_task[t]) for t in videos if t in by_task),
                  key=lambda x: x[0])
    with open(folder / "key.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["video", "scene", "backend", "seed"] + [f"pmi_{a}" for a in AXES]
                   + ["wk_rms_z"])
        for name, r in rows:
            w.writerow([name, r.scene, r.backend, r.seed] + [r.pmi[a] for a in AXES]
                       + [r.ride.get("wk_rms_z")])
    with open(folder / "rankings.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["group", "video", "rank"])
        for name, r in sorted(rows, key=lambda x: (x[1].scene, x[0])):
            w.writerow([r.scene, name, ""])
    return folder / "key.csv"


def spearman_table(path: str | Path, key: str | Path | None = None) -> list[dict]:
    """The paper's Table I from a CSV of people's stability rankings.

    Columns: ``group`` (one comparison, e.g. a participant and a scene), ``rank`` (the
    person's rank in the group, 1 = most stable) and either ``pmi_z``, ``pmi_roll``,
    ``pmi_pitch``, ``pmi_yaw`` of the run they ranked or ``video``, looked up in ``key``
    (``rca eval --videos`` writes both files).  Within each group the PMI values are ranked
    too; per axis the table gives Spearman's ρ between the two rankings over all groups and
    its p-value (scipy)."""
    from scipy.stats import rankdata, spearmanr

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if key is not None:
        with open(key, newline="") as f:
            runs = {r["video"]: r for r in csv.DictReader(f)}
        for i, r in enumerate(rows, 2):
            if r.get("video") not in runs:
                raise ValueError(f"{path}, line {i}: video {r.get('video')!r} is not in {key}")
            r.update({f"pmi_{a}": runs[r["video"]][f"pmi_{a}"] for a in AXES})
    need = {"group", "rank"} | {f"pmi_{a}" for a in AXES}
    if not rows or not need <= set(rows[0]):
        raise ValueError(f"{path}: needs the columns {sorted(need)}"
                         + ("" if key else " (or video, with --key)"))
    groups: dict[str, list[dict]] = {}
    for i, r in enumerate(rows, 2):
        try:
            groups.setdefault(r["group"], []).append(
                {"rank": float(r["rank"]), **{a: float(r[f"pmi_{a}"]) for a in AXES}})
        except ValueError as exc:
            raise ValueError(f"{path}, line {i}: {exc}") from None
    out = []
    for a in AXES:
        human, pmi = [], []
        for g in groups.values():
            human += list(rankdata([x["rank"] for x in g]))
            pmi += list(rankdata([x[a] for x in g]))
        r = spearmanr(human, pmi)
        out.append({"axis": a, "rho": float(r.statistic), "p": float(r.pvalue), "n": len(human)})
    return out
