"""The Foxglove view's node (``rca view``): the bus into a Foxglove WebSocket server, and the
app's goals and estops back onto the bus."""

from __future__ import annotations

import json
import logging
import queue
import threading
import time

from services.view.service import VIEWED
from shared import messages as m

log = logging.getLogger("rca.view")

CLIENT_TOPICS = ("/rca/goal", "/rca/estop")
CONFIRMATION = "/rca/estop/confirmation"
CONFIRM_TRIES, CONFIRM_TIMEOUT = 8, 0.25     # s per ask: the base latches as the put lands


class Decimator:
    """At most ``hz`` messages a second per key, by sensor time."""

    def __init__(self, hz: float | None):
        self.period = int(1e9 / hz) if hz else 0
        self.next: dict[str, int] = {}

    def due(self, key: str, stamp: int) -> bool:
        if not self.period:
            return True
        if stamp < self.next.get(key, -1):
            return False
        self.next[key] = stamp + self.period
        return True


def client_message(topic: str, data: bytes, stamp: int) -> tuple[str, m.Message]:
    """A message the app published, as the key and message it means (ValueError if not)."""
    try:
        body = json.loads(data)
    except ValueError as exc:
        raise ValueError(f"{topic}: not JSON: {exc}") from None
    if not isinstance(body, dict):
        raise ValueError(f"{topic}: a JSON object, please")
    header = m.Header(stamp=stamp, frame_id="odom")
    if topic == "/rca/estop":
        return "estop", m.EStop(header=header, engaged=bool(body.get("engaged", True)),
                                reason=str(body.get("reason", "from Foxglove")))
    if topic == "/rca/goal":
        if "heading" in body:
            return "goal", m.Goal(header=header, heading=float(body["heading"]))
        if body.get("cancel"):
            return "goal", m.Goal(header=header)
        return "goal", m.Goal(header=header, point=m.Point2D(x=float(body["x"]),
                                                             y=float(body["y"])),
                              tolerance=float(body.get("tolerance", 0.3)))
    raise ValueError(f"{topic}: not a topic the app may publish on")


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
        self.dropped = self.refused = 0
        self._pubs = {k: bus.publisher(k) for k in ("goal", "estop")}
        self._limits = {"camera_hz": Decimator(args.camera_hz),
                        "state_hz": Decimator(args.state_hz), None: Decimator(None)}
        self._client_channels: dict[int, str] = {}
        self._confirmation = foxglove.Channel(CONFIRMATION, message_encoding="json",
                                              context=self.ctx)
        self._to_confirm: queue.Queue = queue.Queue()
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
        for key, limit in VIEWED.items():
            keep = 1 if limit == "camera_hz" else None
            bus.subscribe(key, lambda msg, key=key, limit=limit: self._on(key, limit, msg),
                          keep=keep)
        bus.add_counters(lambda: {"dropped": self.dropped, "refused_from_app": self.refused})

    @property
    def port(self) -> int:
        return self.server.port

    def _on(self, key: str, limit, msg: m.Stamped) -> None:
        name = key if "*" not in key else f"stats/{getattr(msg, 'service', '')}"
        if not self._limits[limit].due(name, msg.header.stamp):
            return
        try:
            self.inbox.put_nowait((self.bus.keys[name], msg))
        except queue.Full:
            self.dropped += 1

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
        """Called by the server for a message the app published: checked, stamped in the
        stack's sensor time (the newest stamp the view has seen), then put."""
        try:
            now = self.bus.sensor_now
            if not now:
                raise ValueError(f"{topic}: no sensor time seen yet, nothing to stamp it with")
            key, msg = client_message(topic, data, now)
        except (ValueError, KeyError, TypeError) as exc:
            self.refused += 1
            log.warning("view: refused from the app: %s", exc)
            return
        self._pubs[key].put(msg)
        if key == "estop":
            self._to_confirm.put(msg)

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
