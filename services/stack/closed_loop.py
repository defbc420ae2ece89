"""The stack's cores in one process, in lock-step: sim -> estimator -> terrain -> planner -> sim.

Deterministic and faster than real time; the same core code the services run, built from
the same config (``--config``) as the composition ``CLOSED_LOOP`` says
(``services.stack.compose``), wired by the same declarations (``shared.wiring.LockStep``) and
watched by the run watcher every transport uses (``services.stack.watch``).
``drive(scenario, cfg)`` sends the scenario's goals one after the other, as a user would
(``services/stack/user.py``, the user as a core, the one ``rca up`` runs too), runs until the
last is reached (or a time limit) and returns what happened.  The evaluation builds on it.
"""

from __future__ import annotations

from collections.abc import Callable

from services.sim.scenario import Scenario
from services.stack.compose import CLOSED_LOOP, build
from services.stack.user import GoalSequence
from services.stack.watch import RunWatch
from shared import messages as m
from shared.config import VehicleConfig, load_config
from shared.wiring import LockStep


def drive(scene: Scenario, backend: str | None = None, seed: int = 0, limit_s: float = 120.0,
          cfg: VehicleConfig | None = None, render: bool = True, model_path: str | None = None,
          sink: Callable[[str, m.Message], None] | None = None) -> RunWatch:
    """One run of ``scene`` with every core built from ``cfg`` (default: the built-in config)
    and the terrain backend ``backend`` (default: ``[terrain] backend``).  ``sink(key, msg)``
    sees every message of the run, as a recorder on the bus would."""
    cfg = cfg or load_config(env={})
    cores = build(CLOSED_LOOP, cfg, sim={"scenario": scene, "seed": seed, "render": render},
                  terrain={"backend": backend, "model_path": model_path})
    sim, user = cores["sim"], GoalSequence(scene.goals)
    run = RunWatch(sim.world)
    loop = LockStep([*cores.values(), user, run], sink=sink)
    first = user.start(0)
    if first is not None:
        loop.publish(first)
    while sim.t_ns < limit_s * 1e9 and not user.done:
        loop.step(sim)
    run.reached = user.done
    run.seconds = sim.t_ns * 1e-9
    run.curb_contacts = sim.counters["curb_contacts"]
    return run
