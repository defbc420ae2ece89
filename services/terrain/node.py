"""The terrain node: the core's declared inputs and outputs on the bus, and its two queryables.

Frames are kept newest-first (``keep=1``): when they come faster than
inference the newest is processed and the skipped ones are counted as drops in
``stats/terrain``.  ``terrain/backend`` set loads, checks, test-runs and warms
up the new model on its own thread while the old one keeps serving; the swap
is handed to the core under the lock every input is delivered under, and takes
effect at the next frame.  ``terrain/infer`` runs on the dispatcher thread, in
turn with the frames, so it always sees one camera and one backend.  A bad
model or an unknown name gets an error reply and nothing changes.
"""

from __future__ import annotations

import logging
import threading

from services.terrain.backends import Backend, backend_names, make_backend
from services.terrain.core import TerrainCore
from shared import messages as m
from shared.bus import Bus
from shared.camera import PinholeCamera
from shared.config import VehicleConfig
from shared.wiring import CoreNode

log = logging.getLogger("rca.terrain")


class TerrainNode:
    def __init__(self, bus: Bus, cfg: VehicleConfig, backend: str | None = None,
                 model_path: str | None = None):
        self.core = TerrainCore.from_config(cfg, backend, model_path)  # a bad model: no start
        self.s = self.core.s
        self.loaded: dict[str, Backend] = {self.core.backend.name: self.core.backend}
        self._lock = threading.Lock()       # the core and ``loaded``: dispatcher vs backend set
        self.node = CoreNode(bus, self.core, deliver=self._deliver)
        bus.add_counters(lambda: {"frames": self.core.frames})
        bus.queryable("terrain/backend", self._backend, own_thread=True)
        bus.queryable("terrain/infer", self._infer)
        log.info("terrain: serving %s (%s)", self.core.backend.name, self.core.backend.model_id)

    def _deliver(self, key, handler, msg) -> None:
        with self._lock:
            self.node.call(key, handler, msg)

    def _reply(self, header: m.Header) -> m.BackendReply:
        with self._lock:
            return m.BackendReply(header=header, current=self.core.serving.name,
                                  available=list(backend_names()),
                                  model_ids={n: b.model_id for n, b in self.loaded.items()})

    def _backend(self, req: m.BackendRequest) -> m.BackendReply:
        if req.op == "set":
            if not req.backend:
                raise ValueError("set needs a backend name")
            backend = make_backend(req.backend, self.s, req.model)   # raises on bad input
            with self._lock:
                self.loaded[req.backend] = backend
                self.core.swap(backend)
            log.info("terrain: switching to %s (%s)", backend.name, backend.model_id)
        return self._reply(req.header)

    def _infer(self, req: m.InferRequest) -> m.Costmap:
        with self._lock:
            backend = self.core.backend
            if req.backend and req.backend != backend.name:
                backend = self.loaded.get(req.backend)
                if backend is None:
                    raise ValueError(f"backend {req.backend!r} is not loaded; set it first")
            core = self.core
            if req.camera_info is not None:
                core = TerrainCore(self.s, PinholeCamera.from_info(req.camera_info), backend)
            return core.evaluate(req.image, backend)[1]

    def close(self) -> None:
        pass
