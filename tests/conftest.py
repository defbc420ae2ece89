"""Shared fixtures: loopback Zenoh endpoints, one free port per test, no multicast scouting."""

from __future__ import annotations

import socket
import time
from typing import Literal

import pytest

from shared import messages as m
from shared.bus import Bus
from shared.config import VehicleConfig, load_config


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_config(*, listen: str | None = None, connect: str | None = None,
                    vehicle: str = "wheelchair", mode: Literal["peer", "client"] = "peer"
                    ) -> VehicleConfig:
    """Peers link directly (one side listens); ``mode="client"`` goes through a router."""
    cfg = load_config(env={})
    cfg.vehicle_id = vehicle
    cfg.zenoh.mode = mode
    cfg.zenoh.listen = [listen] if listen else []
    cfg.zenoh.connect = [connect] if connect else []
    assert cfg.zenoh.multicast_scouting is False
    return cfg


def wait_until(predicate, timeout: float = 5.0, period: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return predicate()


def key_stats(bus: Bus, key: str) -> m.KeyStats:
    """``key``'s counters on ``bus`` so far; zeros before its first message, so that a
    ``wait_until`` predicate is false, not an exception, until the key is counted."""
    return bus.snapshot(1.0).keys.get(key, m.KeyStats())


def read_until(stream, text: str, limit: int = 200) -> list[str]:
    """Read lines of a child's output until one contains ``text`` (its ready line); the lines
    read.  Fails if the stream ends first."""
    lines = []
    for _ in range(limit):
        line = stream.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"no line with {text!r} in {lines!r}")


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def bus_pair(endpoint):
    """Two buses in this process: ``server`` listens on a fresh port, ``client`` connects.

    The server publishes no stats of its own, so tests read its counters with
    ``snapshot`` without racing its stats thread.
    """
    server = Bus(loopback_config(listen=endpoint), "server", stats=False)
    client = Bus(loopback_config(connect=endpoint), "client")
    try:
        assert wait_until(lambda: "client" in server.alive(timeout=0.5), 5.0)
        yield server, client
    finally:
        client.close()
        server.close()
