"""Typed bus against raw Zenoh: IMU-sized and 1280x1024 rgb8 image messages, two processes.

For each payload kind it runs, in the same run and over the same loopback link:
- ``raw``: ``session.put`` of pre-encoded bytes, and a subscriber callback that copies them out;
- ``raw-shm`` (images): the same bytes written into a zenoh shared-memory buffer and put,
  the least a Python publisher can do (one copy each side);
- ``typed``: ``Publisher.put(model)`` and ``Bus.subscribe`` (decode on the dispatcher thread).
Throughput is a burst sent as fast as the link takes it; latency is measured on
a paced stream, from the sender's monotonic clock (carried in the stamp) to the
receiver's handler.  CLOCK_MONOTONIC is shared by processes on one machine.

    python -m bench.bus [--quick] [--via-router]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from shared import messages as m
from shared.bus import Bus
from shared.codec import encode
from shared.config import load_config

KINDS = {
    # kind: (topic, burst count, paced count, paced rate Hz)
    "imu": ("sensors/imu", 40000, 2000, 1000.0),
    "image": ("sensors/camera/image", 150, 100, 20.0),
}
QUICK = {"imu": (5000, 400, 1000.0), "image": (20, 20, 20.0)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_message(kind: str, stamp: int) -> m.Stamped:
    header = m.Header(stamp=stamp, frame_id="base_link")
    if kind == "imu":
        return m.Imu(header=header, angular_velocity=m.Vector3(x=0.01, y=-0.02, z=0.003),
                     linear_acceleration=m.Vector3(x=0.1, y=0.05, z=9.81))
    return m.Image(header=header, height=1024, width=1280, encoding="rgb8",
                   data=_IMAGE_BYTES)


_IMAGE_BYTES = np.random.default_rng(0).integers(0, 255, 1280 * 1024 * 3, np.uint8).tobytes()


def bus_config(endpoints: dict):
    """Direct peer link by default; ``client`` mode when going through a router."""
    cfg = load_config(env={})
    cfg.zenoh.mode = endpoints.get("mode", "peer")
    cfg.zenoh.connect = endpoints.get("connect", [])
    cfg.zenoh.listen = endpoints.get("listen", [])
    # the bench sends bursts far beyond what a vehicle's key carries: the inbox holds them all
    # (a service's default bounds, 1000 messages or 64 MB waiting per key, would drop the
    # burst's head)
    cfg.limits.inbox_messages = 1_000_000
    cfg.limits.inbox_bytes = 1 << 40
    return cfg


# --- receiver (child process) -------------------------------------------------------------

def receive(args) -> None:
    kind, mode, expected = args.kind, args.mode, args.count
    name = KINDS[kind][0]
    cfg = bus_config({"connect": [args.connect], "mode": args.zmode})
    stamps = np.zeros(expected, np.int64)
    recv = np.zeros(expected, np.int64)
    n = [0]
    done = threading.Event()

    def record(stamp: int) -> None:
        i = n[0]
        if i < expected:
            recv[i] = time.monotonic_ns()
            stamps[i] = stamp
            n[0] = i + 1
            if i + 1 == expected:
                done.set()

    with Bus(cfg, f"bench-{kind}-{mode}", stats=False) as bus:
        if mode == "typed":
            bus.subscribe(name, lambda msg: record(msg.header.stamp))
        else:
            def on_sample(sample):
                payload = sample.payload.to_bytes()
                record(int.from_bytes(payload[:8], "little"))
            bus.declare_raw_subscriber(bus.keys[name], on_sample)
        print("ready", flush=True)
        done.wait(timeout=args.timeout)
        time.sleep(0.05)
    k = n[0]
    lat = (recv[:k] - stamps[:k]) / 1e6
    span = (recv[k - 1] - recv[0]) / 1e9 if k > 1 else 0.0
    print(json.dumps({"received": k, "span_s": span,
                      "latency_ms": lat.tolist() if args.paced else []}), flush=True)


# --- sender (parent process) --------------------------------------------------------------

def send(bus: Bus, kind: str, mode: str, count: int, rate: float | None) -> None:
    name = KINDS[kind][0]
    if mode == "typed":
        pub = bus.publisher(name, block=True)
        msg = make_message(kind, 0)
    else:
        import zenoh
        import zenoh.shm
        zpub = bus.session.declare_publisher(bus.keys[name],
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        template = bytearray(encode(make_message(kind, 0)))
        pool = _raw_pool() if mode == "raw-shm" else None
    period = 1.0 / rate if rate else 0.0
    start = time.monotonic()
    for i in range(count):
        if period:
            delay = start + i * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        now = time.monotonic_ns()
        if mode == "typed":
            msg.header.stamp = now
            pub.put(msg)
        else:
            template[:8] = now.to_bytes(8, "little")  # raw: the stamp rides in the first bytes
            if pool is None:
                zpub.put(bytes(template))
            else:
                buf = pool.alloc(len(template), zenoh.shm.BlockOn(zenoh.shm.GarbageCollect()))
                buf[:] = template
                zpub.put(buf)
    if mode != "typed":
        zpub.undeclare()
    else:
        pub.undeclare()


@functools.cache
def _raw_pool():
    """One pool for the whole run: buffers still on their way die with their pool."""
    import zenoh.shm
    return zenoh.shm.ShmProvider.default_backend(64 << 20)


def run_case(bus: Bus, endpoint: str, kind: str, mode: str, count: int, rate: float | None):
    cmd = [sys.executable, "-m", "bench.bus", "--role", "receive", "--kind", kind, "--mode", mode,
           "--count", str(count), "--connect", endpoint, "--timeout", "60",
           "--zmode", bus.cfg.zenoh.mode]
    if rate:
        cmd.append("--paced")
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    try:
        assert child.stdout.readline().strip() == "ready"
        time.sleep(0.8)  # let the subscription reach the sender
        send(bus, kind, mode, count, rate)
        out, _ = child.communicate(timeout=90)
    finally:
        if child.poll() is None:
            child.kill()
    return json.loads(out.strip().splitlines()[-1])


def pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer messages (smoke run)")
    parser.add_argument("--via-router", action="store_true",
                        help="start `rca router` and connect both processes through it")
    parser.add_argument("--role", default="send", choices=["send", "receive"],
                        help=argparse.SUPPRESS)
    parser.add_argument("--kind", help=argparse.SUPPRESS)
    parser.add_argument("--mode", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--timeout", type=float, default=60, help=argparse.SUPPRESS)
    parser.add_argument("--paced", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--zmode", default="peer", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "receive":
        receive(args)
        return 0

    router = None
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    if args.via_router:
        router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                                   endpoint, "--log-level", "WARNING"])
        time.sleep(1.0)
        cfg = bus_config({"connect": [endpoint], "mode": "client"})
    else:
        cfg = bus_config({"listen": [endpoint]})
    print(f"bench/bus: two processes over {endpoint}"
          f"{' through rca router' if router else ''}, {os.cpu_count()} cores")
    results = {}
    ok = True
    try:
        with Bus(cfg, "bench-sender", stats=False) as bus:
            for kind, (_topic, burst, paced, rate) in KINDS.items():
                if args.quick:
                    burst, paced, rate = QUICK[kind]
                for mode in ("raw", "raw-shm", "typed") if kind == "image" else ("raw", "typed"):
                    thr = run_case(bus, endpoint, kind, mode, burst, None)
                    lat = run_case(bus, endpoint, kind, mode, paced, rate)
                    ok &= thr["received"] == burst and lat["received"] == paced
                    span = thr["span_s"]
                    results[(kind, mode)] = {
                        "msgs_per_s": (thr["received"] - 1) / span if span else 0.0,
                        "p50": pct(lat["latency_ms"], 50), "p99": pct(lat["latency_ms"], 99),
                        "lost": burst - thr["received"] + paced - lat["received"]}
    finally:
        if router is not None:
            router.send_signal(signal.SIGTERM)
            ok &= router.wait(timeout=5) == 0

    print(f"{'kind':<6} {'mode':<8} {'msgs/s':>10} {'p50 ms':>9} {'p99 ms':>9} {'lost':>5}")
    for (kind, mode), r in results.items():
        print(f"{kind:<6} {mode:<8} {r['msgs_per_s']:>10.0f} {r['p50']:>9.3f} {r['p99']:>9.3f} "
              f"{r['lost']:>5}")
    for kind, mode in results:
        if mode != "typed":
            raw, typed = results[(kind, mode)], results[(kind, "typed")]
            print(f"{kind} typed/{mode}: p50 {typed['p50'] / raw['p50']:.2f}x, "
                  f"p99 {typed['p99'] / raw['p99']:.2f}x; "
                  f"throughput {typed['msgs_per_s'] / raw['msgs_per_s']:.2f}x")
    print(f"targets: image typed/raw <= 1.10x p50, <= 1.30x p99; >= 20000 IMU msgs/s typed "
          f"(got {results[('imu', 'typed')]['msgs_per_s']:.0f})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
