"""The user of every run, written once: the scenario's goals one after the other.

The lock-step loop (``closed_loop.drive``, the evaluation) and ``rca up`` both run it, so
a run is counted alike wherever it runs:

- the first goal goes out once, when the run starts (the lock-step loop: before its first
  step; ``rca up``: at the simulator's first ground truth, once everything is up);
- a goal is reached when the planner says so *and* the ground truth puts the chair within
  ``REACH_M`` of it (the planner judges by its own estimate of the pose); the next goal
  goes out then, and after the last the run is done;
- a planner that restarted plans without a goal: after :meth:`planner_restarted` the goal
  goes out again, twice a second of sensor time, until the planner's status shows one.
"""

from __future__ import annotations

import math

from shared import messages as m
from shared.wiring import Input

REACH_M = 0.5            # the ground truth within this of the goal: reached
RESEND_NS = 500_000_000  # the goal again to a restarted planner, at most this often


class GoalSequence:
    INPUTS = {"sim/ground_truth": Input("on_truth", keep=1),
              "planner/status": Input("on_status", keep=1)}
    OUTPUTS = ("goal",)

    def __init__(self, goals):
        self.pending = [(float(x), float(y)) for x, y in goals]
        self.target: tuple[float, float] | None = None
        self.position: tuple[float, float] | None = None
        self.reached_at: int | None = None       # the stamp the last goal was reached
        self.resend = False
        self._started = False
        self._resent_at = 0
        self.said: list[str] = []                # what a watcher should tell the user

    @property
    def done(self) -> bool:
        return self.reached_at is not None

    def start(self, stamp: int) -> m.Goal | None:
        """The first goal, once (None without goals, or after the start)."""
        if self._started or not self.pending:
            return None
        self._started = True
        self.target = self.pending.pop(0)
        return self._goal(stamp)

    def planner_restarted(self) -> None:
        self.resend = self.target is not None

    def on_truth(self, truth: m.GroundTruth) -> None:
        self.position = (truth.pose.position.x, truth.pose.position.y)

    def on_status(self, status: m.PlannerStatus) -> m.Goal | None:
        if self.target is None:
            return None
        stamp = status.header.stamp
        if self.resend:
            if status.distance_to_goal is not None:
                self.resend = False
                self.said.append(f"the restarted planner has the goal ({self.target[0]:g}, "
                                 f"{self.target[1]:g}) again")
            elif stamp - self._resent_at > RESEND_NS:
                self._resent_at = stamp
                return self._goal(stamp)
            return None
        if status.state != "goal_reached" or self.position is None or \
                math.dist(self.position, self.target) >= REACH_M:
            return None
        if self.pending:
            self.target = self.pending.pop(0)
            return self._goal(stamp)
        self.target, self.reached_at = None, stamp
        return None

    def _goal(self, stamp: int) -> m.Goal:
        assert self.target is not None
        return m.Goal(header=m.Header(stamp=stamp, frame_id="odom"),
                      point=m.Point2D(x=self.target[0], y=self.target[1]))
