"""The sensor clock of one input key: what a service accepts as its time."""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger("rca.bus")


class SensorClock:
    """The newest accepted stamp of one input key of a service, and the gate on stamps far
    from it.  One clock per key: keys may lag each other (a costmap behind the state, one
    publisher's burst behind another's), a key's own stream may not jump.

    A stamp more than ``max_off`` ahead of the clock or behind it is refused: one wrongly
    stamped message must not move a service's time, or make its cores start over.  Ahead,
    the allowance grows by ``max_rate`` sensor seconds per wall second since the last
    accepted message: after a silence (the service was stopped, its sensors paused) the
    time that went by meanwhile is accepted at once.  This is the only use of the wall
    clock, and only as an allowance: what is delivered is still judged by its stamps.
    Messages off the clock that keep coming, consistent among themselves over
    ``confirm`` of their own stamps with none on the clock in between, become the new
    clock: a replay, a restarted sim (the cores then start over, ``TIME_JUMP_NS``).  A
    backlog far behind its own newest stamp is refused.
    """

    def __init__(self, max_off_s: float, confirm_s: float, max_rate: float = 10.0):
        self.max_off, self.confirm, self.max_rate = int(max_off_s * 1e9), int(confirm_s * 1e9), \
            max_rate
        self.now: int | None = None
        self._accepted_at = 0.0                      # wall (monotonic) time of the last accept
        self._off: tuple[int, int] | None = None     # first and newest stamp off the clock
        self._lock = threading.Lock()

    def accept(self, stamp: int, wall: float | None = None) -> bool:
        """Whether to deliver a message of this stamp (``wall``: its arrival, monotonic)."""
        wall = time.monotonic() if wall is None else wall
        with self._lock:
            ahead = self.max_off + int(self.max_rate * max(0.0, wall - self._accepted_at) * 1e9)
            if self.now is None or -self.max_off <= stamp - self.now <= ahead:
                self.now = stamp if self.now is None else max(self.now, stamp)
                self._off, self._accepted_at = None, wall
                return True
            run = self._off
            first = run[0] if run is not None and abs(stamp - run[1]) <= self.max_off else stamp
            self._off = (first, stamp)
            if abs(stamp - first) >= self.confirm:
                log.warning("sensor clock jumped by %+.1f s", (stamp - self.now) * 1e-9)
                self.now, self._off, self._accepted_at = stamp, None, wall
                return True
            return False
