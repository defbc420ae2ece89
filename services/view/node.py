"""The Foxglove view's node (``rca view``): the core (``core.py``) on the bus, what it gives
into a Foxglove WebSocket server, and the app's goals and estops through the core back
onto the bus."""

from __future__ import annotations

import logging
import queue
import threading
import time
from functools import partial

from services.view.core import Confirm, ViewCore, Viewed
from shared import messages as m
from shared.wiring import CoreNode

log = logging.getLogger("rca.view")

CONFIRMATION = "/rca/estop/confirmation"
CONFIRM_TRIES, CONFIRM_TIMEOUT = 8, 0.25     # s per ask: the base latches as the put lands


class View:
    """The bus -> the mapping -> the server; the app's goals and estops -> the bus.  The
    bus's dispatcher only queues; one thread maps and logs (the SDK is thread-safe, but
    JPEG encoding must not hold up the bus)."""

    def __init__(self, bus, args):
        import foxglove
        from foxglove.websocket import Capability

        from services.view.mapping import FoxgloveMapping

        self.bus = bus
        self.ctx = foxglove.Context()
        self.mapping = FoxgloveMapping(self.ctx, live=True)
        self.inbox: queue.Queue = queue.Queue(maxsize=64)
        self.dropped = 0
        self._pubs = {k: bus.publisher(k) for k in ("goal", "estop")} if args.allow_publish \
            else {}
        self._client_channels: dict[int, str] = {}
        self._confirmation = foxglove.Channel(CONFIRMATION, message_encoding="json",
                                              context=self.ctx)
        self._to_confirm: queue.Queue = queue.Queue()
        self.core = ViewCore(args.camera_hz, args.state_hz)
        self.server = foxglove.start_server(
            name="rca", host=args.host, port=args.port, context=self.ctx,
            capabilities=[Capability.ClientPublish] if args.allow_publish else [],
            supported_encodings=["json"],
            server_listener=_listener(self))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rca-view-map", daemon=True)
        self._thread.start()
        self._confirmer = threading.Thread(target=self._confirm_loop, name="rca-view-confirm",
                                           daemon=True)
        self._confirmer.start()
        self.node = CoreNode(bus, self.core, emit=self._emit)
        bus.add_counters(lambda: {"dropped": self.dropped})

    @property
    def port(self) -> int:
        return self.server.port

    def _emit(self, item) -> None:
        """What the core gives, on the bus's dispatcher (or the server's thread): only
        queued here, for the mapping thread, the confirmer or the bus."""
        if isinstance(item, Viewed):
            try:
                self.inbox.put_nowait((self.bus.keys[item.key], item.msg))
            except queue.Full:
                self.dropped += 1
        elif isinstance(item, Confirm):
            self._to_confirm.put(item.sent)
        else:
            self._pubs["estop" if isinstance(item, m.EStop) else "goal"].put(item)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                key, msg = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self.mapping.add(key, msg, time.time_ns())
            except Exception:
                log.exception("view: %s could not be mapped", key)

    def from_app(self, topic: str, data: bytes) -> None:
        """Called by the server for a message the app published: through the core (which
        checks it and stamps it in the stack's sensor time), then put; a refusal is counted
        (``refused <topic>``) and logged."""
        self.node.call(topic or "(an unknown channel)", partial(self.core.from_app, topic), data)

    def _confirm_loop(self) -> None:
        """Each estop the app sent, confirmed by the base's latched state (asked here, never
        on the server's or the bus's threads)."""
        while (sent := self._to_confirm.get()) is not None:
            self._confirmation.log(self.confirmation(sent))

    def confirmation(self, sent: m.EStop) -> dict:
        """What the base says after ``sent``: asked until its latched state matches."""
        from shared.bus import RequestError

        error, reply = "", None
        for _ in range(CONFIRM_TRIES):
            try:
                reply = self.bus.request("base/estop", m.EStopQuery(
                    header=m.Header(stamp=self.bus.sensor_now)), timeout=CONFIRM_TIMEOUT)
            except (RequestError, ConnectionError, TimeoutError) as exc:
                error = str(exc)
                continue
            if reply.engaged == sent.engaged:
                break
            self._stop.wait(CONFIRM_TIMEOUT)
        if reply is None:
            return {"confirmed": False, "requested": sent.engaged, "error": error}
        return {"confirmed": reply.engaged == sent.engaged, "requested": sent.engaged,
                "engaged": reply.engaged, "reason": reply.reason, "stamp": reply.header.stamp}

    def close(self) -> None:
        self.node.close()
        self._stop.set()
        self._to_confirm.put(None)
        self._thread.join(timeout=2.0)
        self._confirmer.join(timeout=CONFIRM_TRIES * CONFIRM_TIMEOUT + 1.0)
        self.server.stop()


def _listener(view: View):
    """foxglove-sdk's ServerListener: the app's channels and their messages."""
    import foxglove

    class Listener(foxglove.ServerListener):
        def on_client_advertise(self, client, channel) -> None:
            view._client_channels[channel.id] = channel.topic

        def on_client_unadvertise(self, client, client_channel_id) -> None:
            view._client_channels.pop(client_channel_id, None)

        def on_message_data(self, client, client_channel_id, data) -> None:
            view.from_app(view._client_channels.get(client_channel_id, ""), bytes(data))

    return Listener()
