"""Shared fixtures: loopback Zenoh endpoints, one free port per test, no multicast scouting."""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path

import pytest

from fixtures.loopback import free_port, loopback_config
from shared import messages as m
from shared.bus import Bus

__all__ = ["free_port", "loopback_config"]   # the tests take them from here

#: files of figures the tests wrote (the fault suite's), named at the end of the run
FIGURE_FILES = pytest.StashKey[set[str]]()


def pytest_configure(config):
    config.stash[FIGURE_FILES] = set()


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):      # a pytest-xdist worker tells the main one
        session.config.workeroutput["figure_files"] = sorted(session.config.stash[FIGURE_FILES])


def pytest_testnodedown(node, error):
    node.config.stash[FIGURE_FILES].update(getattr(node, "workeroutput", {}).get("figure_files", ()))


def pytest_terminal_summary(terminalreporter, config):
    for path in sorted(config.stash[FIGURE_FILES]):
        terminalreporter.write_line(f"figures: {path}")


def run_folder(tmp_path_factory) -> Path:
    """This run's temporary folder, the same for all of pytest-xdist's workers (each has
    its own below it)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if "PYTEST_XDIST_WORKER" in os.environ else base


@contextlib.contextmanager
def run_lock(tmp_path_factory, name: str):
    """Held by one worker of this run at a time: for a file they build once and share."""
    import fcntl

    with open(run_folder(tmp_path_factory) / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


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


class CountedGets:
    """A session whose queries are counted: ``empty`` is set once a query found no one."""

    def __init__(self, session):
        self._session, self.empty = session, threading.Event()

    def __getattr__(self, name):
        return getattr(self._session, name)

    def get(self, *args, **kwargs):
        replies = list(self._session.get(*args, **kwargs))
        if not replies:
            self.empty.set()
        return replies
