"""The live stack's end-to-end latency: a camera frame's stamp to the first cmd_vel planned
with its costmap.

Runs ``rca up`` (router, sim, estimator, terrain, planner as processes) on a paper scene
and listens on the bus: for each camera frame it notes when the frame arrived here and
when the first ``planner/status`` whose ``costmap_stamp`` is that frame's stamp arrived
(the planner publishes it with that cycle's ``cmd_vel``).  The difference is the latency
of sim -> terrain -> planner through the router, minus the frame's own transport to this
process (a few ms for 4 MB).  Baseline in the same run: the same path with the
``geometric`` backend (no neural network).

    python -m bench.stack [--seconds 25] [--backend rca]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from shared.bus import Bus
from shared.config import load_config


def measure(backend: str, seconds: float, port: int) -> np.ndarray:
    endpoint = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--scenario",
                           "scene5_gravel", "--backend", backend, "--router", endpoint,
                           "--timeout", str(seconds + 40)], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    cfg = load_config(env={})
    cfg.zenoh.mode, cfg.zenoh.connect = "client", [endpoint]
    frames: dict[int, float] = {}
    done: dict[int, float] = {}
    lock = threading.Lock()

    def on_image(msg):
        with lock:
            frames[msg.header.stamp] = time.perf_counter()

    def on_status(msg):
        t = time.perf_counter()
        with lock:
            if msg.costmap_stamp is not None and msg.costmap_stamp not in done:
                done[msg.costmap_stamp] = t

    try:
        with Bus(cfg, "bench-stack", stats=False, wait_s=30) as bus:
            bus.subscribe("sensors/camera/image", on_image)
            bus.subscribe("planner/status", on_status)
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds + 30 and len(done) < seconds * 5:
                time.sleep(0.5)
                if up.poll() is not None:
                    break
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            up.wait(timeout=60)
    with lock:
        lat = [done[s] - frames[s] for s in done if s in frames]
    return np.array(lat[3:]) * 1e3     # the first frames include start-up


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=25.0, help="frames to collect, in s")
    p.add_argument("--backend", default="rca")
    p.add_argument("--port", type=int, default=7491)
    args = p.parse_args()
    results = {}
    for backend in (args.backend, "geometric"):
        lat = measure(backend, args.seconds, args.port)
        if not len(lat):
            print(f"{backend}: no frame made it to a cmd_vel")
            return 1
        results[backend] = lat
        print(f"{backend:<10} frames {len(lat):4d}  p50 {np.percentile(lat, 50):6.1f} ms  "
              f"p95 {np.percentile(lat, 95):6.1f} ms  max {lat.max():6.1f} ms", flush=True)
    a, b = results[args.backend], results["geometric"]
    print(f"ratio {args.backend}/geometric: p50 {np.median(a) / np.median(b):.2f}x  "
          f"p95 {np.percentile(a, 95) / np.percentile(b, 95):.2f}x  (targets: p95 <= 100 ms; "
          f"rca within 1.15x of geometric at p95)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
