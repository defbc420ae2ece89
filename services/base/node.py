"""``rca base``'s node: the base's rules (``core.py``) between the bus and a motor
(``motor.py``).  ``cmd_vel`` and the estop arrive through ``CoreNode`` (the estop on the urgent
dispatcher); each odometry reading of the motor is the base's clock, and what the core says
for it goes to the motor, as does a command the moment it is taken or the estop engages."""

from __future__ import annotations

from services.base.core import BaseCore
from services.base.motor import Motor
from shared.wiring import CoreNode


class BaseNode:
    def __init__(self, bus, core: BaseCore, motor: Motor):
        self.core, self.motor = core, motor
        self.node = CoreNode(bus, core, emit=motor.send)
        motor.start(lambda stamp: self.node.call("motor clock", core.tick, stamp))

    def close(self) -> None:
        self.motor.close()
        self.node.close()
