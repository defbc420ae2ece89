"""Learning on the vehicle in one process: the learner's models handed to the terrain core
through its checked, warmed swap, as ``services/adapt/node.py`` hands them over the bus."""

from __future__ import annotations

from pathlib import Path

from services.adapt.core import AdaptCore
from services.sim.scenario import Scenario
from services.stack.compose import LEARNING, build
from services.terrain.core import TerrainCore
from shared import messages as m
from shared.config import VehicleConfig
from shared.wiring import LockStep


def hand_over(adapt: AdaptCore, terrain: TerrainCore) -> None:
    """Each model ``adapt`` lists goes to ``terrain`` (while it serves the learner's
    backend); the answer goes back to ``adapt``."""
    while adapt.to_serve:
        name = adapt.to_serve.pop(0)
        backend = adapt.s.backend
        if terrain.serving.name != backend:
            adapt.on_swapped(name, f"not handed over: the terrain service serves "
                             f"{terrain.serving.name}")
            continue
        req = m.BackendRequest(header=m.Header(stamp=adapt.clock), op="set", backend=backend,
                               model=name)
        try:
            terrain.on_backend(req, terrain.load_backend(req))
        except ValueError as exc:
            adapt.on_swapped(name, f"refused: {exc}")
        else:
            adapt.on_swapped(name, "")


def adaptation_drive(models: Path, scene: Scenario, cfg: VehicleConfig, seed: int = 0,
                     export_every_s: float = 10.0) -> Path:
    """One drive of ``scene``'s route in lock-step with the simulator, the estimator, the
    terrain service and ``rca adapt`` (``cfg``'s ``[adapt]`` but ``export_every_s``), from
    ``models``' rca.onnx: the path of the last model the learner exported and served."""
    cfg = cfg.updated(terrain={"models": {"rca": str(models / "rca.onnx")},
                               "models_dir": str(models)},
                      adapt={"export_every_s": export_every_s})
    cores = build(LEARNING, cfg, sim={"scenario": scene, "seed": seed},
                  terrain={"backend": "rca"})
    sim, terrain, adapt = cores["sim"], cores["terrain"], cores["adapt"]
    loop = LockStep(list(cores.values()))
    while not sim.route_done:
        loop.step(sim)
        hand_over(adapt, terrain)
    if adapt.serving is None:
        raise RuntimeError(f"the adaptation drive over {scene.name} exported no model")
    print(f"adaptation drive over {scene.name}: {adapt.learnt} patches, {adapt.exports} "
          f"models; the last: {adapt.serving}")
    return models / adapt.serving
