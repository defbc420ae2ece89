"""The stack's cores in one process, in lock-step: sim -> estimator -> terrain -> planner -> sim.

Deterministic and faster than real time; the same core code the services run,
built from the same config (``--config``) and wired by the same declarations
(``shared.wiring.LockStep``).  ``drive(scenario, cfg)`` sends the scenario's goals
one after the other, as a user would (``services/stack/user.py``, the user as a
core, the one ``rca up`` runs too), runs until the last is reached (or a time limit) and returns what
happened.  The evaluation builds on it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from services.estimator.core import EstimatorCore
from services.planner.core import PlannerCore
from services.sim.core import SimCore
from services.sim.scenario import Scenario
from services.stack.user import GoalSequence
from services.terrain.core import TerrainCore
from shared import geometry
from shared import messages as m
from shared.config import VehicleConfig, load_config
from shared.wiring import LockStep


@dataclass
class Run:
    reached: bool = False
    seconds: float = 0.0
    curb_contacts: int = 0
    trajectory: list = field(default_factory=list)
    imu: list = field(default_factory=list)         # (stamp, accel z, wx, wy, wz) for PMI
    commands: list = field(default_factory=list)    # (stamp, v, w) of every cmd_vel
    terrain: list = field(default_factory=list)     # (stamp, class under the chair), 50 Hz
    poses: list = field(default_factory=list)       # (x, y, yaw) of the chair, 50 Hz
    status: str = ""
    world: object = None                            # the sim's World (regions, heights)


def drive(scene: Scenario, backend: str | None = None, seed: int = 0, limit_s: float = 120.0,
          cfg: VehicleConfig | None = None, render: bool = True, model_path: str | None = None,
          sink: Callable[[str, m.Message], None] | None = None) -> Run:
    """One run of ``scene`` with every core built from ``cfg`` (default: the built-in config)
    and the terrain backend ``backend`` (default: ``[terrain] backend``).  ``sink(key, msg)``
    sees every message of the run, as a recorder on the bus would."""
    cfg = cfg or load_config(env={})
    sim = SimCore(scene, cfg, seed=seed, render=render)
    user = GoalSequence(scene.goals)
    loop = LockStep([sim, EstimatorCore.from_config(cfg),
                     TerrainCore.from_config(cfg, backend, model_path),
                     PlannerCore.from_config(cfg), user], sink=sink)
    run = Run()
    loop.tap("state", lambda s: run.imu.append(
        (s.header.stamp, s.linear_acceleration.z, s.angular_velocity.x, s.angular_velocity.y,
         s.angular_velocity.z)))
    loop.tap("cmd_vel", lambda c: run.commands.append(
        (c.header.stamp, c.twist.linear.x, c.twist.angular.z)))
    loop.tap("planner/status", lambda p: setattr(run, "status", f"{p.state}: {p.reason}"))
    loop.tap("sim/ground_truth", lambda t: run.terrain.append((t.header.stamp, t.terrain_class)))
    loop.tap("sim/ground_truth", lambda t: run.poses.append(geometry.planar(t.pose)))
    first = user.start(0)
    if first is not None:
        loop.publish(first)
    while sim.t_ns < limit_s * 1e9 and not user.done:
        loop.step(sim)
    run.reached = user.done
    run.seconds = sim.t_ns * 1e-9
    run.curb_contacts = sim.counters["curb_contacts"]
    run.trajectory = list(sim.trajectory)
    run.world = sim.world
    return run
