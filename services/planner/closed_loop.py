"""The stack's cores in one process, in lock-step: sim -> estimator -> terrain -> planner -> sim.

Deterministic and faster than real time; the same core code the services run.
``drive(scenario, backend)`` sends the scenario's goals one after the other, as
a user would, runs until the last is reached (or a time limit) and returns what
happened.  The evaluation builds on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from services.estimator.core import EstimatorCore
from services.planner.config import PlannerSettings
from services.planner.core import PlannerCore
from services.sim.core import SimCore
from services.sim.scenario import Scenario
from services.terrain.config import TerrainSettings
from services.terrain.core import TerrainCore, make_backend
from shared import messages as m
from shared.camera import PinholeCamera
from shared.config import VehicleConfig, load_config


@dataclass
class Run:
    reached: bool = False
    seconds: float = 0.0
    curb_contacts: int = 0
    trajectory: list = field(default_factory=list)
    regions: dict = field(default_factory=dict)     # terrain class -> seconds
    imu: list = field(default_factory=list)         # (stamp, accel z, wx, wy, wz) for PMI
    commands: list = field(default_factory=list)    # (stamp, v, w) of every cmd_vel
    status: str = ""
    world: object = None                            # the sim's World (regions, heights)


def drive(scene: Scenario, backend: str = "geometric", seed: int = 0, limit_s: float = 120.0,
          cfg: VehicleConfig | None = None, terrain: TerrainSettings | None = None,
          planner: PlannerSettings | None = None, render: bool = True,
          model_path: str | None = None, on_message=None) -> Run:
    """``on_message(msg)`` sees every message of the run, as a recorder on the bus would."""
    cfg = cfg or load_config(env={})
    sim = SimCore(scene, cfg, seed=seed, render=render)
    est = EstimatorCore(imu_rate_hz=cfg.rates.imu_hz)
    ts = terrain or TerrainSettings()
    ter = TerrainCore(ts, PinholeCamera.from_settings(cfg.camera),
                      make_backend(backend, ts, model_path))
    plan = PlannerCore(planner)
    goals = list(scene.goals)        # the user's commands, one after the other

    run = Run()
    seen = on_message or (lambda msg: None)

    def next_goal(stamp: int) -> None:
        gx, gy = goals.pop(0)
        goal = m.Goal(header=m.Header(stamp=stamp, frame_id="odom"), point=m.Point2D(x=gx, y=gy))
        seen(goal)
        plan.on_goal(goal)

    def command(cmd: m.TwistStamped) -> None:
        run.commands.append((cmd.header.stamp, cmd.twist.linear.x, cmd.twist.angular.z))
        sim.command(cmd)

    next_goal(0)
    klass = None
    while sim.t_ns < limit_s * 1e9:
        for msg in sim.step():
            seen(msg)
            out: list[m.Message] = []
            if isinstance(msg, m.Imu):
                out = est.on_imu(msg)
            elif isinstance(msg, m.Odometry):
                out = est.on_odom(msg)
            elif isinstance(msg, m.PointCloud):
                ter.on_points(msg)
                plan.on_points(msg)
            elif isinstance(msg, m.CameraInfo):
                ter.on_camera_info(msg)
            elif isinstance(msg, m.Image):
                image_cost, costmap = ter.on_image(msg)
                seen(image_cost)
                seen(costmap)
                out = list(plan.on_costmap(costmap))
            elif isinstance(msg, m.GroundTruth):
                klass = msg.terrain_class
                run.regions[klass] = run.regions.get(klass, 0.0) + 1.0 / cfg.rates.odom_hz
            for o in out:
                seen(o)
                if isinstance(o, m.VehicleState):
                    run.imu.append((o.header.stamp, o.linear_acceleration.z,
                                    o.angular_velocity.x, o.angular_velocity.y,
                                    o.angular_velocity.z))
                    for p in plan.on_state(o):
                        seen(p)
                        if isinstance(p, m.TwistStamped):
                            command(p)
                        elif isinstance(p, m.PlannerStatus):
                            run.status = f"{p.state}: {p.reason}"
                            if p.state == "goal_reached":
                                if goals:
                                    next_goal(p.header.stamp)
                                else:
                                    run.reached = True
                elif isinstance(o, m.TwistStamped):
                    command(o)
        if run.reached:
            break
    run.seconds = sim.t_ns * 1e-9
    run.curb_contacts = sim.counters["curb_contacts"]
    run.trajectory = list(sim.trajectory)
    run.world = sim.world
    return run
