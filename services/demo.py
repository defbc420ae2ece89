"""``rca demo``: the stack as it stands, as real processes on one machine.

Starts ``rca router``, ``rca sim`` (the scripted ``tour`` scene) and ``rca
estimator``, watches the bus, prints one status line per second of sim time,
and ends with the ride comfort (PMI) on each terrain and a snapshot of the
run.  Exits 0 when every key flowed and the tour was completed.
"""

from __future__ import annotations

import argparse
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

WATCH = ("sensors/imu", "sensors/camera/image", "odom", "sensors/points", "state",
         "state/spectrum", "comfort", "sim/ground_truth")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="tour")
    parser.add_argument("--speed", type=float, default=2.0, help="real-time factor of the sim")
    parser.add_argument("--timeout", type=float, default=120.0, help="wall-clock limit, s")
    parser.add_argument("--out", default="out/demo", help="where the snapshot goes")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    # SIGTERM (a timeout, a supervisor) unwinds like Ctrl-C, so the children are stopped too
    signal.signal(signal.SIGTERM, _raise_interrupt)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    rca = [sys.executable, "-m", "services.cli"]
    quiet = ["--log-level", "WARNING"]
    procs = {"router": subprocess.Popen(rca + ["router", "--listen", endpoint] + quiet)}
    cfg = load_config()
    cfg.zenoh.mode, cfg.zenoh.connect, cfg.zenoh.listen = "client", [endpoint], []
    print(f"rca demo: router on {endpoint}; starting sim ({args.scenario}) and estimator")
    inbox: queue.Queue = queue.Queue()
    counts = {k: 0 for k in WATCH}
    pmi: dict[str, list[float]] = {}
    truth = None
    ok = interrupted = False
    try:
        with Bus(cfg, "demo", stats=False, wait_s=15) as bus:
            for name in WATCH:
                bus.subscribe(name, lambda msg, name=name: inbox.put((name, msg)))
            procs["estimator"] = subprocess.Popen(rca + ["estimator", "--connect", endpoint]
                                                  + quiet)
            time.sleep(1.0)
            procs["sim"] = subprocess.Popen(rca + ["sim", "--scenario", args.scenario, "--speed",
                                                   str(args.speed), "--connect", endpoint]
                                            + quiet)
            deadline, last_line = time.monotonic() + args.timeout, -1
            while time.monotonic() < deadline:
                try:
                    name, msg = inbox.get(timeout=1.0)
                except queue.Empty:
                    if any(p.poll() is not None for p in procs.values()):
                        print("rca demo: a process stopped early")
                        break
                    continue
                counts[name] += 1
                if name == "sim/ground_truth":
                    truth = msg
                elif name == "comfort" and truth is not None:
                    pmi.setdefault(truth.region, []).append(msg.window.z)
                    t = msg.header.stamp * 1e-9
                    if int(t) != last_line:
                        last_line = int(t)
                        print(f"  t={t:5.1f} s  x={truth.pose.position.x:5.1f} m  "
                              f"on {truth.region:<10} PMI z {msg.window.z:6.2f}  "
                              f"roll {msg.window.roll:5.2f}  pitch {msg.window.pitch:5.2f}",
                              flush=True)
                if truth is not None and truth.pose.position.x > 34.0:
                    ok = True
                    break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for name in ("sim", "estimator", "router"):
            if name in procs and procs[name].poll() is None:
                procs[name].send_signal(signal.SIGTERM)
        codes = {name: p.wait(timeout=10) for name, p in procs.items()}
    if interrupted:
        print("rca demo: interrupted; every process stopped")
        return 130
    print("\nmessages seen: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print("ride comfort, PMI on the Z axis over 1 s windows (mean per region):")
    for region, values in pmi.items():
        print(f"  {region:<10} {sum(values) / len(values):6.2f}   ({len(values)} windows)")
    from services.sim import scenario as scenarios
    from services.sim.core import SimCore
    from services.sim.snapshot import write_snapshot
    paths = write_snapshot(SimCore(scenarios.load(args.scenario), cfg, seed=0),
                           str(Path(args.out)), seconds=20.0)
    print("snapshot: " + ", ".join(str(p) for p in paths))
    flowed = all(counts.values())
    clean = all(code == 0 for code in codes.values())
    print(f"rca demo: {'tour completed' if ok else 'tour NOT completed'}; "
          f"{'every key flowed' if flowed else 'some keys were silent'}; "
          f"processes exited {'cleanly' if clean else codes}")
    return 0 if ok and flowed and clean else 1
