"""Drive the paper's five scenes with the whole stack and draw the runs top-down.

``--transport zenoh`` starts router, sim, estimator, terrain and planner as
processes and sends each scene's goals in turn as a user would; ``lockstep``
(default) runs the same cores in one process.  Prints reached / time / curb
contacts per scene and writes one top-down PNG per scene into OUT_DIR.

    python scripts/drive_scenes.py OUT_DIR [--transport zenoh] [--backend geometric]
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2

from services.planner.closed_loop import drive
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.sim.snapshot import top_down
from shared import messages as m
from shared.bus import Bus
from shared.config import load_config

SCENES = ["scene1_curb_ramp", "scene2_tactile", "scene3_grass_shortcut",
          "scene4_grass_shortcut_b", "scene5_gravel"]


def over_zenoh(name: str, backend: str, limit_s: float):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    rca = [sys.executable, "-m", "services.cli"]
    quiet = ["--log-level", "WARNING"]
    procs = [subprocess.Popen(rca + ["router", "--listen", endpoint] + quiet)]
    cfg = load_config(env={})
    cfg.zenoh.mode, cfg.zenoh.connect = "client", [endpoint]
    scene = scenarios.load(name)
    goals = list(scene.goals)
    trajectory, blocked, status = [], [False], []
    try:
        with Bus(cfg, "drive-scenes", stats=False, wait_s=10) as bus:
            bus.subscribe("sim/ground_truth", lambda t: (trajectory.append(
                (t.pose.position.x, t.pose.position.y)), blocked.__setitem__(
                0, blocked[0] or t.blocked)))
            bus.subscribe("planner/status", status.append)
            for args in (["estimator"], ["terrain", "--backend", backend], ["planner"]):
                procs.append(subprocess.Popen(rca + args + ["--connect", endpoint] + quiet))
            time.sleep(3)
            procs.append(subprocess.Popen(rca + ["sim", "--scenario", name, "--connect",
                                                 endpoint] + quiet))
            goal = bus.publisher("goal")
            t0 = time.monotonic()
            reached = False
            while goals and time.monotonic() - t0 < limit_s:
                gx, gy = goals.pop(0)
                status.clear()
                time.sleep(0.3)
                goal.put(m.Goal(header=m.Header(stamp=0, frame_id="odom"),
                                point=m.Point2D(x=gx, y=gy)))
                while time.monotonic() - t0 < limit_s:
                    if trajectory and math.hypot(trajectory[-1][0] - gx,
                                                 trajectory[-1][1] - gy) < 0.35 and \
                            any(s.state == "goal_reached" for s in status[-5:]):
                        reached = not goals
                        break
                    time.sleep(0.1)
            seconds = time.monotonic() - t0
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=15)
    return reached, seconds, int(blocked[0]), trajectory


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--transport", choices=["lockstep", "zenoh"], default="lockstep")
    p.add_argument("--backend", default="geometric")
    p.add_argument("--limit", type=float, default=120.0)
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ok = True
    for name in SCENES:
        scene = scenarios.load(name)
        if args.transport == "zenoh":
            reached, seconds, curbs, traj = over_zenoh(name, args.backend, args.limit)
        else:
            r = drive(scene, args.backend, limit_s=args.limit)
            reached, seconds, curbs, traj = r.reached, r.seconds, r.curb_contacts, r.trajectory
        ok &= reached and not curbs
        print(f"{name:<26} reached {reached}  {seconds:5.1f} s  curb contacts {curbs}", flush=True)
        core = SimCore(scene, load_config(env={}), render=False)
        cv2.imwrite(str(out / f"{name}.png"), top_down(core, {args.backend: traj}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
