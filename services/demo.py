"""``rca demo``: the stack as it stands, as real processes on one machine.

Starts ``rca router``, ``rca estimator``, ``rca terrain`` (the geometric backend
until training ships the RCA model), ``rca planner`` and ``rca sim`` on one of
the paper's scenes, sends the scene's goals in turn as a user would, prints
one status line per second of sim time, and ends with the time to goal, the
ride comfort (PMI) on each terrain, and a top-down picture of the run.  Exits 0
when the last goal was reached without touching a curb and every process
stopped cleanly.  Issue 10's ``rca up`` replaces it.
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from shared import messages as m
from shared.bus import Bus
from shared.config import load_config

WATCH = ("sim/ground_truth", "comfort", "planner/status", "terrain/costmap")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="scene5_gravel")
    parser.add_argument("--backend", default="geometric")
    parser.add_argument("--speed", type=float, default=1.0, help="real-time factor of the sim")
    parser.add_argument("--timeout", type=float, default=150.0, help="wall-clock limit, s")
    parser.add_argument("--out", default="out/demo", help="where the picture goes")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from services.sim import scenario as scenarios
    # SIGTERM (a timeout, a supervisor) unwinds like Ctrl-C, so the children are stopped too
    signal.signal(signal.SIGTERM, _raise_interrupt)
    scene = scenarios.load(args.scenario)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    rca = [sys.executable, "-m", "services.cli"]
    quiet = ["--connect", endpoint, "--log-level", "WARNING"]
    procs = {"router": subprocess.Popen(rca + ["router", "--listen", endpoint,
                                               "--log-level", "WARNING"])}
    cfg = load_config()
    cfg.zenoh.mode, cfg.zenoh.connect, cfg.zenoh.listen = "client", [endpoint], []
    print(f"rca demo: {scene.name} with the {args.backend} backend; router on {endpoint}")
    inbox: queue.Queue = queue.Queue()
    goals = list(scene.goals)
    pmi: dict[str, list[float]] = {}
    trajectory: list[tuple[float, float]] = []
    truth, last_line, curb, reached, costmaps = None, -1, False, False, 0
    interrupted = False
    t_goal = None
    try:
        with Bus(cfg, "demo", stats=False, wait_s=15) as bus:
            for name in WATCH:
                bus.subscribe(name, lambda msg, name=name: inbox.put((name, msg)))
            for name, extra in (("estimator", []), ("terrain", ["--backend", args.backend]),
                                ("planner", [])):
                procs[name] = subprocess.Popen(rca + [name] + extra + quiet)
            deadline = time.monotonic() + 30
            while not {"estimator", "terrain", "planner"} <= set(bus.alive(0.5)):
                if time.monotonic() > deadline:
                    raise RuntimeError("the services did not come up")
            procs["sim"] = subprocess.Popen(rca + ["sim", "--scenario", args.scenario,
                                                   "--speed", str(args.speed)] + quiet)
            goal_pub = bus.publisher("goal")
            target = None
            deadline = time.monotonic() + args.timeout
            while time.monotonic() < deadline and not reached:
                try:
                    name, msg = inbox.get(timeout=1.0)
                except queue.Empty:
                    if any(p.poll() is not None for p in procs.values()):
                        print("rca demo: a process stopped early")
                        break
                    continue
                if name == "sim/ground_truth":
                    truth = msg
                    curb |= msg.blocked
                    trajectory.append((msg.pose.position.x, msg.pose.position.y))
                    if target is None and goals:
                        target = goals.pop(0)
                        goal_pub.put(m.Goal(header=m.Header(stamp=msg.header.stamp,
                                                            frame_id="odom"),
                                            point=m.Point2D(x=target[0], y=target[1])))
                elif name == "terrain/costmap":
                    costmaps += 1
                elif name == "planner/status" and target is not None and truth is not None:
                    near = math.hypot(truth.pose.position.x - target[0],
                                      truth.pose.position.y - target[1]) < 0.4
                    if msg.state == "goal_reached" and near:
                        target = None
                        if not goals:
                            reached, t_goal = True, msg.header.stamp * 1e-9
                elif name == "comfort" and truth is not None:
                    pmi.setdefault(truth.terrain_class, []).append(msg.window.z)
                    t = msg.header.stamp * 1e-9
                    if int(t) != last_line:
                        last_line = int(t)
                        print(f"  t={t:5.1f} s  at ({truth.pose.position.x:5.1f}, "
                              f"{truth.pose.position.y:5.1f}) on {truth.terrain_class:<8} "
                              f"PMI z {msg.window.z:6.2f}  roll {msg.window.roll:6.2f}  "
                              f"pitch {msg.window.pitch:6.2f}", flush=True)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for name in ("sim", "planner", "terrain", "estimator", "router"):
            if name in procs and procs[name].poll() is None:
                procs[name].send_signal(signal.SIGTERM)
        codes = {name: p.wait(timeout=15) for name, p in procs.items()}
    if interrupted:
        print("rca demo: interrupted; every process stopped")
        return 130
    print(f"\n{'goal reached' if reached else 'goal NOT reached'}"
          f"{f' in {t_goal:.1f} s of sim time' if reached else ''}; "
          f"{'a curb was touched' if curb else 'no curb touched'}; {costmaps} costmaps")
    print("ride comfort, PMI on the Z axis over 1 s windows (mean per terrain):")
    for klass, values in pmi.items():
        print(f"  {klass:<8} {sum(values) / len(values):6.2f}   ({len(values)} windows)")
    from services.sim.core import SimCore
    from services.sim.snapshot import top_down
    import cv2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    picture = out / f"{scene.name}_run.png"
    cv2.imwrite(str(picture), top_down(SimCore(scene, cfg, render=False),
                                       {args.backend: trajectory}))
    print(f"picture of the run: {picture}")
    clean = all(code == 0 for code in codes.values())
    print(f"rca demo: processes exited {'cleanly' if clean else codes}")
    return 0 if reached and not curb and clean else 1
