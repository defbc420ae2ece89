"""The Foxglove view's core: which messages go to the app, at what rate, and what the app
may put back.  Pure (no Zenoh, no server): the node (``node.py``) hands the :class:`Viewed`
records to the Foxglove mapping and the app's messages to :meth:`ViewCore.from_app`."""

from __future__ import annotations

import json
from dataclasses import dataclass

from shared import messages as m
from shared.wiring import Input

#: the keys shown, and the most messages a second of each (a [rates] field; None: all)
VIEWED = {"sensors/camera/image": "camera_hz", "sensors/camera/info": None,
          "terrain/image_cost": "camera_hz", "terrain/costmap": None, "odom": None,
          "state": "state_hz", "comfort": None, "state/spectrum": None, "planner/path": None,
          "planner/status": None, "goal": None, "estop": None, "stats/*": None,
          "sim/ground_truth": "state_hz"}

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


@dataclass(frozen=True)
class Viewed:
    """A message for the app, on its key (``stats/<service>`` for the stats)."""

    key: str
    msg: m.Stamped


@dataclass(frozen=True)
class Confirm:
    """An estop the app sent: the node asks the base until its latched state matches."""

    sent: m.EStop


def client_message(topic: str, data: bytes, stamp: int) -> m.Goal | m.EStop:
    """A message the app published, as the goal or estop it means (ValueError if not)."""
    try:
        body = json.loads(data)
    except ValueError as exc:
        raise ValueError(f"{topic}: not JSON: {exc}") from None
    if not isinstance(body, dict):
        raise ValueError(f"{topic}: a JSON object, please")
    header = m.Header(stamp=stamp, frame_id="odom")
    try:
        if topic == "/rca/estop":
            return m.EStop(header=header, engaged=bool(body.get("engaged", True)),
                           reason=str(body.get("reason", "from Foxglove")))
        if topic == "/rca/goal":
            if "heading" in body:
                return m.Goal(header=header, heading=float(body["heading"]))
            if body.get("cancel"):
                return m.Goal(header=header)
            return m.Goal(header=header, point=m.Point2D(x=float(body["x"]), y=float(body["y"])),
                          tolerance=float(body.get("tolerance", 0.3)))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{topic}: {exc!r} is missing or not a number") from None
    raise ValueError(f"{topic}: not a topic the app may publish on")


class ViewCore:
    """Every viewed key's messages as :class:`Viewed` records, the camera and the state
    decimated by sensor time; the app's goals and estops as ``Goal`` and ``EStop``,
    stamped in the stack's sensor time (the newest stamp the core has seen).  Those are
    not declared outputs: the view puts them only when told to (``--allow-publish``) and
    as the identity it runs as (``viewer``, the default, may put neither)."""

    INPUTS = {key: Input("on_message", keep=1 if limit == "camera_hz" else None, keyed=True)
              for key, limit in VIEWED.items()}
    OUTPUTS: tuple[str, ...] = ()

    def __init__(self, camera_hz: float | None, state_hz: float | None):
        self._limits = {"camera_hz": Decimator(camera_hz), "state_hz": Decimator(state_hz),
                        None: Decimator(None)}
        self.now = 0

    def on_message(self, key: str, msg: m.Stamped) -> list[Viewed]:
        self.now = max(self.now, msg.header.stamp)
        name = f"stats/{getattr(msg, 'service', '')}" if "*" in key else key
        return [Viewed(name, msg)] if self._limits[VIEWED[key]].due(name, msg.header.stamp) \
            else []

    def from_app(self, topic: str, data: bytes) -> list[m.Message | Confirm]:
        """A message the app published on ``topic``: the goal or estop it means (an estop
        with its :class:`Confirm`); ``ValueError`` says why not."""
        if not self.now:
            raise ValueError(f"{topic}: no sensor time seen yet, nothing to stamp it with")
        msg = client_message(topic, data, self.now)
        return [msg, Confirm(msg)] if isinstance(msg, m.EStop) else [msg]
