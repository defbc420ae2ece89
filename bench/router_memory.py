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
ratio is the growth under the flood over the growth under the baseline.

    python -m bench.router_memory [--size-mb 300] [--count 3]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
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
from tests.conftest import loopback_config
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-mb", type=int, default=300)
    parser.add_argument("--count", type=int, default=3)
    args = parser.parse_args()
    from shared import security
    from tests.conftest import free_port

    size = args.size_mb << 20
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp) / "certs"
        security.init_certs(certs)
        endpoint = f"tls/127.0.0.1:{free_port()}"
        router = subprocess.Popen(RCA + ["router", "--listen", endpoint, "--certs",
                                         str(certs / "router"), "--log-level", "ERROR"],
                                  cwd=ROOT)
        try:
            time.sleep(2.0)
            rows = [("at rest", *memory_mb(router.pid))]
            send(endpoint, str(certs), 200 << 10, size * args.count // (200 << 10))
            rows.append(("baseline", *memory_mb(router.pid)))
            send(endpoint, str(certs), size, args.count)
            rows.append(("oversized", *memory_mb(router.pid)))
            send(endpoint, str(certs), size, 1, kill_after=0.5)
            time.sleep(1.0)
            rows.append(("unfinished", *memory_mb(router.pid)))
            alive = router.poll() is None
        finally:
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
