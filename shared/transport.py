"""Zenoh sessions from the vehicle config: the mode, the endpoints, the message limits of the
key table, TLS and the access rules of the secure bus, and the retrying open."""

from __future__ import annotations

import json
import logging
import threading
import time

import zenoh

from shared.config import VehicleConfig

log = logging.getLogger("rca.bus")

PRIORITY = {"real_time": zenoh.Priority.REAL_TIME, "data_high": zenoh.Priority.DATA_HIGH,
            "data": zenoh.Priority.DATA}


# Each session's send queue per link, in batches of up to 64 kB, per priority (zenoh's
# default: 2 each).  Samples put with congestion control DROP (all but a replay's) are dropped
# after 1 ms of a full queue, by the publisher or by the router for one client alone, and
# nobody counts them: a process kept off the CPU for a moment by the others (the machine's
# 2 cores, an evaluation beside) made the recorder lose a costmap now and then
# (docs/reliability.md, "A reader that stalls").
TX_QUEUES = {"control": 2, "real_time": 2, "interactive_high": 2, "interactive_low": 2,
             "data_high": 16, "data": 16, "data_low": 2, "background": 2}


def zenoh_config(cfg: VehicleConfig, mode: str | None = None,
                 identity: str | None = None) -> zenoh.Config:
    """The session config; with ``[zenoh] certs`` every link is TLS with ``identity``'s
    certificate, and a router requires client certificates and applies the access rules."""
    from shared import security

    z = cfg.zenoh
    mode = mode or z.mode
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([] if mode == "router" else z.connect))
    conf.insert_json5("listen/endpoints", json.dumps(z.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(z.shared_memory))
    conf.insert_json5("transport/link/tx/queue/size", json.dumps(TX_QUEUES))
    # only the payloads the bus writes into its own pool go through shared memory (Bus.payload,
    # SHM_MIN_BYTES): zenoh's own copy of every message over 3 kB into a 16 MB pool per
    # process stays mapped in each reader after that process dies (docs/reliability.md)
    conf.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
    # nobody reassembles a message larger than the key table allows; a router forwards
    # nothing large on the small keys (docs/reliability.md)
    conf.insert_json5("transport/link/rx/max_message_size",
                      json.dumps(security.largest_message(cfg.limits)))
    if mode == "router":
        conf.insert_json5("low_pass_filter", json.dumps(security.low_pass_filter(cfg.limits)))
    if z.certs:
        if mode == "router":
            conf.insert_json5("transport/link/tls", json.dumps(security.router_tls(z.certs)))
            names = security.router_names(z.certs) or None    # None: no registry, defaults
            vehicles = sorted(names) if names else [cfg.vehicle_id]
            conf.insert_json5("access_control", json.dumps(
                security.acl(vehicles, security.ros_domain(), names)))
        else:
            who = z.identity or identity
            if who is None:
                raise security.SecurityError("a secure bus needs an identity ([zenoh] identity)")
            conf.insert_json5("transport/link/tls",
                              json.dumps(security.client_tls(z.certs, who, cfg.vehicle_id)))
    return conf


def open_session(conf: zenoh.Config, endpoints: list[str], wait_s: float | None,
                 stop: threading.Event | None = None) -> zenoh.Session:
    """Open a session, retrying while the router is not up yet.

    ``wait_s=None`` keeps trying until ``stop`` is set (a service started
    before its router); otherwise give up after ``wait_s`` seconds.
    """
    from shared.capabilities import ipc_lock

    ipc_lock()            # zenoh's shared-memory pages may be locked, where it is permitted
    deadline = None if wait_s is None else time.monotonic() + wait_s
    warned = False
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if (deadline is not None and time.monotonic() >= deadline) or (stop and stop.is_set()):
                raise ConnectionError(f"cannot reach the Zenoh router at {', '.join(endpoints)}: "
                                      f"{str(exc).split(' at ')[0].strip()} (is `rca router` or zenohd "
                                      f"running?)") from None
            if not warned:
                log.warning("waiting for the Zenoh router at %s", ", ".join(endpoints))
                warned = True
            (stop or threading.Event()).wait(0.5)
