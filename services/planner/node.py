"""The planner on the bus: ``CoreNode``, with the route searched off the control cycle.

A route search (a Dijkstra over the 40 m route memory) takes milliseconds to tens of
them; the 20 Hz cycle should never wait for it.  The core hands each search over as a
function of a copy of the memory (``PlannerCore.route_search``); here one thread runs
the newest one outside the node's lock and hands the route back through
``PlannerCore.on_route`` under the lock, as any input reaches the core.  The cycle goes
on with the route it has meanwhile.  ``LockStep`` (``rca eval``, the tests) keeps the
core's own ``route_search``, which searches at once: the same runs give the same routes.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from services.planner.core import PlannerCore
from services.planner.route import Route
from shared.wiring import CoreNode


class PlannerNode(CoreNode):
    core: PlannerCore

    def __init__(self, bus, core: PlannerCore):
        self._pending: tuple[Callable[[], Route | None], int] | None = None
        self._wake = threading.Condition()
        super().__init__(bus, core)
        core.route_search = self._submit         # type: ignore[method-assign]
        self._searcher = threading.Thread(target=self._search, daemon=True,
                                          name="rca-planner-route")
        self._searcher.start()

    def _submit(self, search: Callable[[], Route | None], goal_id: int) -> None:
        """Called by the core under the node's lock: keep the newest search, wake the
        thread, return at once."""
        with self._wake:
            self._pending = (search, goal_id)
            self._wake.notify()

    def _search(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closing.is_set():
                    self._wake.wait()
                if self._closing.is_set():
                    return
                assert self._pending is not None
                search, goal_id = self._pending
                self._pending = None
            route = search()
            with self._lock:
                self.core.on_route(route, goal_id)

    def close(self) -> None:
        with self._wake:
            self._closing.set()
            self._wake.notify()
        self._searcher.join(timeout=5.0)
        super().close()
