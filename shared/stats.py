"""What a service counts: per key messages, bytes, drops and refusals, its handlers'
latencies and errors, its newest sensor stamp, and its own counters, as one ``Stats``."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

from shared import messages as m
from shared.keys import topic

LATENCY_SAMPLES = 4096


class KeyCounters:
    __slots__ = ("msgs_in", "msgs_out", "bytes_in", "bytes_out", "drops", "decode_errors",
                 "refused", "first_stamp", "last_stamp", "stamped")

    def __init__(self):
        self.msgs_in = self.msgs_out = self.bytes_in = self.bytes_out = 0
        self.drops = self.decode_errors = self.refused = self.stamped = 0
        self.first_stamp = self.last_stamp = 0

    def stamp(self, stamp: int) -> None:
        if self.stamped == 0:
            self.first_stamp = stamp
        self.last_stamp = stamp
        self.stamped += 1

    def freeze(self) -> m.KeyStats:
        """Totals so far, and the rate over the stamps since the last freeze."""
        span = (self.last_stamp - self.first_stamp) * 1e-9
        rate = (self.stamped - 1) / span if self.stamped > 1 and span > 0 else 0.0
        self.stamped = 0
        return m.KeyStats(msgs_in=self.msgs_in, msgs_out=self.msgs_out, bytes_in=self.bytes_in,
                          bytes_out=self.bytes_out, drops=self.drops,
                          decode_errors=self.decode_errors, refused=self.refused, rate_hz=rate)


class StatsBook:
    """The counts of one bus, kept under one lock (the dispatchers, the publishers and the
    stats thread all write or read them)."""

    def __init__(self, service: str):
        self.service = service
        self._counters: dict[str, KeyCounters] = {}
        self._lock = threading.Lock()
        self._latencies: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self._handler_errors = 0
        self._sources: list[Callable[[], dict[str, int]]] = []
        self._newest_stamp = 0

    def count(self, name: str, msgs_in=0, msgs_out=0, bytes_in=0, bytes_out=0, drops=0,
              decode_errors=0, refused=0, stamp: int | None = None) -> None:
        with self._lock:
            c = self._counters.get(name)
            if c is None:
                c = self._counters[name] = KeyCounters()
            c.msgs_in += msgs_in
            c.msgs_out += msgs_out
            c.bytes_in += bytes_in
            c.bytes_out += bytes_out
            c.drops += drops
            c.decode_errors += decode_errors
            c.refused += refused
            if stamp is not None:
                c.stamp(stamp)
                if stamp > self._newest_stamp and topic(name).sensor_time:
                    self._newest_stamp = stamp

    def drop(self, name: str) -> None:
        self.count(name, drops=1)

    def handled(self, seconds: float, failed: bool) -> None:
        """A handler ran for ``seconds``; ``failed``: it raised."""
        with self._lock:
            self._latencies.append(seconds)
            self._handler_errors += failed

    @property
    def sensor_now(self) -> int:
        with self._lock:
            return self._newest_stamp

    def add(self, source: Callable[[], dict[str, int]]) -> None:
        self._sources.append(source)

    def snapshot(self, interval_s: float) -> m.Stats:
        """Totals since the bus opened; rates and latencies since the last snapshot."""
        with self._lock:
            keys = {k: c.freeze() for k, c in self._counters.items()}
            errors, stamp = self._handler_errors, self._newest_stamp
            lat = sorted(self._latencies)
            self._latencies.clear()

        def pct(q: float) -> float | None:
            return lat[min(len(lat) - 1, int(q * len(lat)))] * 1e3 if lat else None

        return m.Stats(header=m.Header(stamp=stamp), service=self.service, interval_s=interval_s,
                       keys=keys, handler_errors=errors,
                       counters={k: v for src in self._sources for k, v in src().items()},
                       latency_p50_ms=pct(0.5), latency_p99_ms=pct(0.99))
