"""The emergency stop as a receiver latches it, and the rule a release must pass.

An engage is always honoured, whatever its stamp: stopping is the safe side.  A release
is honoured only when it is

- **in order**: not older than the estop state it would release (the newest engage,
  whose stamp is kept clipped to the receiver's clock, so an engage stamped in the future
  cannot outlast every release); stamps that only grow are the estop's sequence;
- **fresh**: stamped within ``window`` of the receiver's own sensor clock.

So a release recorded an hour ago, replayed or re-sent, is refused and counted, and the
chair stays stopped.  A sender stamps in the stack's time: ``rca estop`` takes the base's
clock from its ``base/estop`` reply, the view its bus's newest sensor stamp.
"""

from __future__ import annotations

from shared import messages as m


class EStopLatch:
    def __init__(self, window_s: float):
        self.window_ns = int(window_s * 1e9)
        self.state = m.EStop(header=m.Header(stamp=0), engaged=False)

    @property
    def engaged(self) -> bool:
        return self.state.engaged

    def on(self, msg: m.EStop, now_ns: int | None) -> bool:
        """Apply ``msg`` at the receiver's sensor time ``now_ns`` (None: no clock yet, so
        only the order is checked); False when a release is refused (the caller counts it)."""
        stamp, last = msg.header.stamp, self.state.header.stamp
        if msg.engaged:
            stamp = max(last, stamp if now_ns is None else min(stamp, now_ns))
        elif stamp < last or (now_ns is not None and abs(stamp - now_ns) > self.window_ns):
            return False
        self.state = msg.model_copy(update={"header": msg.header.model_copy(
            update={"stamp": stamp})})
        return True

    def restart_clock(self) -> None:
        """The receiver's clock went back (a restarted sim): the latched state stays, and a
        release on the new clock can release it."""
        self.state = self.state.model_copy(update={"header": m.Header(stamp=0)})
