"""The running gear of a rear-wheel-drive powered wheelchair: its wheels, mass and limits
(the simulator's ``SimCore`` drives it; the run watcher places its wheels)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Wheel:
    x: float                # contact point in base_link, m
    y: float
    radius: float           # m
    width: float            # m
    stiffness: float        # N/m: tyre and cushion in series
    damping: float          # N s/m
    contact: float          # m: length of the tyre's contact patch under the static load


# heave 8.0 Hz, damping ratio ~0.25 (tyres, cushion and the seated body)
DRIVE_WHEEL = dict(radius=0.165, width=0.06, stiffness=60000.0, damping=800.0, contact=0.07)
CASTOR = dict(radius=0.09, width=0.04, stiffness=80000.0, damping=600.0, contact=0.02)


@dataclass(frozen=True)
class Chassis:
    mass: float = 110.0                  # kg, chair and user
    inertia_roll: float = 8.0            # kg m^2, about the centre of mass
    inertia_pitch: float = 11.0
    com_x: float = 0.12                  # m: centre of mass ahead of the drive axle
    wheels: tuple[Wheel, ...] = (
        Wheel(0.0, 0.28, **DRIVE_WHEEL), Wheel(0.0, -0.28, **DRIVE_WHEEL),
        Wheel(0.45, 0.22, **CASTOR), Wheel(0.45, -0.22, **CASTOR))
    max_accel: float = 1.0               # m/s^2
    max_yaw_accel: float = 2.0           # rad/s^2
    motor_power: float = 120.0           # W: sets the top speed on soft ground
    accel_noise: float = 0.02            # m/s^2
    gyro_noise: float = 0.002            # rad/s
    accel_bias: float = 0.02
    gyro_bias: float = 0.003

    def heave_hz(self) -> float:
        return math.sqrt(sum(w.stiffness for w in self.wheels) / self.mass) / (2 * math.pi)
