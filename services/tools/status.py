"""``rca status``: liveliness, rates and backend of a running stack, from another terminal.

Listens for ``--wait`` seconds to the services' ``stats/*`` (once a second each),
asks for their liveliness tokens and the terrain's backend (as the operator: only
it may ask), and prints one row per service with its health: up, DOWN, or
DEGRADED when its main output rate drops or its inputs stop advancing.  Errors
count handler errors, bad payloads and refused ones (too large, stamped far
ahead); below the table the rate of each key each service publishes (``drivers out:
odom 50.0 Hz, sensors/imu 200.0 Hz``) and each service's refusals, by name (``drivers:
refused /imu/data 3, rate off /imu/data 1``).  Exit status 1 when no service answers.
"""

from __future__ import annotations

import argparse
import time

from shared import messages as m
from shared.service import add_bus_arguments, tool_config

#: the counters that name bad input a service refused or a stream it judged off
COMPLAINTS = ("refused ", "rate off ", "gravity_off_z")


def complaints(stats: m.Stats | None) -> str:
    """What a service refused or found wrong, by name (``refused /imu/data 3, rate off
    /imu/data 1``), from its stats' counters; "" when nothing."""
    if stats is None:
        return ""
    return ", ".join(f"{k} {n}" for k, n in sorted(stats.counters.items())
                     if n and k.startswith(COMPLAINTS))


def rates_out(stats: m.Stats | None) -> str:
    """The rate of each key a service publishes, from its stamps (``sensors/imu 200.0 Hz,
    odom 50.0 Hz``): what a driver is receiving; "" when nothing."""
    if stats is None:
        return ""
    return ", ".join(f"{k} {ks.rate_hz:.1f} Hz" for k, ks in sorted(stats.keys.items())
                     if ks.msgs_out and ks.rate_hz > 0)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wait", type=float, default=2.5, help="seconds to listen")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.recorder.core import disk_note
    from services.up.monitor import SERVICES, StackMonitor
    from shared.bus import Bus, RequestError
    from shared.manifest import services

    cfg = tool_config(args, "rca status")
    monitor = StackMonitor()
    try:
        with Bus(cfg, "status-cli", stats=False, wait_s=3.0, identity="operator") as bus:
            def counted(name: str):
                return lambda msg: monitor.on(msg, name)

            for spec in services():
                name = f"stats/{spec.name}"
                bus.subscribe(name, counted(name))
            bus.subscribe("terrain/costmap", monitor.on, keep=1)
            time.sleep(args.wait)
            alive = set(bus.alive(1.0))
            try:
                backend = bus.request("terrain/backend",
                                      m.BackendRequest(header=m.Header(stamp=0)), timeout=2.0)
            except RequestError:
                backend = None
    except ConnectionError as exc:
        print(f"rca status: {exc}")
        return 1
    names = sorted(set(SERVICES) | alive | set(monitor.stats))
    print(f"{'service':<11} {'alive':<6} {'main key':<18} {'rate Hz':>8} {'p50 ms':>7} "
          f"{'p99 ms':>7} {'errors':>6} {'shm':>4}  health")
    for name in names:
        st = monitor.stats.get(name)
        key = monitor.main_key(name) or ""
        rate = monitor.rate(name)
        p50 = f"{st.latency_p50_ms:.1f}" if st and st.latency_p50_ms is not None else "-"
        p99 = f"{st.latency_p99_ms:.1f}" if st and st.latency_p99_ms is not None else "-"
        errors = st.handler_errors + sum(k.decode_errors + k.refused for k in st.keys.values()) \
            if st else 0
        pool = st.counters.get("shm_pool") if st else None     # its shared-memory pool
        shm = "-" if pool is None else "on" if pool else "OFF"
        print(f"{name:<11} {'yes' if name in alive else 'no':<6} {key:<18} "
              f"{f'{rate:.1f}' if rate else '-':>8} {p50:>7} {p99:>7} {errors:>6} {shm:>4}  "
              f"{monitor.health(name, alive)}")
    for name in names:
        out = rates_out(monitor.stats.get(name))
        if out:
            print(f"{name} out: {out}")
    for name in names:
        said = complaints(monitor.stats.get(name))
        if said:
            print(f"{name}: {said}")
    recorder = monitor.stats.get("recorder")
    if recorder is not None and (disk := disk_note(recorder.counters)):
        print(f"recorder disk: {disk}")
    if backend is not None:
        models = ", ".join(f"{k} {v}" for k, v in backend.model_ids.items())
        print(f"terrain backend: {backend.current} (available: {', '.join(backend.available)})"
              + (f"; models: {models}" if models else ""))
    return 0 if alive else 1
