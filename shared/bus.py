"""The Zenoh bus: sessions from config, typed publishers, subscribers and queryables.

Threading model: Zenoh callbacks only check the size, append the sample to an
inbox and return; they never decode, block or call Zenoh.  Each :class:`Bus`
has one dispatcher thread that takes samples in arrival order, decodes them and
calls the handlers, so a node's handlers never run concurrently and its core
needs no locks; urgent keys (the estop) have a dispatcher of their own, so that
nothing queued can delay them (a node serialises the two with a lock).  An
inbox keeps every sample (``keep=None``) or the newest ``keep`` valid ones,
within the per-key bounds of ``[limits]`` (older ones are dropped and counted).
A bad payload, one over the size limit or one stamped far from the sensor clock
(:class:`SensorClock`) is counted, logged at a limited rate, and delivery
goes on.

Each bus declares a liveliness token ``health/<service>`` and publishes
:class:`~shared.messages.Stats` on ``stats/<service>`` once a second.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from shared import messages as m
from shared.codec import DecodeError, decode, encode, encode_parts
from shared.config import VehicleConfig
from shared.keys import Keys, model_of, request_of, topic

M = TypeVar("M", bound=m.Stamped)
log = logging.getLogger("rca.bus")

STATS_PERIOD_S = 1.0
KEEP_SLACK = 100        # a keep=N inbox may hold this many times limits.inbox_messages
PRIORITY = {"real_time": zenoh.Priority.REAL_TIME, "data_high": zenoh.Priority.DATA_HIGH,
            "data": zenoh.Priority.DATA}
_LATENCY_SAMPLES = 4096
SHM_MIN_BYTES = 64 * 1024    # payloads from this size are written into shared memory


class RequestError(RuntimeError):
    """A query got an error reply, or none."""


class RateLimitedLog:
    """Logs the first message of each kind, then at most one per ``period_s`` with a count."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0):
        self._logger, self._period = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, kind: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) < self._period:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        more = self._suppressed.pop(kind, 0)
        self._last[kind] = now
        self._logger.warning("%s%s", text, f" ({more} more since last report)" if more else "")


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


class _KeyCounters:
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


class _Inbox:
    """One subscription's or queryable's pending samples inside the dispatcher queue.

    Bounded twice, whatever ``keep`` says: at most ``max_messages`` and ``max_bytes``
    waiting (the oldest dropped and counted), so a flood on one key cannot exhaust the
    service.  ``prepare(sample)`` decodes and checks a sample (``None``: refused, and
    counted by it); ``process(prepared)`` hands it on.  With ``keep=N`` only the newest N
    samples that ``prepare`` accepts are processed: junk cannot push real messages out.
    """

    __slots__ = ("name", "keep", "pending", "bytes", "max_messages", "max_bytes", "prepare",
                 "process")

    def __init__(self, name: str, keep: int | None, process: Callable[[Any], None],
                 prepare: Callable[[Any], Any] | None = None, max_messages: int = 1000,
                 max_bytes: int = 1 << 26):
        if keep is not None and keep < 1:
            raise ValueError("keep must be None (keep all) or at least 1")
        self.name, self.keep, self.process = name, keep, process
        self.prepare = prepare or (lambda item: item)
        self.max_messages, self.max_bytes = max_messages, max_bytes
        self.pending: deque[list] = deque()
        self.bytes = 0


class _Dispatcher:
    """A worker thread of the bus: samples in arrival order, newest-N per inbox where asked.

    Each bus has one for its data and one for its urgent keys (the estop), so that
    nothing queued on the data keys can delay a safety message.
    """

    def __init__(self, bus: Bus, name: str = "dispatch"):
        self._bus = bus
        self._cond = threading.Condition()
        self._queue: deque[list] = deque()
        self._inboxes: list[_Inbox] = []
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=f"rca-{bus.service}-{name}",
                                        daemon=True)
        self._thread.start()

    def add(self, inbox: _Inbox) -> _Inbox:
        with self._cond:
            self._inboxes.append(inbox)
        return inbox

    def put(self, inbox: _Inbox, item: Any, size: int = 0) -> None:
        """Called from Zenoh callbacks: constant time, never blocks on work."""
        entry = [inbox, item, size, False]   # inbox, sample (None: dropped), bytes, prepared
        with self._cond:
            pending = inbox.pending
            while pending and (len(pending) >= inbox.max_messages or
                               inbox.bytes + size > inbox.max_bytes):
                old = pending.popleft()
                inbox.bytes -= old[2]
                old[1] = None           # dropped: its slot in the queue is skipped
                self._bus._count(inbox.name, drops=1)
            pending.append(entry)
            inbox.bytes += size
            self._queue.append(entry)
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
                batch, self._queue = self._queue, deque()
                newest: list[tuple[_Inbox, list[list]]] = []
                for inbox in self._inboxes:
                    if inbox.keep is not None and inbox.pending:
                        newest.append((inbox, list(inbox.pending)))
                    inbox.pending.clear()
                    inbox.bytes = 0
            for inbox, entries in newest:      # keep=N: the newest N that decode
                kept, keep = 0, inbox.keep or 0
                for entry in reversed(entries):
                    if entry[1] is None:
                        continue
                    if kept < keep:
                        entry[1], entry[3] = inbox.prepare(entry[1]), True
                        kept += entry[1] is not None
                    else:
                        entry[1] = None
                        self._bus._count(inbox.name, drops=1)
            for inbox, item, _size, prepared in batch:
                if item is not None and not prepared:
                    item = inbox.prepare(item)
                if item is not None:
                    inbox.process(item)

    def stop(self) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)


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


class Publisher(Generic[M]):
    """Typed publisher for one key; ``put`` sets ``header.seq`` and sends msgpack."""

    def __init__(self, bus: Bus, name: str, model: type[M], zpub):
        self._bus, self.name, self.model, self._zpub = bus, name, model, zpub
        self.key = bus.keys[name]
        self._seq = 0
        self._lock = threading.Lock()

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.model):
            raise TypeError(f"{self.key} carries {self.model.__name__}, not {type(msg).__name__}")
        with self._lock:
            msg.header.seq = self._seq
            self._seq += 1
            payload, size = self._bus._payload(encode_parts(msg))
            self._zpub.put(payload)
        self._bus._count(self.name, msgs_out=1, bytes_out=size, stamp=msg.header.stamp)

    def put_raw(self, payload: bytes, stamp: int = 0) -> None:
        """Send bytes as they are (replay of recorded messages)."""
        self._zpub.put(payload)
        self._bus._count(self.name, msgs_out=1, bytes_out=len(payload), stamp=stamp or None)

    @property
    def matched(self) -> bool:
        """Whether some subscriber is known to listen on this key."""
        return self._zpub is not None and self._zpub.matching_status.matching

    def undeclare(self) -> None:
        if self._zpub is not None:
            self._zpub.undeclare()
            self._zpub = None


def open_session(conf: zenoh.Config, endpoints: list[str], wait_s: float | None,
                 stop: threading.Event | None = None) -> zenoh.Session:
    """Open a session, retrying while the router is not up yet.

    ``wait_s=None`` keeps trying until ``stop`` is set (a service started
    before its router); otherwise give up after ``wait_s`` seconds.
    """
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


class Bus:
    """A Zenoh session for one service of one vehicle; use as a context manager.

    ``wait_s`` bounds how long to wait for the router (None: until ``stop`` is set).
    ``identity`` is the certificate a secure bus connects with (default: ``service``).
    A service (``stats=True``) declares ``health/<service>``, publishes its stats and
    gates each input on that key's sensor clock; a tool (``stats=False``: a monitor, ``rca
    echo``) does none of these and sees every message as it comes.
    """

    def __init__(self, cfg: VehicleConfig, service: str, *, mode: str | None = None,
                 stats: bool = True, wait_s: float | None = 10.0,
                 stop: threading.Event | None = None, identity: str | None = None):
        self.cfg, self.service = cfg, service
        self.keys = Keys(cfg.vehicle_id)
        self._counters: dict[str, _KeyCounters] = {}
        self._count_lock = threading.Lock()
        self._latencies: deque[float] = deque(maxlen=_LATENCY_SAMPLES)
        self._handler_errors = 0
        self._counter_sources: list[Callable[[], dict[str, int]]] = [self.shm_counters]
        self._newest_stamp = 0
        self._errors = RateLimitedLog(log)
        self._declared: list[Any] = []
        self._publishers: list[Publisher] = []
        self._extra_dispatchers: list[_Dispatcher] = []
        self._urgent_dispatcher: _Dispatcher | None = None
        self._gate = stats          # services gate their inputs on a clock per key
        self._shm: Any = None       # the shared-memory pool, made at the first large put
        self._shm_lock = threading.Lock()
        self._closed = False
        from shared.security import SecurityError
        try:
            conf = zenoh_config(cfg, mode, identity or service)
        except SecurityError as exc:   # a missing certificate: this process cannot connect
            raise ConnectionError(f"cannot join the secure bus: {exc}") from None
        self.session = open_session(conf, cfg.zenoh.connect, wait_s, stop)
        self._dispatcher = _Dispatcher(self)
        self._token = None
        self._stop_stats = threading.Event()
        self._stats_thread = None
        if stats:
            self._token = self.session.liveliness().declare_token(self.keys.health(service))
            self._stats_pub = self.publisher(f"stats/{service}")
            self._stats_thread = threading.Thread(target=self._stats_loop, daemon=True,
                                                  name=f"rca-{service}-stats")
            self._stats_thread.start()

    # --- publishing -----------------------------------------------------------------------

    def publisher(self, name: str, *, block: bool = False) -> Publisher:
        """Typed publisher for a key of the table.  ``block`` waits under congestion
        instead of dropping (for data that must not be lost, like a replay)."""
        t = topic(name)
        if t.kind != "pub":
            raise ValueError(f"{name} is a {t.kind} key, not a published one")
        zpub = self.session.declare_publisher(
            self.keys[name],
            encoding=zenoh.Encoding("application/msgpack").with_schema(model_of(name).__name__),
            congestion_control=zenoh.CongestionControl.BLOCK if block else
            zenoh.CongestionControl.DROP, priority=PRIORITY[t.priority])
        pub = Publisher(self, name, model_of(name), zpub)
        self._publishers.append(pub)
        if t.bulk and self.cfg.zenoh.shared_memory:
            self._shm_pool()          # made, or found impossible, now: said once, at start
        return pub

    def _payload(self, parts: list) -> tuple[Any, int]:
        """What to put for a payload in ``parts`` (``encode_parts``), and its size: a large
        one is written straight into a buffer of this process's shared-memory pool, which
        zenoh hands to subscribers on this host without a copy (and sends over the network
        to others); a small one, or one the pool has no room for, as bytes (which zenoh
        copies into shared memory of its own where it can)."""
        size = sum(len(p) for p in parts)
        if size >= SHM_MIN_BYTES and self.cfg.zenoh.shared_memory:
            buf = self._shm_alloc(size)
            if buf is not None:
                pos = 0
                for part in parts:       # the buffer takes bytes only (zenoh-python 1.10)
                    buf[pos:pos + len(part)] = part if isinstance(part, bytes) else bytes(part)
                    pos += len(part)
                return buf, size
        return b"".join(parts), size

    def _shm_pool(self) -> Any:
        """This process's shared-memory pool, made at its first bulk publisher (False: none
        could be made).  It says once which: on, or why not (in a container, zenoh needs to
        lock the pool's pages: the IPC_LOCK capability, or a memlock limit above the pool)."""
        import zenoh.shm

        with self._shm_lock:
            if self._shm is None:
                size = self.cfg.zenoh.shared_memory_pool
                try:
                    self._shm = zenoh.shm.ShmProvider.default_backend(size)
                    log.info("%s: shared memory pool on (%d MB)", self.service, size >> 20)
                except zenoh.ZError as exc:     # no /dev/shm, not that much of it, no mlock
                    log.warning("%s: no shared memory pool (%s): large messages go through "
                                "the socket", self.service, exc)
                    self._shm = False
            return self._shm

    def shm_counters(self) -> dict[str, int]:
        """``shm_pool``: 1 on, 0 not possible; absent where this process needs none."""
        return {} if self._shm is None else {"shm_pool": int(self._shm is not False)}

    def _shm_alloc(self, size: int) -> Any:
        import zenoh.shm

        pool = self._shm_pool()
        if pool is False:
            return None
        with self._shm_lock:
            try:     # buffers the subscribers have let go of are reclaimed when it is full
                return pool.alloc(size, zenoh.shm.GarbageCollect())
            except zenoh.ZError as exc:         # full: the subscribers still hold them all
                self._errors.warning("shm", f"shared memory pool: {exc}: {size} bytes go "
                                     f"as bytes")
                return None

    # --- subscribing ----------------------------------------------------------------------

    def subscribe(self, name: str, handler: Callable[[Any], None], *,
                  keep: int | None = None, urgent: bool = False) -> None:
        """Call ``handler(msg)`` on the dispatcher thread for each valid message on ``name``.

        ``keep=None`` keeps every message (within the inbox bounds of ``[limits]``);
        ``keep=N`` keeps only the newest N valid ones waiting (a busy consumer then sees
        the freshest data; drops are counted).  ``urgent`` delivers on the bus's urgent
        dispatcher, ahead of everything queued on the others (the estop).  A message over
        the key's size limit, or stamped far from the sensor clock, is refused.
        """
        model = model_of(name)
        key = self.keys[name]
        lim = self.cfg.limits
        clock = SensorClock(lim.max_stamp_offset, lim.clock_jump_confirm) \
            if self._gate and topic(name).sensor_time else None

        def prepare(sample):
            payload = sample.payload.to_bytes()
            try:
                msg = decode(model, payload, key)
            except DecodeError as exc:
                self._count(name, decode_errors=1, msgs_in=1, bytes_in=len(payload))
                self._errors.warning(f"decode {name}", f"dropped bad message: {exc}")
                return None
            if clock is not None and not clock.accept(msg.header.stamp):
                self._count(name, refused=1, msgs_in=1, bytes_in=len(payload))
                self._errors.warning(f"stamp {name}", f"refused {name} stamped "
                                     f"{(msg.header.stamp - (clock.now or 0)) * 1e-9:+.1f} s "
                                     f"off its clock")
                return None
            self._count(name, msgs_in=1, bytes_in=len(payload), stamp=msg.header.stamp)
            return msg

        self._declare_subscriber(key, self._inbox(name, keep, lambda msg: self._call(
            name, handler, msg), prepare), self._urgent() if urgent else self._dispatcher)

    def subscribe_raw(self, pattern: str, handler: Callable[[str, bytes], None], *,
                      keep: int | None = None) -> None:
        """Call ``handler(key, payload)`` with the exact bytes of every sample on a key
        expression (e.g. ``bus.keys.all``), without decoding."""

        def process(sample) -> None:
            payload = sample.payload.to_bytes()
            key = str(sample.key_expr)
            self._count(pattern, msgs_in=1, bytes_in=len(payload))
            self._call(pattern, handler, key, payload)

        self._declare_subscriber(pattern, self._inbox(pattern, keep, process), self._dispatcher)

    def _inbox(self, name: str, keep, process, prepare=None) -> _Inbox:
        """A keep=N inbox holds many more waiting samples than it will process (only the
        newest N that decode): a flood of small junk must not evict a real message that
        arrived between them while a handler was busy, so there the bytes bound is the
        one that counts."""
        lim = self.cfg.limits
        count = lim.inbox_messages if keep is None else lim.inbox_messages * KEEP_SLACK
        return _Inbox(name, keep, process, prepare, count, lim.inbox_bytes)

    def size_limit(self, key: str) -> int:
        """The most bytes a sample on a full key may have (``[limits]``; bulk keys more)."""
        try:
            bulk = topic(self.keys.name_of(key)).bulk
        except KeyError:
            bulk = False
        lim = self.cfg.limits
        return lim.max_bulk_bytes if bulk else lim.max_message_bytes

    def _declare_subscriber(self, key: str, inbox: _Inbox, dispatcher: _Dispatcher) -> None:
        dispatcher.add(inbox)
        put = dispatcher.put
        fixed = None if "*" in key else self.size_limit(key)

        def on_sample(sample) -> None:     # the Zenoh callback: size check, queue, return
            size = len(sample.payload)
            limit = fixed if fixed is not None else self.size_limit(str(sample.key_expr))
            if size > limit:
                self._count(inbox.name, refused=1, msgs_in=1, bytes_in=size)
                self._errors.warning(f"size {inbox.name}", f"refused {size} bytes on "
                                     f"{sample.key_expr} (limit {limit})")
                return
            put(inbox, sample, size)

        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def waiting(self, name: str) -> int:
        """Samples waiting for the dispatchers on one key (a subscription's name)."""
        return sum(len(i.pending) for d in [self._dispatcher, *self._extra_dispatchers]
                   for i in d._inboxes if i.name == name)

    def _urgent(self) -> _Dispatcher:
        if self._urgent_dispatcher is None:
            self._urgent_dispatcher = _Dispatcher(self, "urgent")
            self._extra_dispatchers.append(self._urgent_dispatcher)
        return self._urgent_dispatcher

    def _call(self, name: str, handler: Callable, *args) -> None:
        t0 = time.perf_counter()
        try:
            handler(*args)
        except Exception:
            with self._count_lock:
                self._handler_errors += 1
            log.exception("handler for %s failed", name)
        self._record_latency(time.perf_counter() - t0)

    def _record_latency(self, seconds: float) -> None:
        with self._count_lock:
            self._latencies.append(seconds)

    # --- queries --------------------------------------------------------------------------

    def queryable(self, name: str, handler: Callable[[Any], m.Message], *,
                  own_thread: bool = False, urgent: bool = False) -> None:
        """Answer queries on ``name``: ``handler(request) -> reply`` on the dispatcher thread,
        or with ``own_thread`` on a thread of its own (a slow request, like loading a model,
        then never holds up the data), or with ``urgent`` on the urgent dispatcher.

        A bad request, or a handler that raises, gets an error reply
        (:class:`~shared.messages.ErrorReply`) and the queryable keeps serving.
        """
        t = topic(name)
        if t.kind != "query":
            raise ValueError(f"{name} is a {t.kind} key, not a queryable")
        key = self.keys[name]
        request_model, reply_model = request_of(name), model_of(name)

        def process(query) -> None:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                self._count(name, msgs_in=1, bytes_in=len(payload))
                try:
                    request = decode(request_model, payload, key)
                    t0 = time.perf_counter()
                    reply = handler(request)
                    self._record_latency(time.perf_counter() - t0)
                    if not isinstance(reply, reply_model):
                        raise TypeError(f"handler returned {type(reply).__name__}, "
                                        f"not {reply_model.__name__}")
                    out = encode(reply)
                    query.reply(key, out)
                except Exception as exc:  # every failure becomes an error reply
                    if not isinstance(exc, (DecodeError, ValueError)):
                        log.exception("query handler for %s failed", name)
                    out = encode(m.ErrorReply(key=key, error=str(exc)))
                    query.reply_err(out)
                self._count(name, msgs_out=1, bytes_out=len(out))
            finally:
                query.drop()

        dispatcher = self._urgent() if urgent else self._dispatcher
        if own_thread:
            dispatcher = _Dispatcher(self, name.replace("/", "-"))
            self._extra_dispatchers.append(dispatcher)
        inbox = dispatcher.add(self._inbox(name, None, process))
        put, limit = dispatcher.put, self.size_limit(key)

        def on_query(query) -> None:
            size = len(query.payload) if query.payload is not None else 0
            if size > limit:
                self._count(name, refused=1, msgs_in=1, bytes_in=size)
                query.drop()
                return
            put(inbox, query, size)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def request(self, name: str, request: m.Message, timeout: float = 3.0) -> Any:
        """Send a query and return the decoded reply (the key's reply model); raises
        :class:`RequestError`."""
        request_model = request_of(name)
        if not isinstance(request, request_model):
            raise TypeError(f"{name} takes {request_model.__name__}, not {type(request).__name__}")
        key = self.keys[name]
        for reply in self.session.get(key, payload=encode(request), timeout=timeout):
            if reply.ok is not None:
                return decode(model_of(name), reply.ok.payload.to_bytes(), key)
            raw = reply.err.payload.to_bytes() if reply.err is not None else b""
            try:
                err = decode(m.ErrorReply, raw, key)
            except DecodeError:
                raise RequestError(f"{key}: error reply: {raw!r}") from None
            raise RequestError(f"{key}: {err.error}")
        raise RequestError(f"{key}: no reply within {timeout:g} s (is the service running?)")

    # --- liveliness -----------------------------------------------------------------------

    def alive(self, timeout: float = 1.0) -> list[str]:
        """Names of the services whose liveliness token is up."""
        prefix = f"{self.keys.prefix}/health/"
        names = set()
        for reply in self.session.liveliness().get(prefix + "*", timeout=timeout):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix):])
        return sorted(names)

    # --- stats ----------------------------------------------------------------------------

    def _count(self, name: str, msgs_in=0, msgs_out=0, bytes_in=0, bytes_out=0, drops=0,
               decode_errors=0, refused=0, stamp: int | None = None) -> None:
        with self._count_lock:
            c = self._counters.get(name)
            if c is None:
                c = self._counters[name] = _KeyCounters()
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

    @property
    def sensor_now(self) -> int:
        """The newest sensor-time stamp this bus has put or taken (0: none yet): the stack's
        time, for what a bridge or a tool puts into the stack."""
        with self._count_lock:
            return self._newest_stamp

    def add_counters(self, source: Callable[[], dict[str, int]]) -> None:
        """Add a node's own counters (``source()`` -> {name: count}) to its stats."""
        self._counter_sources.append(source)

    def snapshot(self, interval_s: float) -> m.Stats:
        """Totals since the bus opened; rates and latencies since the last snapshot."""
        with self._count_lock:
            keys = {k: c.freeze() for k, c in self._counters.items()}
            errors, stamp = self._handler_errors, self._newest_stamp
            lat = sorted(self._latencies)
            self._latencies.clear()

        def pct(q: float) -> float | None:
            return lat[min(len(lat) - 1, int(q * len(lat)))] * 1e3 if lat else None

        return m.Stats(header=m.Header(stamp=stamp), service=self.service, interval_s=interval_s,
                       keys=keys, handler_errors=errors,
                       counters={k: v for src in self._counter_sources for k, v in src().items()},
                       latency_p50_ms=pct(0.5), latency_p99_ms=pct(0.99))

    def _stats_loop(self) -> None:
        last = time.monotonic()
        while not self._stop_stats.wait(STATS_PERIOD_S):
            now = time.monotonic()
            stats = self.snapshot(now - last)
            last = now
            try:
                self._stats_pub.put(stats)
            except Exception as exc:  # a closing session must not kill the thread loudly
                log.debug("stats publish failed: %s", exc)

    # --- lifetime -------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop_stats.set()
        if self._stats_thread is not None:
            self._stats_thread.join(timeout=2.0)
        for entity in self._declared:
            entity.undeclare()
        for dispatcher in [self._dispatcher, *self._extra_dispatchers]:
            dispatcher.stop()
        for pub in self._publishers:
            pub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
