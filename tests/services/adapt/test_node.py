"""The learner's node on a real loopback bus: what it hands the terrain service goes through
``terrain/backend``, and only while the terrain service serves the learner's backend."""

from __future__ import annotations

import os

from services.adapt.config import AdaptSettings
from services.adapt.core import AdaptCore
from services.adapt.node import AdaptNode
from services.terrain.backends import make_backend
from services.terrain.config import TerrainSettings
from services.terrain.core import TerrainCore
from shared import messages as m
from shared.wiring import CoreNode
from tests.conftest import wait_until
from tests.services.adapt.conftest import CAM


def test_reset_hands_the_shipped_model_to_the_terrain_service_over_the_bus(bus_pair, models):
    server, client = bus_pair
    s = TerrainSettings(models={"rca": str(models / "rca.onnx")}, models_dir=str(models))
    terrain = TerrainCore(s, CAM, make_backend("geometric", s))
    terrain_node = CoreNode(server, terrain)
    adapt = AdaptCore(AdaptSettings(), models, CAM)
    node = AdaptNode(client, adapt)
    try:
        def control(op: str) -> m.AdaptReply:
            return server.request("adapt/control", m.AdaptRequest(header=m.Header(stamp=0),
                                                                  op=op), timeout=5.0)

        def swapped() -> bool:
            return bool(control("status").last_swap)

        reset = m.AdaptRequest(header=m.Header(stamp=0), op="reset")
        assert server.request("adapt/control", reset, timeout=10.0,
                              wait_for_service=True).pairs == 0
        assert wait_until(swapped, 10)
        assert control("status").last_swap == \
            "rca.onnx: not handed over: the terrain service serves geometric"
        assert terrain.serving.name == "geometric"

        client.request("terrain/backend", m.BackendRequest(header=m.Header(stamp=0), op="set",
                                                           backend="rca"), timeout=30.0)
        control("reset")
        assert wait_until(lambda: control("status").serving == "rca.onnx", 30)
        assert control("status").last_swap == "rca.onnx: serving"
        assert terrain.serving.model_id.startswith("rca.onnx@")
    finally:
        node.close()
        terrain_node.close()


def test_the_learner_runs_at_its_niceness(bus_pair, models):
    """Its core runs on the bus's threads, started before the node: an ``os.nice`` in the
    process (Linux: per thread) left the learning at the drivers' priority."""
    server, client = bus_pair
    adapt = AdaptCore(AdaptSettings(), models, CAM)
    seen = []
    answer = adapt.on_control

    def on_control(req: m.AdaptRequest) -> m.AdaptReply:
        seen.append(os.getpriority(os.PRIO_PROCESS, 0))     # this thread's
        return answer(req)

    adapt.on_control = on_control                           # type: ignore[method-assign]
    before = os.getpriority(os.PRIO_PROCESS, 0)
    node = AdaptNode(client, adapt)
    try:
        server.request("adapt/control", m.AdaptRequest(header=m.Header(stamp=0), op="status"),
                       timeout=10.0, wait_for_service=True)
        assert seen == [max(AdaptSettings().nice, before)]
        assert os.getpriority(os.PRIO_PROCESS, 0) == before   # the caller's is its own
    finally:
        node.close()
