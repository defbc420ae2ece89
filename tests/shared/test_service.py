"""The service runner's signal handling."""

from __future__ import annotations

import signal
import threading

from shared.service import stop_on_signal


def test_a_signal_during_the_wait_for_it_stops_the_service():
    """SIGTERM lands on the main thread while it sits in ``stop.wait()`` holding the event's
    lock: the handler must return (a ``stop.set()`` of its own waited for that lock forever,
    and the service never exited), and the event is set once the lock is free."""
    stop = threading.Event()
    handler = stop_on_signal(stop, "tester")
    with stop._cond:                          # where Event.wait() holds it when the signal comes
        handler(signal.SIGTERM, None)         # returns: nothing here waits for the lock
        assert not stop.is_set()
    assert stop.wait(10)
