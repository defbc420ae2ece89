"""The estimator node: sensors/imu + odom in, state, state/spectrum and comfort out."""

from __future__ import annotations

from services.estimator.config import EstimatorSettings
from services.estimator.core import EstimatorCore
from shared import messages as m
from shared.bus import Bus
from shared.config import VehicleConfig

OUTPUTS = {m.VehicleState: "state", m.Spectrum: "state/spectrum", m.Comfort: "comfort"}


class EstimatorNode:
    def __init__(self, bus: Bus, cfg: VehicleConfig):
        self.core = EstimatorCore(cfg.section("estimator", EstimatorSettings), cfg.rates.imu_hz)
        self._pubs = {model: bus.publisher(name) for model, name in OUTPUTS.items()}
        bus.add_counters(lambda: dict(self.core.counters))
        bus.subscribe("sensors/imu", lambda msg: self._publish(self.core.on_imu(msg)))
        bus.subscribe("odom", lambda msg: self._publish(self.core.on_odom(msg)))

    def _publish(self, messages: list[m.Message]) -> None:
        for msg in messages:
            self._pubs[type(msg)].put(msg)

    def close(self) -> None:
        pass
