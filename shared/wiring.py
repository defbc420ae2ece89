"""A core's declared inputs and outputs, and the two things built from them.

A core states once, as class attributes, which keys it consumes and produces::

    class EstimatorCore:
        INPUTS = {"sensors/imu": Input("on_imu"), "odom": Input("on_odom")}
        OUTPUTS = ("state", "state/spectrum", "comfort")

An input names the core method that takes the key's message; the method returns
nothing, one message or a sequence of messages, each of an output key's model
(the key table gives the model of every key).  From that declaration

- :class:`CoreNode` wires the core to the Zenoh bus: one subscription per input
  (``keep`` sheds load there), one publisher per output;
- :class:`LockStep` composes cores in one process: every message is delivered,
  depth-first, to each core that declares its key, in the order the cores were
  given.  Deterministic, no threads, no bus: the offline evaluation, ``rca sim
  --record`` and the estimation of recorded sessions run on it.

The topology is data; a node is small (the dora node hub's ``dora-node.yml``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

from shared import messages as m
from shared.keys import topic

log = logging.getLogger("rca.wiring")

#: a core whose input stamps go back by more than this starts over (a restarted sim, a
#: replay from the start, a sensor clock that was wrong): it never waits for time to catch up
TIME_JUMP_NS = 1_000_000_000
#: an asked state whose service is starting beside this one (the sim, under ``rca up``) is
#: waited for quietly this long before each failed ask is a warning
ASK_PATIENCE_S = 5.0


@dataclass(frozen=True)
class Input:
    """One consumed key: the core method that takes it, and how many waiting messages a
    node keeps (``None``: all; ``N``: the newest N, the rest dropped and counted).  The
    lock-step loop delivers every message whatever ``keep`` says.

    ``urgent``: delivered ahead of everything queued on the other inputs (the estop).
    ``ask``: a queryable that holds the key's current state (the base's latched estop):
    at start the node asks it until it answers and hands the answer to the handler;
    until then the handler has ``unknown``, the safe assumption.
    ``keyed``: the handler takes ``(key, msg)``, so one method serves several keys (the
    view's); the key is the declared one (``stats/*`` for a wildcard).
    """

    handler: str
    keep: int | None = None
    urgent: bool = False
    ask: str | None = None
    unknown: m.Message | None = None
    keyed: bool = False


@dataclass(frozen=True)
class Answer:
    """A queryable a core answers: ``ANSWERS = {key: Answer(...)}`` (or just the method's
    name, for ``Answer(name)``).  ``handler(request)`` returns the reply; it reaches the core
    through ``deliver``, as an input does.  ``prepare``: a core method run first, on a thread
    of its own and outside ``deliver``, for slow work that reads nothing the handlers change
    (loading a model); its result is the handler's second argument, ``handler(request,
    prepared)``.  ``urgent``: on the urgent dispatcher (the base's estop state), else with
    the data."""

    handler: str
    prepare: str | None = None
    urgent: bool = True


def answers(core) -> dict[str, Answer]:
    """A core's ``ANSWERS`` as :class:`Answer` s."""
    return {key: a if isinstance(a, Answer) else Answer(a)
            for key, a in getattr(core, "ANSWERS", {}).items()}


class Core(Protocol):
    """What the wiring reads of a core: its declarations (class attributes).  A core may
    also declare ``ANSWERS = {queryable key: Answer or method name}``."""

    @property
    def INPUTS(self) -> Mapping[str, Input]: ...  # noqa: N802

    @property
    def OUTPUTS(self) -> tuple[str, ...]: ...  # noqa: N802


def messages_of(result: Any) -> Sequence[m.Message]:
    """A handler's result as a sequence: ``None``, one message (or one object for the node's
    ``emit``), or an iterable of them."""
    if result is None:
        return ()
    if isinstance(result, m.Message) or not isinstance(result, Iterable):
        return (result,)
    return tuple(result)


def output_keys(cores: Iterable[Core]) -> dict[type[m.Message], str]:
    """Message model -> key over the cores' declared outputs (one key per model)."""
    keys: dict[type[m.Message], str] = {}
    for core in cores:
        for key in core.OUTPUTS:
            model = topic(key).model
            if model is None:
                raise ValueError(f"{type(core).__name__}: {key} carries no message")
            if keys.get(model, key) != key:
                raise ValueError(f"{model.__name__} is declared on both {keys[model]} and {key}")
            keys[model] = key
    return keys


def handlers(core: Core) -> dict[str, Callable[[Any], Any]]:
    """Key -> the bound core method that takes its message (with the key first, for a
    ``keyed`` input); a declaration naming no method is refused."""
    out = {}
    for key, inp in core.INPUTS.items():
        topic(key)   # a key outside the table is refused here, not at the first message
        fn = getattr(core, inp.handler, None)
        if not callable(fn):
            raise ValueError(f"{type(core).__name__}.INPUTS[{key!r}] names {inp.handler!r}, "
                             f"which is not a method")
        out[key] = partial(fn, key) if inp.keyed else fn
    return out


ANSWER_TIMEOUT = 2.0   # s a query waits for the core's turn to answer it


class CoreNode:
    """A core on the bus: each declared input subscribed, each output published.

    ``deliver(key, handler, msg)`` is how an input reaches the core, and a query of
    its ``ANSWERS`` too (the reply waits for it, ``ANSWER_TIMEOUT`` at most); the
    default calls it on the bus's dispatcher thread under one lock, so the core
    needs no locks.  A node whose core runs on a thread of its own (the sim)
    passes a function that queues the call instead.  A ``ValueError`` from a handler is the core
    refusing that input (a frame that does not fit the camera): it is counted
    per key in ``refused`` and logged at a limited rate, and serving goes on.

    What a handler returns that is not a declared output's message goes to ``emit`` (the
    ROS 2 bridge's samples for rmw_zenoh's keys); without ``emit`` it is an error.  Input
    that is not on the key table (rviz's ``/goal_pose``) reaches the core through
    :meth:`call` too, from the node's own subscription.
    """

    def __init__(self, bus, core: Core,
                 deliver: Callable[[str, Callable, Any], None] | None = None,
                 emit: Callable[[Any], None] | None = None):
        from shared.logs import RateLimitedLog

        self.bus, self.core, self._emit = bus, core, emit
        self._pubs = {model: bus.publisher(key) for model, key in output_keys([core]).items()}
        self.refused: dict[str, int] = {}
        self._errors = RateLimitedLog(log)
        self._lock = threading.Lock()     # urgent and data inputs reach the core one at a time
        self._closing = threading.Event()
        self._askers: list[threading.Thread] = []
        bus.add_counters(self.counters)
        deliver = deliver or self.call
        for key, answer in answers(core).items():
            method = getattr(core, answer.handler)
            if answer.prepare is None:
                bus.queryable(key, partial(self._answer, deliver, key, method),
                              urgent=answer.urgent)
            else:
                bus.queryable(key, partial(self._prepared, deliver, key,
                                           getattr(core, answer.prepare), method),
                              own_thread=True)
        for key, fn in handlers(core).items():
            inp = core.INPUTS[key]
            if inp.ask is not None:
                if inp.unknown is not None:
                    deliver(key, fn, inp.unknown)
                self._askers.append(threading.Thread(
                    target=self._ask, args=(inp.ask, partial(deliver, key, fn)), daemon=True,
                    name=f"rca-{bus.service}-ask"))
            bus.subscribe(key, partial(deliver, key, fn), keep=inp.keep, urgent=inp.urgent)
        for thread in self._askers:
            thread.start()

    def _ask(self, key: str, deliver: Callable[[Any], None]) -> None:
        """Ask ``key`` four times a second until it answers; hand the answer on.  For the
        first ``ASK_PATIENCE_S`` a failed ask is only noted (the answering service may be
        starting too), then each is a (rate-limited) warning."""
        from shared.bus import RequestError
        from shared.keys import request_of

        quiet_until = time.monotonic() + ASK_PATIENCE_S
        noted = False
        while not self._closing.is_set():
            try:
                reply = self.bus.request(key, request_of(key)(header=m.Header(stamp=0)),
                                         timeout=0.25)
            except (RequestError, ConnectionError) as exc:
                if time.monotonic() >= quiet_until:
                    self._errors.warning(f"ask {key}", f"{self.bus.service}: {key}: {exc}")
                elif not noted:
                    log.info("%s: %s not answered yet; asking until it is", self.bus.service,
                             key)
                    noted = True
                self._closing.wait(0.25)
                continue
            deliver(reply)
            log.info("%s: %s answered", self.bus.service, key)
            return

    @staticmethod
    def _answer(deliver: Callable[[str, Callable, Any], None], key: str,
                method: Callable[[Any], m.Message], request: m.Message) -> m.Message:
        """A query reaches the core through ``deliver``, as any input does; the reply (or
        what the core raised) comes back here."""
        done = threading.Event()
        out: list = []

        def answer(req: m.Message) -> None:
            try:
                out.append(method(req))
            except Exception as exc:   # handed to the querier: the bus replies with an error
                out.append(exc)
            done.set()

        deliver(key, answer, request)
        if not done.wait(ANSWER_TIMEOUT):
            raise TimeoutError(f"{key}: the core did not answer within {ANSWER_TIMEOUT} s")
        if isinstance(out[0], Exception):
            raise out[0]
        return out[0]

    @classmethod
    def _prepared(cls, deliver, key: str, prepare: Callable[[Any], Any],
                  method: Callable[[Any, Any], m.Message], request: m.Message) -> m.Message:
        """``prepare(request)`` here, on the queryable's own thread (what it raises is the
        error reply, and nothing reaches the core); then the handler through ``deliver``."""
        prepared = prepare(request)
        return cls._answer(deliver, key, lambda req: method(req, prepared), request)

    def call(self, key: str, handler: Callable[[Any], Any], msg: Any) -> None:
        """Hand ``msg`` to the core and publish what it returns."""
        try:
            with self._lock:
                result = handler(msg)
        except ValueError as exc:
            self.refused[key] = self.refused.get(key, 0) + 1
            self._errors.warning(key, f"{self.bus.service}: {key} refused: {exc}")
            return
        self.publish(result)

    def publish(self, result: Any) -> None:
        for msg in messages_of(result):
            pub = self._pubs.get(type(msg))
            if pub is not None:
                pub.put(msg)
            elif self._emit is not None:
                self._emit(msg)
            else:
                raise TypeError(f"{type(self.core).__name__} returned a {type(msg).__name__}, "
                                f"the message of none of its outputs")

    def counters(self) -> dict[str, int]:
        own = dict(getattr(self.core, "counters", {}))
        own.update({f"refused {key}": n for key, n in self.refused.items()})
        return own

    def close(self) -> None:
        self._closing.set()
        for thread in self._askers:
            thread.join(timeout=2.0)


class LockStep:
    """Cores composed in one process, in lock-step.

    ``publish(msg)`` hands ``msg`` to the sink, to the taps of its key and to
    every core that declares the key as an input, in the order the cores were
    given; what a core returns is published the same way before the next core
    sees ``msg`` (depth-first, as a bus with instant delivery would).  A message
    of a model no core declares as an output needs its key: ``publish(msg, key)``.
    """

    def __init__(self, cores: Sequence[Core],
                 sink: Callable[[str, m.Message], None] | None = None):
        self.cores = list(cores)
        self.keys = output_keys(self.cores)
        self.sink = sink
        self._routes: dict[str, list[Callable]] = {}
        self._taps: dict[str, list[Callable[[Any], None]]] = {}
        for core in self.cores:
            for key, fn in handlers(core).items():
                self._routes.setdefault(key, []).append(fn)
        for core in self.cores:         # an input that asks: the loop's answering core, now
            for key, fn in handlers(core).items():
                inp = core.INPUTS[key]
                if inp.ask is not None:
                    reply = self.ask(inp.ask)
                    msg = reply if reply is not None else inp.unknown
                    if msg is not None:
                        fn(msg)

    def ask(self, key: str) -> m.Message | None:
        """The reply of the loop's core that answers ``key`` (None if none does)."""
        from shared.keys import request_of

        for core in self.cores:
            answer = answers(core).get(key)
            if answer is not None:
                request = request_of(key)(header=m.Header(stamp=0))
                method = getattr(core, answer.handler)
                if answer.prepare is None:
                    return method(request)
                return method(request, getattr(core, answer.prepare)(request))
        return None

    def tap(self, key: str, fn: Callable[[Any], None]) -> None:
        """Call ``fn(msg)`` for every message on ``key`` (an observer, like ``rca echo``)."""
        topic(key)
        self._taps.setdefault(key, []).append(fn)

    def publish(self, msg: m.Message, key: str | None = None) -> None:
        if key is None:
            try:
                key = self.keys[type(msg)]
            except KeyError:
                raise ValueError(f"no core of this loop publishes {type(msg).__name__}; "
                                 f"give its key") from None
        if self.sink is not None:
            self.sink(key, msg)
        for tap in self._taps.get(key, ()):
            tap(msg)
        for handler in self._routes.get(key, ()):
            for out in messages_of(handler(msg)):
                self.publish(out)

    def step(self, source) -> None:
        """One step of a source core (``source.step()`` -> messages), each published."""
        for msg in source.step():
            self.publish(msg)
