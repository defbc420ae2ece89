"""The learner on the bus: a :class:`CoreNode` whose models go to the terrain service.

Each model the core lists in ``to_serve`` is handed, on a thread of its own (never on a
dispatcher or a Zenoh callback), to ``terrain/backend``: the terrain service loads, checks,
test-runs and warms it while the old one serves, or refuses it and keeps the old one.
A model is handed over only while the terrain service serves the learner's backend: an
operator who chose another keeps it.  The answer goes back to the core (``on_swapped``).

The threads its core runs on (the bus's handlers) run at ``[adapt] nice``, so learning
yields the CPU to the services that drive.  Linux's niceness is per thread: an
``os.nice`` in the process would reach only the threads started after it, not the bus's.
"""

from __future__ import annotations

import os
import queue
import threading

from services.adapt.core import AdaptCore
from shared import messages as m
from shared.wiring import CoreNode

SWAP_TIMEOUT = 30.0   # s: loading and warming a model


class AdaptNode(CoreNode):
    def __init__(self, bus, core: AdaptCore):
        self._swaps: queue.Queue[str | None] = queue.Queue()
        super().__init__(bus, core)
        self.core: AdaptCore = core
        for thread in bus.workers:          # never below the niceness they have
            tid = thread.native_id
            assert tid is not None              # started with the bus
            os.setpriority(os.PRIO_PROCESS, tid, max(core.s.nice, os.getpriority(
                os.PRIO_PROCESS, tid)))
        self._swapper = threading.Thread(target=self._swap_loop, daemon=True,
                                         name="rca-adapt-swap")
        self._swapper.start()

    def call(self, key, handler, msg) -> None:
        super().call(key, handler, msg)
        with self._lock:
            names, self.core.to_serve[:] = list(self.core.to_serve), []
        for name in names:
            self._swaps.put(name)

    def _swap_loop(self) -> None:
        while (name := self._swaps.get()) is not None:
            answer = self._swap(name)
            self.call("adapt/control", lambda _, n=name, a=answer: self.core.on_swapped(n, a),
                      None)

    def _swap(self, name: str) -> str:
        """"" when the terrain service serves ``name`` now, else why not."""
        from shared.bus import RequestError

        backend = self.core.s.backend
        stamp = self.core.clock
        try:
            now = self.bus.request("terrain/backend", m.BackendRequest(
                header=m.Header(stamp=stamp)), timeout=SWAP_TIMEOUT)
            if now.current != backend:
                return f"not handed over: the terrain service serves {now.current}"
            reply = self.bus.request("terrain/backend", m.BackendRequest(
                header=m.Header(stamp=stamp), op="set", backend=backend, model=name),
                timeout=SWAP_TIMEOUT)
        except (RequestError, ConnectionError, TimeoutError) as exc:
            return f"refused: {exc}"
        served = reply.model_ids.get(backend, "")
        return "" if served.startswith(name.rsplit("/", 1)[-1] + "@") else \
            f"the terrain service serves {served or 'nothing'}"

    def close(self) -> None:
        self._swaps.put(None)
        self._swapper.join(timeout=SWAP_TIMEOUT)
        super().close()
