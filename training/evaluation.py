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

from shared.comfort import session_pmi

SCENES = ("scene1_curb_ramp", "scene2_tactile", "scene3_grass_shortcut",
          "scene4_grass_shortcut_b", "scene5_gravel")
AXES = ("z", "roll", "pitch", "yaw")
STEP = 0.04          # m: a ground step the chair cannot climb (the sim's MAX_STEP)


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
    trajectory: list = field(default_factory=list, repr=False)

    def row(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("pmi", "terrain_share",
                                                                 "trajectory")}
        d.update({f"pmi_{a}": self.pmi.get(a) for a in AXES})
        d.update({f"share_{k}": v for k, v in sorted(self.terrain_share.items())})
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


def result_of(scene, backend: str, seed: int, transport: str, run) -> RunResult:
    """Score one run (``closed_loop.Run`` or the same fields from the zenoh transport)."""
    imu = np.asarray(run.imu, float).reshape(-1, 5)
    pmi = session_pmi(imu[:, 0].astype(np.int64), imu[:, 1], imu[:, 2:5]) if len(imu) > 300 \
        else {a: float("nan") for a in AXES}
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
        trajectory=[(round(x, 3), round(y, 3)) for x, y in run.trajectory])


def run_lockstep(scene, backend: str, seed: int, cfg, limit_s: float,
                 record: Path | None = None) -> RunResult:
    """One run in lock-step with every core built from ``cfg``; ``record``: an MCAP file of
    every message, as the recorder would write it."""
    from services.planner.closed_loop import drive

    writer = sink = None
    if record is not None:
        from services.recorder.mcapio import SessionWriter
        from shared.codec import encode

        writer = SessionWriter(record, cfg.vehicle_id)

        def sink(key, msg):
            writer.add(writer.keys[key], encode(msg), msg.header.stamp)
    try:
        run = drive(scene, backend, seed=seed, limit_s=limit_s, cfg=cfg, sink=sink)
    finally:
        if writer is not None:
            writer.close()
    return result_of(scene, backend, seed, "lockstep", run)


class _BusRun:
    """What ``run_zenoh`` gathers from the bus: the fields of ``closed_loop.Run``."""

    def __init__(self, world):
        import threading

        self.imu: list = []
        self.commands: list = []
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
                with Bus(watch, "eval", stats=False, wait_s=30) as bus:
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


def summarise(results: list[RunResult]) -> dict:
    """Mean and spread over runs per scene and backend."""
    out: dict = {}
    metrics = ("time_s", "path_ratio", "min_clearance_m", "peak_accel", "peak_jerk")
    for r in results:
        out.setdefault(r.scene, {}).setdefault(r.backend, []).append(r)
    table = {}
    for scene, by_backend in out.items():
        for backend, runs in by_backend.items():
            row = {"runs": len(runs), "success": sum(r.success for r in runs)}
            for a in AXES:
                v = np.array([r.pmi[a] for r in runs], float)
                row[f"pmi_{a}"] = (float(np.nanmean(v)), float(np.nanstd(v)))
            for k in metrics:
                v = np.array([getattr(r, k) if getattr(r, k) is not None else np.nan
                              for r in runs], float)
                row[k] = (float(np.nanmean(v)) if np.isfinite(v).any() else float("nan"),
                          float(np.nanstd(v)) if np.isfinite(v).any() else float("nan"))
            shares: dict[str, float] = {}
            for r in runs:
                for k, s in r.terrain_share.items():
                    shares[k] = shares.get(k, 0.0) + s / len(runs)
            row["terrain_share"] = {k: round(v, 3) for k, v in sorted(shares.items())}
            table.setdefault(scene, {})[backend] = row
    return table


def targets(table: dict) -> dict:
    """The issue's targets, checked: every run succeeds; RCA's mean PMI lowest on Z, roll and
    pitch in at least 4 of 5 scenes; RCA's time within 1.3x of the fastest."""
    wins, slow = {}, {}
    for scene, rows in table.items():
        if "rca" not in rows or len(rows) < 2:
            continue
        others = [b for b in rows if b != "rca"]
        wins[scene] = all(rows["rca"][f"pmi_{a}"][0] < min(rows[b][f"pmi_{a}"][0]
                                                          for b in others)
                          for a in ("z", "roll", "pitch"))
        fastest = min(rows[b]["time_s"][0] for b in rows)
        slow[scene] = round(rows["rca"]["time_s"][0] / fastest, 3)
    every = all(r["success"] == r["runs"] for rows in table.values() for r in rows.values())
    return {"all_succeed": every, "rca_lowest_pmi": wins,
            "rca_lowest_pmi_scenes": sum(wins.values()), "rca_time_over_fastest": slow}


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
                  check: dict) -> None:
    rows = [r.row() for r in results]
    columns = sorted({k for r in rows for k in r}, key=lambda k: (k.startswith("share_"), k))
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)
    (out / "results.json").write_text(json.dumps(
        {"settings": settings, "targets": check, "summary": table,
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


def _report_text(table: dict, backends: list[str], settings: dict, check: dict,
                 n_runs: int) -> str:
    names = list(table)
    lines = ["# Closed-loop evaluation", "",
             f"{n_runs} runs: {len(names)} scene(s) x {len(backends)} backend(s) x "
             f"{settings['runs']} run(s), transport {settings['transport']}.  Config: "
             f"{settings.get('config', 'defaults')}.  Models: {settings['models']}.", "",
             "## Targets", "",
             f"- every run succeeds (goal, no curb contact): **{check['all_succeed']}**",
             f"- RCA lowest mean PMI on Z, roll and pitch: **{check['rca_lowest_pmi_scenes']} of "
             f"{len(check['rca_lowest_pmi'])}** scenes ({check['rca_lowest_pmi']})",
             f"- RCA time over the fastest backend: {check['rca_time_over_fastest']}", "",
             "## PMI per axis", "", "![PMI](pmi.png)", "",
             "## Every metric (mean ± std over runs)", "",
             "| scene | backend | success | PMI z | PMI roll | PMI pitch | PMI yaw | time s | "
             "path / straight | min clearance m | peak accel m/s² | peak jerk m/s³ | "
             "terrain share |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in names:
        for b, row in table[s].items():
            share = ", ".join(f"{k} {v:.0%}" for k, v in row["terrain_share"].items())
            lines.append(
                f"| {s} | {b} | {row['success']}/{row['runs']} | "
                + " | ".join(_pm(row[f"pmi_{a}"]) for a in AXES)
                + f" | {_pm(row['time_s'], 1)} | {_pm(row['path_ratio'], 2)} | "
                  f"{_pm(row['min_clearance_m'], 2)} | {_pm(row['peak_accel'], 2)} | "
                  f"{_pm(row['peak_jerk'], 1)} | {share} |")
    lines += ["", "## Trajectories", ""]
    lines += [f"![{s}]({s}.png)" for s in names]
    lines += ["", "Raw numbers: `runs.csv` (one row per run) and `results.json`.", ""]
    return "\n".join(lines)


def write_report(results: list[RunResult], out: Path, scenes: dict, settings: dict
                 ) -> tuple[Path, dict]:
    """The report, and the targets as checked in it."""
    from services.terrain.backends import backend_names

    out.mkdir(parents=True, exist_ok=True)
    table = summarise(results)
    check = targets(table)
    present = {b for rows in table.values() for b in rows}
    backends = [b for b in backend_names() if b in present] + sorted(present - set(backend_names()))
    _write_tables(results, out, settings, table, check)
    _draw_trajectories(results, out, scenes)
    _draw_pmi(table, backends, out)
    path = out / "report.md"
    path.write_text(_report_text(table, backends, settings, check, len(results)))
    return path, check


# --- the human study ---------------------------------------------------------------------------


def spearman_table(path: str | Path) -> list[dict]:
    """The paper's Table I from a CSV of people's stability rankings.

    Columns: ``group`` (one comparison, e.g. a participant and a scene), ``rank`` (the
    person's rank in the group, 1 = most stable) and ``pmi_z``, ``pmi_roll``, ``pmi_pitch``,
    ``pmi_yaw`` of the run they ranked.  Within each group the PMI values are ranked too;
    per axis the table gives Spearman's ρ between the two rankings over all groups and
    its p-value (scipy)."""
    from scipy.stats import rankdata, spearmanr

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    need = {"group", "rank"} | {f"pmi_{a}" for a in AXES}
    if not rows or not need <= set(rows[0]):
        raise ValueError(f"{path}: needs the columns {sorted(need)}")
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

