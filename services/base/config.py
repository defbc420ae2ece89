"""The ``[base]`` config section: what the wheelchair's base (its motor controller) enforces
whatever it is told.  The sim is a base; a real base driver keeps the same contract
(``services/base``, ``docs/reliability.md``)."""

from __future__ import annotations

from pydantic import Field

from shared.config import Section


class BaseSettings(Section):
    max_speed: float = Field(default=1.2, gt=0, description="m/s: faster commands are clipped")
    max_yaw_rate: float = Field(default=1.5, gt=0, description="rad/s: clipped beyond")
    max_accel: float = Field(default=1.0, gt=0, description="m/s^2 toward a command")
    brake_decel: float = Field(default=1.5, gt=0, description=(
        "m/s^2: braking when commands stop, go stale, or the estop is engaged"))
    command_timeout: float = Field(default=0.5, gt=0, description=(
        "s of sensor time without a fresh command before the base brakes"))
    max_command_age: float = Field(default=0.5, gt=0, description=(
        "s: a command computed from a state older than this (TwistStamped.state_stamp) "
        "is refused"))
