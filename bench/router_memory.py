"""The router's memory when a client sends what the key table does not allow.

A secure router (``rca router --certs``, its own process) and a ``viewer`` (a valid
certificate with the fewest rights: it may put only its own ``stats/viewer``).  The viewer
sends, in turn:

- ``baseline``: the same number of bytes as the flood below, in messages within the limit
  (200 kB each, on ``stats/viewer``, which the router forwards);
- ``oversized``: ``--count`` messages of ``--size-mb`` each on ``stats/viewer`` (before the
  limits, the router reassembled each whole before any rule saw it);
- ``unfinished``: a process that starts one such message and is killed halfway, leaving
  the router holding a part of it.

After each, the router's resident memory (VmRSS) and its peak (VmHWM), from /proc; the
ratio is the growth under the flood over the growth under the baseline.  With
``--with-stack`` the secure stack (``rca up --secure``, the ``walkway`` scenario: the
planner drives, no scripted route) runs on the same router meanwhile, and the chair's
speed (from the simulator's ground truth, seen as the viewer) is printed for each phase
beside its speed before the first.

    python -m bench.router_memory [--size-mb 300] [--count 3] [--with-stack]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RCA = [sys.executable, "-m", "services.cli"]


def memory_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of a process, MB."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text()
                  .splitlines() if ":" in line)
    return (int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024)


SENDER = """
import sys, time, zenoh
from shared.transport import zenoh_config
from fixtures.loopback import loopback_config
cfg = loopback_config(connect=sys.argv[1], mode="client")
cfg.zenoh.certs = sys.argv[2]
session = zenoh.open(zenoh_config(cfg, "client", "viewer"))
size, count = int(sys.argv[3]), int(sys.argv[4])
payload = bytes(size)
key = "rca/wheelchair/stats/viewer"
print("ready", flush=True)
for _ in range(count):
    try:
        session.put(key, payload)
    except zenoh.ZError as exc:
        print("refused:", exc, flush=True)
time.sleep(1.0)
print("done", flush=True)
session.close()
"""


def send(endpoint: str, certs: str, size: int, count: int, kill_after: float | None = None):
    proc = subprocess.Popen([sys.executable, "-c", SENDER, endpoint, certs, str(size),
                             str(count)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    if kill_after is not None:
        time.sleep(kill_after)
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=600)


def unfinished(endpoint: str, certs: str, size: int) -> None:
    """One put killed halfway, and a second for the router to deal with what it holds."""
    send(endpoint, certs, size, 1, kill_after=0.5)
    time.sleep(1.0)


class ChairSpeed:
    """The chair's mean speed over a phase, from the ground truth the viewer sees."""

    def __init__(self, endpoint: str, certs: str):
        from fixtures.loopback import loopback_config
        from shared.bus import Bus

        cfg = loopback_config(connect=endpoint, mode="client")
        cfg.zenoh.certs = certs
        self.bus = Bus(cfg, "bench-watch", stats=False, wait_s=20, identity="viewer")
        self.truth: list[tuple[int, float, float]] = []
        self.bus.subscribe("sim/ground_truth", lambda t: self.truth.append(
            (t.header.stamp, t.pose.position.x, t.pose.position.y)))

    def mark(self) -> int:
        return len(self.truth)

    def since(self, start: int) -> float:
        import math
        got = self.truth[start:]
        if len(got) < 2:
            return float("nan")
        dist = sum(math.dist(a[1:], b[1:]) for a, b in zip(got, got[1:]))
        return dist / ((got[-1][0] - got[0][0]) * 1e-9)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-mb", type=int, default=300)
    parser.add_argument("--count", type=int, default=3)
    parser.add_argument("--with-stack", action="store_true",
                        help="the secure stack drives on the same router meanwhile")
    args = parser.parse_args()
    from fixtures.loopback import free_port
    from shared import security

    size = args.size_mb << 20
    speeds: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp) / "certs"
        security.init_certs(certs, sim=args.with_stack)
        endpoint = f"tls/127.0.0.1:{free_port()}"
        router = subprocess.Popen(RCA + ["router", "--listen", endpoint, "--certs",
                                         str(certs / "router"), "--log-level", "ERROR"],
                                  cwd=ROOT)
        stack = watch = None
        try:
            time.sleep(2.0)
            rows = [("at rest", *memory_mb(router.pid))]
            if args.with_stack:
                stack = subprocess.Popen(RCA + ["up", "--secure", str(certs), "--router",
                                                endpoint, "--scenario", "walkway",
                                                "--backend", "geometric", "--timeout", "600"],
                                         stdout=subprocess.DEVNULL, cwd=ROOT)
                watch = ChairSpeed(endpoint, str(certs))
                while len(watch.truth) < 250:             # 5 s of driving first
                    time.sleep(0.2)
                start = watch.mark()
                time.sleep(5.0)
                speeds["before"] = watch.since(start)
            phases: list[tuple[str, Callable[[], None]]] = [("baseline", lambda: send(endpoint, str(certs), 200 << 10,
                                                size * args.count // (200 << 10))),
                      ("oversized", lambda: send(endpoint, str(certs), size, args.count)),
                      ("unfinished", partial(unfinished, endpoint, str(certs), size))]
            for name, phase in phases:
                start, t0 = (watch.mark() if watch else 0), time.monotonic()
                phase()
                rows.append((name, *memory_mb(router.pid)))
                if watch:
                    speeds[f"{name} ({time.monotonic() - t0:.0f} s)"] = watch.since(start)
            alive = router.poll() is None
        finally:
            if watch:
                watch.bus.close()
            if stack is not None:
                stack.send_signal(signal.SIGINT)
                stack.wait(timeout=60)
            router.send_signal(signal.SIGINT)
            router.wait(timeout=20)
    print(f"bench/router_memory: a viewer's {args.count} x {args.size_mb} MB on stats/viewer, "
          f"the router's max message {security.largest_message() >> 20} MB")
    rest = rows[0][1]
    for name, rss, peak in rows:
        print(f"  {name:<11} RSS {rss:7.1f} MB (+{rss - rest:6.1f})  peak {peak:7.1f} MB")
    base_growth = max(rows[1][2] - rest, 1.0)
    print(f"  peak growth, oversized over baseline: {(rows[2][2] - rest) / base_growth:.2f}x; "
          f"router alive after: {alive}")
    if speeds:
        print("  the chair's mean speed (ground truth): " +
              ", ".join(f"{k} {v:.2f} m/s" for k, v in speeds.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
