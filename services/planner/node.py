"""The planner node: state, costmaps, points, goal and estop in; cmd_vel, path, status out."""

from __future__ import annotations

from services.planner.config import PlannerSettings
from services.planner.core import PlannerCore
from shared import messages as m
from shared.bus import Bus
from shared.config import VehicleConfig

OUTPUTS = {m.TwistStamped: "cmd_vel", m.Path: "planner/path", m.PlannerStatus: "planner/status"}


class PlannerNode:
    def __init__(self, bus: Bus, cfg: VehicleConfig):
        self.core = PlannerCore(cfg.section("planner", PlannerSettings))
        self._pubs = {model: bus.publisher(name) for model, name in OUTPUTS.items()}
        bus.add_counters(lambda: dict(self.core.counters))
        bus.subscribe("goal", self.core.on_goal)
        bus.subscribe("estop", self.core.on_estop)
        bus.subscribe("sensors/points", self.core.on_points, keep=1)
        bus.subscribe("terrain/costmap", lambda msg: self._publish(self.core.on_costmap(msg)),
                      keep=2)
        bus.subscribe("state", lambda msg: self._publish(self.core.on_state(msg)))

    def _publish(self, messages) -> None:
        for msg in messages:
            self._pubs[type(msg)].put(msg)

    def close(self) -> None:
        pass
