"""The terrain node: newest camera frame in, image_cost and costmap out; backend and infer
queryables.

Frames are kept newest-first (``keep=1``): when they come faster than
inference the newest is processed and the skipped ones are counted as drops in
``stats/terrain``.  ``terrain/backend`` set loads, checks, test-runs and warms
up the new model on its own thread while the old one keeps serving; the core
swaps between frames.  A bad model or an unknown name gets an error reply and
nothing changes.
"""

from __future__ import annotations

import logging
import threading

from services.terrain.config import TerrainSettings
from services.terrain.core import BACKENDS, Backend, TerrainCore, make_backend
from shared import messages as m
from shared.bus import Bus, RateLimitedLog
from shared.camera import PinholeCamera
from shared.config import VehicleConfig

log = logging.getLogger("rca.terrain")


OUTPUTS = {m.ImageCost: "terrain/image_cost", m.Costmap: "terrain/costmap"}

class TerrainNode:
    def __init__(self, bus: Bus, cfg: VehicleConfig, backend: str | None = None):
        self.s = cfg.section("terrain", TerrainSettings)
        name = backend or self.s.backend
        self.core = TerrainCore(self.s, PinholeCamera.from_settings(cfg.camera),
                                make_backend(name, self.s))   # a bad model refuses to start
        self.loaded: dict[str, Backend] = {name: self.core.backend}
        self._lock = threading.Lock()
        self._errors = RateLimitedLog(log)
        self._bad_frames = 0
        self._image_cost = bus.publisher(OUTPUTS[m.ImageCost])
        self._costmap = bus.publisher(OUTPUTS[m.Costmap])
        bus.add_counters(lambda: {"frames": self.core.frames, "bad_frames": self._bad_frames})
        bus.subscribe("sensors/camera/info", self.core.on_camera_info, keep=1)
        bus.subscribe("sensors/points", self.core.on_points, keep=1)
        bus.subscribe("sensors/camera/image", self._on_image, keep=1)
        bus.queryable("terrain/backend", self._backend, own_thread=True)
        bus.queryable("terrain/infer", self._infer, own_thread=True)
        log.info("terrain: serving %s (%s)", name, self.core.backend.model_id)

    def _on_image(self, image: m.Image) -> None:
        try:
            image_cost, costmap = self.core.on_image(image)
        except ValueError as exc:        # a frame that does not fit the camera, bad JPEG data
            self._bad_frames += 1
            self._errors.warning("frame", f"terrain: frame refused: {exc}")
            return
        self._image_cost.put(image_cost)
        self._costmap.put(costmap)

    def _reply(self, header: m.Header) -> m.BackendReply:
        return m.BackendReply(header=header, current=self.core.serving.name, available=list(BACKENDS),
                              model_ids={n: b.model_id for n, b in self.loaded.items()})

    def _backend(self, req: m.BackendRequest) -> m.BackendReply:
        if req.op == "set":
            if not req.backend:
                raise ValueError("set needs a backend name")
            with self._lock:
                backend = make_backend(req.backend, self.s, req.model)   # raises on bad input
                self.loaded[req.backend] = backend
                self.core.swap(backend)
            log.info("terrain: switching to %s (%s)", backend.name, backend.model_id)
        return self._reply(req.header)

    def _infer(self, req: m.InferRequest) -> m.Costmap:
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
