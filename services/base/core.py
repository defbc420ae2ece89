"""The base's rules: the only thing between a velocity command and a wheel.

Pure (no Zenoh, no threads, no wall clock).  The simulator steps one inside its physics;
``rca base`` runs one in front of a real motor controller (``motor.py``), so the estop,
the clipping, the stale-command refusal and the timeout brake are one piece of code,
tested once:

- a command is clipped to ``[base]``'s speed and yaw-rate limits; a non-finite one is
  refused (and the base stops); one computed from a state older than
  ``max_command_age`` is refused and the base brakes at once;
- with no fresh command for ``command_timeout`` of the base's clock it brakes; before its
  clock has started (no odometry yet) every command is refused;
- the estop is latched here (``shared/estop.py``): engaged, every command is refused and
  the motors get zero before anything else leaves; a release must be fresh and newer
  than the engage; ``base/estop`` answers the latched state, stamped with the base's clock.

The base's clock is its motors' (the sim's time; a real base's odometry stamps): each
:meth:`tick` says what the motors get at that time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.base.config import BaseSettings
from shared import messages as m
from shared.estop import EStopLatch
from shared.wiring import TIME_JUMP_NS, Input


@dataclass(frozen=True)
class MotorCommand:
    """What the motors are told at ``stamp`` (the base's clock): a velocity, and whether it
    is a brake (a refused, timed-out or estopped command: zero, at ``brake_decel``)."""

    stamp: int
    v: float
    w: float
    braking: bool


class BaseCore:
    INPUTS = {"cmd_vel": Input("command"), "estop": Input("on_estop", urgent=True)}
    ANSWERS = {"base/estop": "estop_state"}
    OUTPUTS: tuple[str, ...] = ()

    def __init__(self, settings: BaseSettings, estop_window_s: float, now: int | None = None):
        self.settings = settings
        self.estop = EStopLatch(estop_window_s)
        self.now = now                            # the base's clock, ns (None: not yet)
        self._cmd = (0.0, 0.0)
        self._cmd_time: int | None = None         # when the command in force came
        self.braking = True                       # what a stop is: see _stop
        self.counters = {"cmd_refused": 0, "cmd_stale": 0, "cmd_clipped": 0, "cmd_in_estop": 0,
                         "cmd_timeouts": 0, "cmd_before_clock": 0, "estop_releases_refused": 0}

    @classmethod
    def from_config(cls, cfg) -> BaseCore:
        return cls(cfg.section("base", BaseSettings), cfg.limits.estop_release_window)

    def _stop(self) -> None:
        """No command in force: the motors get zero, braking."""
        self._cmd, self._cmd_time, self.braking = (0.0, 0.0), None, True

    def output(self) -> MotorCommand:
        """What the motors get now."""
        v, w = self._cmd
        return MotorCommand(self.now or 0, v, w, self.braking)

    def command(self, msg: m.TwistStamped) -> MotorCommand | None:
        """Take a velocity command within the base's limits (the motors get it at once);
        refuse (and count) a non-finite or stale one, which brakes, and every one while the
        estop is engaged."""
        v, w = msg.twist.linear.x, msg.twist.angular.z
        b = self.settings
        if self.estop.engaged:
            self.counters["cmd_in_estop"] += 1
            return None
        if self.now is None:              # no odometry yet: nothing to judge its age by
            self.counters["cmd_before_clock"] += 1
            return None
        if not (math.isfinite(v) and math.isfinite(w)):
            self.counters["cmd_refused"] += 1
            self._stop()
            return self.output()
        if self.now - (msg.state_stamp or msg.header.stamp) > b.max_command_age * 1e9:
            self.counters["cmd_stale"] += 1       # the chain upstream is late: brake now
            self._stop()
            return self.output()
        if abs(v) > b.max_speed or abs(w) > b.max_yaw_rate:
            self.counters["cmd_clipped"] += 1
            v = max(-b.max_speed, min(b.max_speed, v))
            w = max(-b.max_yaw_rate, min(b.max_yaw_rate, w))
        self._cmd, self._cmd_time, self.braking = (v, w), self.now, False
        return self.output()

    def on_estop(self, msg: m.EStop) -> MotorCommand | None:
        """Latch the estop: engaged, the motors get zero now and every command is refused
        until a fresh release, newer than the engage (``shared/estop.py``)."""
        was = self.estop.engaged
        if (self.now is None and not msg.engaged) or not self.estop.on(msg, self.now):
            self.counters["estop_releases_refused"] += 1
            return None
        if self.estop.engaged != was:
            self._stop()
            return self.output()
        return None

    def estop_state(self, _request: m.EStopQuery) -> m.EStop:
        """``base/estop``: the latched estop, stamped with the base's clock (which ``rca
        estop`` stamps its release with)."""
        return self.estop.state.model_copy(update={"header": m.Header(stamp=self.now or 0)})

    def tick(self, now_ns: int) -> MotorCommand:
        """The base's clock is at ``now_ns``: what the motors get (zero once the command is
        older than ``command_timeout``, or while the estop is engaged).  A clock that went
        back (a restarted base controller, a replay) starts over: no command, the estop
        kept."""
        if self.now is not None and now_ns < self.now - TIME_JUMP_NS:
            self.estop.restart_clock()
            self._stop()
        self.now = now_ns
        if self.estop.engaged or self._cmd_time is None or \
                now_ns - self._cmd_time > self.settings.command_timeout * 1e9:
            if self._cmd_time is not None and self._cmd != (0.0, 0.0):
                self.counters["cmd_timeouts"] += 1
            self._stop()
        return self.output()
