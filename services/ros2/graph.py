"""One ROS 2 node on rmw_zenoh's wire, from a bus's Zenoh session: its liveliness tokens (so
``ros2 node list`` and ``ros2 topic list`` see it), its publishers with rmw_zenoh's sample
attachment, and its subscriptions' samples handed to the bus's dispatcher (never handled in
a Zenoh callback).  The keys and tokens are ``bridge.py``'s."""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable

from services.ros2 import bridge as b


def add_domain_argument(parser: argparse.ArgumentParser, what: str = "") -> None:
    """``--domain``: the ROS domain (default ``$ROS_DOMAIN_ID``, else 0)."""
    from shared.security import ros_domain

    parser.add_argument("--domain", type=int, default=ros_domain(),
                        help=f"{what}ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 0)")


class RosGraph:
    def __init__(self, bus, domain: int, node: str, humble: bool = False):
        self.bus, self.domain, self.node, self.humble = bus, domain, node, humble
        session = bus.session
        self.zid = str(session.info.zid())
        self._tokens = [session.liveliness().declare_token(b.node_token(domain, self.zid, 0, node))]
        self._pubs: dict[str, tuple] = {}
        self._entity = 0
        self._seq = 0
        self._lock = threading.Lock()

    def _endpoint(self, topic: str, rostype: str, kind: str) -> int:
        self._entity += 1
        ep = b.Endpoint(topic, rostype, kind, self._entity)
        self._tokens.append(self.bus.session.liveliness().declare_token(
            b.endpoint_token(self.domain, self.zid, 0, self.node, ep, self.humble)))
        return self._entity

    def advertise(self, topic: str, rostype: str, latched: bool = False) -> None:
        """A publisher of ``topic`` (once per topic); ``latched``: transient local, as
        rmw_zenoh makes one (zenoh-ext's advanced publisher, its last sample cached for a
        subscriber that comes later: ``/tf_static``)."""
        if topic in self._pubs:
            return
        entity = self._endpoint(topic, rostype, "MP")
        gid = self.zid.encode()[:8].ljust(8, b"0") + entity.to_bytes(8, "little")
        key = b.topic_key(self.domain, topic, rostype, humble=self.humble)
        if latched:
            import zenoh.ext

            zpub = zenoh.ext.declare_advanced_publisher(
                self.bus.session, key, cache=zenoh.ext.CacheConfig(max_samples=1),
                sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None,
                                                                    sporadic_heartbeat=None),
                publisher_detection=True)
        else:
            zpub = self.bus.session.declare_publisher(key)
        self._pubs[topic] = (zpub, gid, rostype)

    def put(self, topic: str, msg, stamp: int) -> None:
        """Serialise ``msg`` (a rosbags message of the topic's type) and put it."""
        zpub, gid, rostype = self._pubs[topic]
        self.put_cdr(topic, b.serialize(msg, rostype), stamp)

    def put_cdr(self, topic: str, payload: bytes, stamp: int) -> None:
        zpub, gid, _ = self._pubs[topic]
        with self._lock:
            self._seq += 1
            seq = self._seq
        zpub.put(payload, attachment=b.attachment(seq, stamp, gid))

    def subscribe(self, topic: str, rostype: str, handler: Callable[[bytes], None], *,
                  keep: int | None = None, bulk: bool = False, latched: bool = False) -> None:
        """``handler(payload)`` on the bus's dispatcher for every sample of ``topic`` (any
        type hash: Humble's too); ``latched``: also what a transient-local publisher put
        before (its cache)."""
        self._endpoint(topic, rostype, "MS")
        self.bus.subscribe_raw(b.topic_key(self.domain, topic, rostype, hashed=False),
                               lambda _key, payload: handler(payload), keep=keep, bulk=bulk,
                               history=latched)

    def close(self) -> None:
        for token in self._tokens:
            token.undeclare()
        for zpub, _gid, _t in self._pubs.values():
            zpub.undeclare()
        self._tokens, self._pubs = [], {}
