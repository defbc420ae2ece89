"""The runs: one scenario driven by one backend for one seed, in lock-step with the stack's own
cores (``services.stack.closed_loop.drive``) or through the real processes (``--transport
zenoh``), and what each run measured (:class:`RunResult`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from services.stack.watch import RunWatch, watch_on
from shared import messages as m
from shared.comfort import ride_measures, session_pmi, vdv, weighted_rms

SCENES = ("scene1_curb_ramp", "scene2_tactile", "scene3_grass_shortcut",
          "scene4_grass_shortcut_b", "scene5_gravel")


AXES = ("z", "roll", "pitch", "yaw")


STEP = 0.04          # m: a ground step the chair cannot climb (the sim's MAX_STEP)


RATE_HZ = 200.0      # the state's rate (the IMU's)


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
    region_share: dict[str, float] = field(default_factory=dict)  # the same, by region id
    trajectory: list = field(default_factory=list, repr=False)

    def row(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in (
            "pmi", "terrain_share", "trajectory", "ride", "ride_by_terrain", "wheel_share",
            "region_share")}
        d.update({f"pmi_{a}": self.pmi.get(a) for a in AXES})
        d.update({k: round(v, 4) for k, v in self.ride.items()})
        d.update({f"share_{k}": v for k, v in sorted(self.terrain_share.items())})
        d.update({f"wheels_{k}": v for k, v in sorted(self.wheel_share.items())})
        d.update({f"region_{k}": v for k, v in sorted(self.region_share.items())})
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


def result_of(scene, backend: str, seed: int, transport: str, run: RunWatch) -> RunResult:
    """Score one run (its watcher: ``services.stack.watch.RunWatch``, on the run's world)."""
    if run.world is None:
        raise ValueError("a run is scored on its world: RunWatch(world)")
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
        ride=ride, ride_by_terrain=by_terrain(imu, run.terrain),
        wheel_share=run.wheel_share(), region_share=run.region_share(),
        trajectory=[(round(x, 3), round(y, 3)) for x, y in run.trajectory])


def run_lockstep(scene, backend: str, seed: int, cfg, limit_s: float,
                 record: Path | None = None, video: Path | None = None) -> RunResult:
    """One run in lock-step with every core built from ``cfg``; ``record``: an MCAP file of
    every message, as the recorder would write it; ``video``: an MP4 of the run."""
    from services.stack.closed_loop import drive

    sinks: list[Callable[[str, m.Message], object]] = []
    writer = film = None
    if record is not None:
        from shared.codec import encode
        from shared.mcapio import SessionWriter

        writer = session = SessionWriter(record, cfg.vehicle_id)

        def record_one(key: str, msg: m.Message) -> None:
            assert isinstance(msg, m.Stamped)        # every key of a run is
            session.add(session.keys[key], encode(msg), msg.header.stamp)

        sinks.append(record_one)
    if video is not None:
        from evaluation.video import RunVideo
        from services.sim.core import SimCore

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


def run_zenoh(scene, backend: str, seed: int, cfg, limit_s: float,
              scenario: str | None = None, speed: float = 1.0) -> RunResult:
    """The same run through the real processes: ``rca up`` on a router of its own, with the
    same config and model, watched from here on the bus; its ``--summary`` says whether and
    when the goal was reached."""
    import socket
    import subprocess
    import sys
    import tempfile

    from services.sim.world import world_of
    from services.terrain.config import TerrainSettings
    from shared.bus import Bus
    from shared.config import load_config

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    run = RunWatch(world_of(scene, seed))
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
                    watch_on(bus, run)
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
