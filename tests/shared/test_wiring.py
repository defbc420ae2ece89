"""CoreNode over a real loopback Zenoh bus: every input reaches the core through
``deliver``, the queries it answers too."""

from __future__ import annotations

import threading

from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.sim.node import SimNode
from shared import messages as m
from shared.bus import Bus
from shared.config import load_config
from tests.conftest import loopback_config, wait_until


def test_the_sim_answers_its_estop_query_on_its_own_thread(endpoint):
    """``base/estop`` is answered by the thread that steps the simulator (queued for it like
    ``cmd_vel``), never on the bus's dispatcher while a step is running."""
    scene = scenarios.parse({"name": "lot", "size": [10.0, 10.0], "start": [5, 5, 0],
                             "goals": [[8, 5]]})
    core = SimCore(scene, load_config(env={}), seed=0, render=False)
    answered_on: list[str] = []
    original = core.estop_state

    def estop_state(request):
        answered_on.append(threading.current_thread().name)
        return original(request)

    core.estop_state = estop_state            # type: ignore[method-assign]
    with Bus(loopback_config(listen=endpoint), "sim", stats=False) as sim_bus, \
            Bus(loopback_config(connect=endpoint), "planner", stats=False) as planner:
        node = SimNode(sim_bus, core, speed=0.0)   # as fast as it can: steps run all along
        try:
            assert wait_until(lambda: core.t_ns > 0, 5)
            replies = [planner.request("base/estop", m.EStopQuery(header=m.Header(stamp=0)),
                                       timeout=3.0) for _ in range(5)]
            assert all(isinstance(r, m.EStop) and not r.engaged for r in replies)
            assert answered_on == ["rca-sim-loop"] * 5
        finally:
            node.close()
