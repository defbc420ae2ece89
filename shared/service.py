"""The service runner behind every ``rca <service>``: config, bus, signals, clean exit.

A node is any object built from ``(bus, cfg)`` that declares its publishers and
subscriptions in its constructor and has ``close()``.  SIGINT and SIGTERM stop
the service: the node is closed, the bus undeclares everything and closes its
session, and the process exits 0.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any, Protocol

from shared.bus import Bus
from shared.config import ConfigError, VehicleConfig, load_config

log = logging.getLogger("rca")


class Node(Protocol):
    def close(self) -> None: ...


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every command that talks to the bus takes."""
    g = parser.add_argument_group("bus")
    g.add_argument("--config", help="vehicle config TOML (default: $RCA_CONFIG, else built-in)")
    g.add_argument("--vehicle", help="vehicle id (overrides the config)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, repeatable (default tcp/127.0.0.1:7447)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, repeatable")
    g.add_argument("--certs", metavar="DIR", help="certificate directory (rca certs init): "
                   "connect over mTLS (default: $RCA_ZENOH_CERTS)")
    g.add_argument("--identity", help="the certificate to connect with (default: the command's)")
    g.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def config_from_args(args: argparse.Namespace) -> VehicleConfig:
    """The config file and environment, then the command-line flags on top."""
    cfg = load_config(args.config)
    if args.vehicle:
        cfg = cfg.model_copy(update={"vehicle_id": args.vehicle})
        VehicleConfig.model_validate(cfg.model_dump())  # re-check the id
    if args.connect is not None:
        cfg.zenoh.connect = args.connect
    if args.listen is not None:
        cfg.zenoh.listen = args.listen
    if getattr(args, "certs", None):
        cfg.zenoh.certs = args.certs
    if getattr(args, "identity", None):
        cfg.zenoh.identity = args.identity
    return cfg


def tool_config(args: argparse.Namespace, prog: str) -> VehicleConfig:
    """Logging and the config for a command-line tool; a bad config exits 2 with its reason."""
    setup_logging(args.log_level)
    try:
        return config_from_args(args)
    except (ConfigError, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def ask(args: argparse.Namespace, prog: str, key: str, request, *, timeout: float = 10.0,
        identity: str = "operator"):
    """One query from a command-line tool (``prog``, e.g. "rca adapt") as ``identity``: the
    reply, or None after saying why there is none.  A service still starting (``rca adapt
    status`` right after ``rca up --adapt``) is waited for, up to ``timeout``."""
    from shared.bus import Bus, RequestError

    cfg = tool_config(args, prog)
    try:
        with Bus(cfg, f"{prog.split()[1]}-cli", stats=False, wait_s=3.0,
                 identity=identity) as bus:
            return bus.request(key, request, timeout=timeout, wait_for_service=True)
    except (ConnectionError, RequestError) as exc:
        print(f"{prog}: {exc}")
        return None


def setup_logging(level: str) -> None:
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def stop_on_signal(stop: threading.Event, service: str) -> Callable[[int, Any], None]:
    """A signal handler that sets ``stop``.  The handler runs on the main thread, which may be
    inside ``stop.wait()`` holding the event's lock at that moment; ``set()`` there would
    wait for that lock forever (a service that never exits on SIGTERM), so a short-lived
    thread sets it once the lock is free."""

    def set_stop(signum: int) -> None:
        log.info("%s: %s, shutting down", service, signal.Signals(signum).name)
        stop.set()

    def on_signal(signum: int, _frame: Any) -> None:
        threading.Thread(target=set_stop, args=(signum,), name="rca-signal", daemon=True).start()

    return on_signal


def run_service(service: str, make_node: Callable[[Bus, VehicleConfig], Node | None],
                args: argparse.Namespace, *, mode: str | None = None,
                default_listen: list[str] | None = None) -> int:
    """Open the bus, build the node, serve until SIGINT/SIGTERM, close everything.  The
    service is announced up (``health/<service>``) once its node is built and subscribed,
    so what waits for it (``rca up`` before it starts the sim) misses none of its input.
    On the secure bus it connects with its manifest's certificate (``rca camera`` as
    ``drivers``), else its name's."""
    setup_logging(args.log_level)
    from shared.manifest import services
    identity = next((s.certificate for s in services() if s.name == service), None)
    try:
        cfg = config_from_args(args)
        if default_listen and not cfg.zenoh.listen:
            cfg.zenoh.listen = list(default_listen)
        if cfg.zenoh.certs:
            from shared.security import identity_files
            identity_files(cfg.zenoh.certs, cfg.zenoh.identity or identity or service,
                           cfg.vehicle_id)
    except (ConfigError, ValueError) as exc:
        log.error("refusing to start %s: %s", service, exc)
        return 2
    stop = threading.Event()
    previous = {s: signal.signal(s, stop_on_signal(stop, service))
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Bus(cfg, service, mode=mode, wait_s=None, stop=stop, announce=False,
                 identity=identity) as bus:
            try:
                node = make_node(bus, cfg)
            except ValueError as exc:    # a bad config section or model (ConfigError too)
                log.error("refusing to start %s: %s", service, exc)
                return 2
            bus.announce()
            log.info("%s up: vehicle %s, %s %s", service, cfg.vehicle_id, mode or cfg.zenoh.mode,
                     cfg.zenoh.listen or cfg.zenoh.connect)
            try:
                while not stop.wait(0.1):
                    if getattr(node, "done", False):   # a node that finishes by itself
                        break
            finally:
                if node is not None:
                    node.close()
    except ConnectionError as exc:
        if stop.is_set():  # stopped while waiting for the router: a clean exit
            return 0
        log.error("%s: %s", service, exc)
        return 1
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    log.info("%s stopped", service)
    return 0
