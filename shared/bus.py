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

Its parts, each a module of its own: the session and its config
(``shared.transport``), the inboxes and dispatcher threads (``shared.dispatch``), the
counts (``shared.stats``), the sensor clock per key (``shared.sensor_clock``) and the
rate-limited log (``shared.logs``); this module puts them together with the publishers,
subscriptions, queryables and shared memory.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from shared import messages as m
from shared.codec import DecodeError, decode, encode, encode_parts
from shared.config import VehicleConfig
from shared.dispatch import Dispatcher, Inbox
from shared.keys import Keys, model_of, request_of, topic
from shared.logs import RateLimitedLog
from shared.sensor_clock import SensorClock
from shared.stats import StatsBook
from shared.transport import PRIORITY, open_session, zenoh_config

M = TypeVar("M", bound=m.Stamped)
log = logging.getLogger("rca.bus")

STATS_PERIOD_S = 1.0
KEEP_SLACK = 100        # a keep=N inbox may hold this many times limits.inbox_messages
SHM_MIN_BYTES = 64 * 1024    # payloads from this size are written into shared memory
POOL_MESSAGES = 8            # a pool holds this many of its process's first large message
RETRY_S = 0.1           # s between the queries of a request that waits for its service


class RequestError(RuntimeError):
    """A query got an error reply, or none."""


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
            payload, size = self._bus.payload(encode_parts(msg))
            self._zpub.put(payload)
        self._bus.stats.count(self.name, msgs_out=1, bytes_out=size, stamp=msg.header.stamp)

    def put_raw(self, payload: bytes, stamp: int = 0) -> None:
        """Send bytes as they are (replay of recorded messages)."""
        self._zpub.put(payload)
        self._bus.stats.count(self.name, msgs_out=1, bytes_out=len(payload), stamp=stamp or None)

    @property
    def matched(self) -> bool:
        """Whether some subscriber is known to listen on this key."""
        return self._zpub is not None and self._zpub.matching_status.matching

    def undeclare(self) -> None:
        if self._zpub is not None:
            self._zpub.undeclare()
            self._zpub = None


class Bus:
    """A Zenoh session for one service of one vehicle; use as a context manager.

    ``wait_s`` bounds how long to wait for the router (None: until ``stop`` is set).
    ``identity`` is the certificate a secure bus connects with (default: ``service``).
    A service (``stats=True``) declares ``health/<service>``, publishes its stats and
    gates each input on that key's sensor clock; a tool (``stats=False``: a monitor, ``rca
    echo``) does none of these and sees every message as it comes.  ``announce=False``
    leaves ``health/<service>`` to :meth:`announce`, for a service that is up only once its
    node has subscribed (``run_service``): what waits for it then misses none of its input.
    """

    def __init__(self, cfg: VehicleConfig, service: str, *, mode: str | None = None,
                 stats: bool = True, wait_s: float | None = 10.0,
                 stop: threading.Event | None = None, identity: str | None = None,
                 announce: bool = True):
        self.cfg, self.service = cfg, service
        self.keys = Keys(cfg.vehicle_id)
        self.stats = StatsBook(service)
        self.stats.add(self.shm_counters)
        self._errors = RateLimitedLog(log)
        self._declared: list[Any] = []
        self._publishers: list[Publisher] = []
        self._extra_dispatchers: list[Dispatcher] = []
        self._urgent_dispatcher: Dispatcher | None = None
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
        self._dispatcher = Dispatcher(f"rca-{service}-dispatch", self.stats.drop)
        self._token: Any = None
        self._stop_stats = threading.Event()
        self._stats_thread = None
        if stats:
            if announce:
                self.announce()
            self._stats_pub = self.publisher(f"stats/{service}")
            self._stats_thread = threading.Thread(target=self._stats_loop, daemon=True,
                                                  name=f"rca-{service}-stats")
            self._stats_thread.start()

    def announce(self) -> None:
        """Declare ``health/<service>``: this service is up (once; a tool declares none)."""
        if self._gate and self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.health(self.service))

    @property
    def workers(self) -> list[threading.Thread]:
        """The threads that run this bus's handlers (a service's core runs on them)."""
        return [d.thread for d in [self._dispatcher, *self._extra_dispatchers]]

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
        return pub

    def payload(self, parts: list) -> tuple[Any, int]:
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

    def _shm_pool(self, size: int) -> Any:
        """This process's shared-memory pool, made at its first large message (False: none
        could be made), to hold ``POOL_MESSAGES`` of that size (within ``[zenoh]
        shared_memory_pool``): each reader keeps a pool mapped after its process dies (zenoh
        #2787), so a process that sends nothing large makes none, and one that does makes
        one no larger than it needs.  It says once which: on, or why not (in a container,
        zenoh needs to lock the pool's pages: the IPC_LOCK capability, or a memlock limit
        above the pool)."""
        import zenoh.shm

        with self._shm_lock:
            if self._shm is None:
                want = -(-POOL_MESSAGES * size // (1 << 20)) << 20      # whole MB
                pool = min(self.cfg.zenoh.shared_memory_pool, want)
                try:
                    self._shm = zenoh.shm.ShmProvider.default_backend(pool)
                    log.info("%s: shared memory pool on (%d MB, for messages of %d kB)",
                             self.service, pool >> 20, size >> 10)
                except zenoh.ZError as exc:     # no /dev/shm, not that much of it, no mlock
                    log.warning("%s: no shared memory pool (%s): large messages go through "
                                "the socket", self.service, exc)
                    self._shm = False
            return self._shm

    def shm_counters(self) -> dict[str, int]:
        """``shm_pool``: 1 on, 0 not possible; absent until this process sends a large
        message (one that sends none needs no pool)."""
        return {} if self._shm is None else {"shm_pool": int(self._shm is not False)}

    def _shm_alloc(self, size: int) -> Any:
        import zenoh.shm

        pool = self._shm_pool(size)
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
                self.stats.count(name, decode_errors=1, msgs_in=1, bytes_in=len(payload))
                self._errors.warning(f"decode {name}", f"dropped bad message: {exc}")
                return None
            if clock is not None and not clock.accept(msg.header.stamp):
                self.stats.count(name, refused=1, msgs_in=1, bytes_in=len(payload))
                self._errors.warning(f"stamp {name}", f"refused {name} stamped "
                                     f"{(msg.header.stamp - (clock.now or 0)) * 1e-9:+.1f} s "
                                     f"off its clock")
                return None
            self.stats.count(name, msgs_in=1, bytes_in=len(payload), stamp=msg.header.stamp)
            return msg

        self._declare_subscriber(key, self._inbox(name, keep, lambda msg: self._call(
            name, handler, msg), prepare), self._urgent() if urgent else self._dispatcher)

    def subscribe_raw(self, pattern: str, handler: Callable[[str, bytes], None], *,
                      keep: int | None = None, bulk: bool = False,
                      history: bool = False) -> None:
        """Call ``handler(key, payload)`` with the exact bytes of every sample on a key
        expression (e.g. ``bus.keys.all``), without decoding; ``bulk``: samples up to
        ``[limits] max_bulk_bytes`` on keys outside the table (a ROS image), else the key's
        own limit; ``history``: also the samples a publisher with a cache put before this
        subscription (zenoh-ext's advanced subscriber, as rmw_zenoh reads a transient-local
        topic such as ``/tf_static``)."""

        def process(sample) -> None:
            payload = sample.payload.to_bytes()
            key = str(sample.key_expr)
            self.stats.count(pattern, msgs_in=1, bytes_in=len(payload))
            self._call(pattern, handler, key, payload)

        self._declare_subscriber(pattern, self._inbox(pattern, keep, process), self._dispatcher,
                                 self.cfg.limits.max_bulk_bytes if bulk else None, history)

    def _inbox(self, name: str, keep, process, prepare=None) -> Inbox:
        """A keep=N inbox holds many more waiting samples than it will process (only the
        newest N that decode): a flood of small junk must not evict a real message that
        arrived between them while a handler was busy, so there the bytes bound is the
        one that counts."""
        lim = self.cfg.limits
        count = lim.inbox_messages if keep is None else lim.inbox_messages * KEEP_SLACK
        return Inbox(name, keep, process, prepare, count, lim.inbox_bytes)

    def size_limit(self, key: str) -> int:
        """The most bytes a sample on a full key may have (``[limits]``; bulk keys more)."""
        try:
            bulk = topic(self.keys.name_of(key)).bulk
        except KeyError:
            bulk = False
        lim = self.cfg.limits
        return lim.max_bulk_bytes if bulk else lim.max_message_bytes

    def _declare_subscriber(self, key: str, inbox: Inbox, dispatcher: Dispatcher,
                            limit: int | None = None, history: bool = False) -> None:
        dispatcher.add(inbox)
        put = dispatcher.put
        fixed = limit
        if fixed is None and "*" not in key:
            fixed = self.size_limit(key)

        def on_sample(sample) -> None:     # the Zenoh callback: size check, queue, return
            size = len(sample.payload)
            limit = fixed if fixed is not None else self.size_limit(str(sample.key_expr))
            if size > limit:
                self.stats.count(inbox.name, refused=1, msgs_in=1, bytes_in=size)
                self._errors.warning(f"size {inbox.name}", f"refused {size} bytes on "
                                     f"{sample.key_expr} (limit {limit})")
                return
            put(inbox, sample, size)

        if history:
            import zenoh.ext

            self._declared.append(zenoh.ext.declare_advanced_subscriber(
                self.session, key, on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True)))
        else:
            self._declared.append(self.session.declare_subscriber(key, on_sample))

    def declare_raw_subscriber(self, key: str, callback: Callable[[Any], None]) -> None:
        """A plain zenoh subscriber on a full key (a raw sink, a probe), undeclared with the
        bus; ``callback`` runs in Zenoh's callback: it must only queue."""
        self._declared.append(self.session.declare_subscriber(key, callback))

    def waiting(self, name: str) -> int:
        """Samples waiting for the dispatchers on one key (a subscription's name)."""
        return sum(d.waiting(name) for d in [self._dispatcher, *self._extra_dispatchers])

    def _urgent(self) -> Dispatcher:
        if self._urgent_dispatcher is None:
            self._urgent_dispatcher = Dispatcher(f"rca-{self.service}-urgent", self.stats.drop)
            self._extra_dispatchers.append(self._urgent_dispatcher)
        return self._urgent_dispatcher

    def _call(self, name: str, handler: Callable, *args) -> None:
        t0 = time.perf_counter()
        failed = False
        try:
            handler(*args)
        except Exception:
            failed = True
            log.exception("handler for %s failed", name)
        self.stats.handled(time.perf_counter() - t0, failed)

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
                self.stats.count(name, msgs_in=1, bytes_in=len(payload))
                try:
                    request = decode(request_model, payload, key)
                    t0 = time.perf_counter()
                    reply = handler(request)
                    self.stats.handled(time.perf_counter() - t0, failed=False)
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
                self.stats.count(name, msgs_out=1, bytes_out=len(out))
            finally:
                query.drop()

        dispatcher = self._urgent() if urgent else self._dispatcher
        if own_thread:
            dispatcher = Dispatcher(f"rca-{self.service}-{name.replace('/', '-')}",
                                    self.stats.drop)
            self._extra_dispatchers.append(dispatcher)
        inbox = dispatcher.add(self._inbox(name, None, process))
        put, limit = dispatcher.put, self.size_limit(key)

        def on_query(query) -> None:
            size = len(query.payload) if query.payload is not None else 0
            if size > limit:
                self.stats.count(name, refused=1, msgs_in=1, bytes_in=size)
                query.drop()
                return
            put(inbox, query, size)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def request(self, name: str, request: m.Message, timeout: float = 3.0, *,
                wait_for_service: bool = False) -> Any:
        """Send a query and return the decoded reply (the key's reply model); raises
        :class:`RequestError`.  A query that finds no one answering ``name`` ends at once;
        with ``wait_for_service`` it is sent again every ``RETRY_S`` until someone answers or
        ``timeout`` has passed (a tool asking a service that is still starting, or whose
        queryable's declaration has not reached this session yet)."""
        request_model = request_of(name)
        if not isinstance(request, request_model):
            raise TypeError(f"{name} takes {request_model.__name__}, not {type(request).__name__}")
        key = self.keys[name]
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            for reply in self.session.get(key, payload=encode(request), timeout=max(left, 0.01)):
                if reply.ok is not None:
                    return decode(model_of(name), reply.ok.payload.to_bytes(), key)
                raw = reply.err.payload.to_bytes() if reply.err is not None else b""
                try:
                    err = decode(m.ErrorReply, raw, key)
                except DecodeError:
                    raise RequestError(f"{key}: error reply: {raw!r}") from None
                raise RequestError(f"{key}: {err.error}")
            if time.monotonic() >= deadline - RETRY_S / 2:
                raise RequestError(f"{key}: no reply within {timeout:g} s "
                                   "(is the service running?)")
            if not wait_for_service:
                raise RequestError(f"{key}: no service answers it (is the service running?)")
            time.sleep(RETRY_S)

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

    @property
    def sensor_now(self) -> int:
        """The newest sensor-time stamp this bus has put or taken (0: none yet): the stack's
        time, for what a bridge or a tool puts into the stack."""
        return self.stats.sensor_now

    def add_counters(self, source: Callable[[], dict[str, int]]) -> None:
        """Add a node's own counters (``source()`` -> {name: count}) to its stats."""
        self.stats.add(source)

    def snapshot(self, interval_s: float) -> m.Stats:
        return self.stats.snapshot(interval_s)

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
