"""The ``[planner]`` config section."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator

from shared.comfort import COMFORTABLE_RIDE, RIDE_FULL_SCALE
from shared.config import Section


class PlannerSettings(Section):
    rate_hz: float = Field(default=20.0, gt=0, description="cmd_vel rate, sensor time")
    vehicle_width: float = Field(default=0.70, gt=0, description="m")
    margin: float = Field(default=0.10, ge=0, description=(
        "m on each side: the footprint keeps it from an obstacle, and each wheel's cost is "
        "the worst within it to either side (the tyre's width and the tracking error)"))
    wheels: list[tuple[float, float]] = Field(
        default_factory=lambda: [(0.0, 0.28), (0.0, -0.28), (0.45, 0.22), (0.45, -0.22)],
        min_length=1, description=(
            "m: each wheel's contact point (x, y) in base_link, where the ride is felt: the "
            "default chair's drive wheels on the axle, its castors 0.45 m ahead"))
    path_length: float = Field(default=3.0, gt=0.5, description="m, at path scale 1")
    max_speed: float = Field(default=1.0, gt=0)
    speed_policy: Literal["law", "cruise"] = Field(default="law", description=(
        "law: the speed law slows on costly ground (ride_target, in ride units); cruise: the "
        "paper's protocol, every backend at cruise_speed whatever its costs say, which then "
        "steer the paths and routes only (the slowdowns for turns and the goal stay)"))
    cruise_speed: float = Field(default=1.0, gt=0, description=(
        "m/s under speed_policy cruise (at most max_speed): the training drives' speed"))
    min_speed: float = Field(default=0.25, ge=0, description="the slowest the speed law goes")
    ride_target: float = Field(default=COMFORTABLE_RIDE, gt=0, description=(
        "m/s² Wk r.m.s.: the speed law slows on costly ground so the ride it expects stays "
        "below this (ISO 2631-1's 'not uncomfortable' ends at 0.315)"))
    ride_speed: float = Field(default=1.0, gt=0, description=(
        "m/s at which the costs' ride units were felt: the training drives' speed "
        "(scenarios/collect.toml)"))
    speed_exponent: float = Field(default=1.6, gt=0, description=(
        "n in Wk r.m.s. ~ speed^n, the speed law's model of how a ride grows with speed: "
        "measured powered chairs, doubling the speed roughly triples the vibration "
        "(Larivière et al., Vibration 2023: n = log 3 / log 2, 1.6)"))
    max_accel: float = Field(default=0.5, gt=0, description="m/s^2")
    max_jerk: float = Field(default=1.5, gt=0, description="m/s^3")
    max_yaw_rate: float = Field(default=0.8, gt=0, description="rad/s")
    max_yaw_accel: float = Field(default=1.5, gt=0, description="rad/s^2")
    max_yaw_jerk: float = Field(default=6.0, gt=0, description="rad/s^3")
    stop_accel: float = Field(default=1.2, gt=0, description="m/s^2 when stopping for safety")
    stop_jerk: float = Field(default=6.0, gt=0, description="m/s^3 when stopping for safety")
    comfort_weight: float = Field(default=round(RIDE_FULL_SCALE / COMFORTABLE_RIDE, 2), ge=0,
                                  description=(
        "per unit of cost (ride units: 1 = 2 m/s² Wk r.m.s., docs/model-contract.md), what a "
        "metre of ground costs over a metre of ideal ground, for the route and the local "
        "paths alike: a metre that rides at 0.315 m/s², where ISO 2631-1's 'not "
        "uncomfortable' ends, counts as two (2 / 0.315 = 6.35)"))
    dir_weight: float = Field(default=1.0, ge=0, description="toward the goal, per rad")
    unknown_cost: float = Field(default=0.4, ge=0, le=1, description=(
        "cost of a cell never seen, for the local paths (0.8 m/s²: 'fairly uncomfortable')"))
    min_confidence: float = Field(default=0.5, ge=0, le=1, description=(
        "a costmap cell less familiar than this (its confidence layer: 0.5 is less familiar "
        "than 95 % of the model's held-out training patches) is ground whose cost is not "
        "known: it costs at least unknown_cost, for the paths, the speed law and the route "
        "alike; 0: the confidence is not used"))
    obstacle_height: float = Field(default=0.15, gt=0, description="m above the ground")
    max_step: float = Field(default=0.05, gt=0, description="m: a step the chair cannot climb")
    memory_size: float = Field(default=16.0, gt=2, description="m, square, around the chair")
    resolution: float = Field(default=0.1, gt=0)
    decay_time: float = Field(default=10.0, gt=0, description="s, as CMU's decayTime")
    costmap_timeout: float = Field(default=0.5, gt=0)
    state_timeout: float = Field(default=0.2, gt=0)
    points_timeout: float = Field(default=0.5, gt=0, description=(
        "s of sensor time: a lidar that has sent points and then goes silent this long "
        "stops the chair ('points stale'): without it no curb is seen"))
    stall_time: float = Field(default=8.0, gt=0, description=(
        "s of sensor time without coming stall_distance closer to the goal: a stall"))
    stall_distance: float = Field(default=0.5, gt=0, description="m")
    stall_comfort_scale: float = Field(default=0.2, ge=0, le=1, description=(
        "comfort_weight is scaled by this during a stall, until progress resumes and "
        "stall_time after"))
    final_approach: float = Field(default=1.0, ge=0, description=(
        "m: this close to a goal point, head straight at it when the way is free"))
    cost_smoothing: float = Field(default=0.5, gt=0, le=1, description=(
        "weight of a new costmap over what the memory holds for a cell (1: overwrite)"))
    switch_margin: float = Field(default=0.2, ge=0, description=(
        "comfort score by which another path must beat the one chosen last cycle, or the "
        "route (hysteresis)"))
    route_size: float = Field(default=40.0, gt=4, description="m, square: the route memory")
    route_resolution: float = Field(default=0.2, gt=0, description="m per route cell")
    route_rate_hz: float = Field(default=2.0, gt=0, description="route searches, sensor time")
    route_unknown_cost: float | Literal["median"] = Field(
        default=0.05, description=(
            "comfort cost of a cell never seen: optimistic (as cheap as smooth ground, "
            "0.1 m/s²), so the route looks for a smooth way round before it has seen one; "
            "\"median\": the median of the costs the route memory holds, each backend's own "
            "scale (an ablation: docs/protocol.md)"))
    route_cost_decay: float = Field(default=120.0, gt=0, description="s a cost is remembered")
    route_obstacle_decay: float = Field(default=600.0, gt=0, description=(
        "s an obstacle is remembered: long, so a dead end stays known while backing out"))
    route_switch_margin: float = Field(default=0.15, ge=0, description=(
        "a new route that would turn the chair back must be this fraction cheaper than the "
        "one followed (no back and forth between two near-equal ways round)"))
    carrot_distance: float = Field(default=2.5, gt=0, description=(
        "m along the route: the point the local planner steers toward"))

    @field_validator("route_unknown_cost", mode="before")
    @classmethod
    def _cost_or_median(cls, value):
        if value == "median":
            return value
        try:
            cost = float(value)
        except (TypeError, ValueError):
            cost = math.nan
        if not 0.0 <= cost <= 1.0:
            raise ValueError(f'a cost from 0 to 1 or "median", not {value!r}')
        return cost
