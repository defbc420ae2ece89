"""The stack's compositions, each written once, and the one factory its cores are built by.

A composition is the names of its services (dora's dataflow file is the model): the
lock-step loop builds their cores (``build``) and composes them (``shared.wiring.LockStep``),
and ``rca up`` launches the same services as processes (its default run is
``CLOSED_LOOP``; a test holds the two together).  A core is built from the vehicle config
by its class's ``from_config`` (LeRobot's ``make_*_from_config``), found through the
service manifest: ``make_core("terrain", cfg, backend="semantic")``.  What a composition
sets for itself it writes into the config (``VehicleConfig.updated``), not into a
hand-built core.
"""

from __future__ import annotations

from typing import Any

from shared.config import VehicleConfig
from shared.manifest import load, service

#: the closed loop: the simulated chair, the ride's estimator, the terrain's costs, the
#: planner (the user who sends the goals, and a run watcher, join it in ``closed_loop``)
CLOSED_LOOP = ("sim", "estimator", "terrain", "planner")
#: learning on the vehicle: the learner beside the terrain service it hands models to
LEARNING = ("sim", "estimator", "terrain", "adapt")
#: a scripted drive recorded: the sensors and what the estimator makes of them
RECORDING = ("sim", "estimator")


def make_core(name: str, cfg: VehicleConfig, **options: Any) -> Any:
    """Service ``name``'s core, built from ``cfg``; ``options`` go to its ``from_config`` (the
    sim's scenario and seed, the terrain's backend and model)."""
    spec = service(name)
    if spec.core is None:
        raise ValueError(f"service {name!r} has no core")
    core = load(spec.core)
    if not hasattr(core, "from_config"):
        raise ValueError(f"service {name!r}'s core {core.__name__} has no from_config: "
                         f"its node builds it from the command line")
    return core.from_config(cfg, **options)


def build(names: tuple[str, ...], cfg: VehicleConfig, **options: dict[str, Any]
          ) -> dict[str, Any]:
    """The cores of a composition, by service name, in its order; ``options[name]`` go to
    that service's ``make_core``."""
    unknown = set(options) - set(names)
    if unknown:
        raise ValueError(f"options for {sorted(unknown)}, not in the composition {names}")
    return {name: make_core(name, cfg, **options.get(name, {})) for name in names}
