"""The run watcher: what one run of the stack did, as its messages tell it.

:class:`RunWatch` is a core with inputs and no outputs: the keys it watches.  The
lock-step loop feeds it as one of its cores (``services.stack.closed_loop``), and on the bus
a :class:`~shared.wiring.CoreNode` does (``watch_on``): ``rca eval`` on both transports,
``rca up``'s monitor and ``rca status`` (``services.up.monitor``) and the tests' views of a
stack all fill the same fields by the same rules.  The run's metrics that need the world
(which wheel rode what) are here too.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from services.sim.chassis import Chassis
from services.sim.world import World
from shared import geometry
from shared import messages as m
from shared.wiring import CoreNode, Input

TRAIL_M = 0.05       # a run's trajectory: a point wherever the chair has gone this far
TRAIL_POINTS = 20_000   # past this (1 km at TRAIL_M), every other point goes, the spacing doubles
WHEEL_CHUNK = 500    # ground-truth poses counted into the wheel share at a time (10 s)


def extend_trajectory(trajectory: list[tuple[float, float]], x: float, y: float,
                      spacing: float = TRAIL_M) -> None:
    """A point wherever the chair has gone ``spacing`` from the last one."""
    if not trajectory or math.hypot(x - trajectory[-1][0], y - trajectory[-1][1]) > spacing:
        trajectory.append((x, y))


def wheel_regions(world: World, poses, chassis: Chassis = Chassis()) -> np.ndarray:
    """The region index under each wheel of the chair at each ground-truth sample (x, y,
    yaw): samples x wheels."""
    p = np.asarray(poses, float).reshape(-1, 3)
    wheels = np.array([(w.x, w.y) for w in chassis.wheels])
    c, s = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
    wx = p[:, :1] + c * wheels[:, 0] - s * wheels[:, 1]
    wy = p[:, 1:2] + s * wheels[:, 0] + c * wheels[:, 1]
    return np.array([[world.region_index(x, y) for x, y in zip(xs, ys)]
                     for xs, ys in zip(wx, wy)], int).reshape(len(p), len(wheels))


def counts_under(world: World, index: np.ndarray, by: str = "class") -> dict[str, int]:
    """How many samples of :func:`wheel_regions` have a wheel on each terrain class (a
    sample counts for each class under any of its four wheels): a castor on gravel counts
    though the chair's centre is on asphalt.  ``by="region"``: on each of the scenario's
    regions by id (the background not counted), which tells a layout's worn patch from the
    same class round it."""
    if not len(index):
        return {}
    kinds = np.array(world.classes if by == "class" else world.region_ids)[index]
    counted = set(kinds.ravel()) - ({"background"} if by == "region" else set())
    return {str(k): int((kinds == k).any(axis=1).sum()) for k in counted}


def wheel_share(world: World, poses, chassis: Chassis = Chassis(),
                by: str = "class") -> dict[str, float]:
    """Share of the samples with a wheel on each class, or region (:func:`counts_under`)."""
    return _shares(counts_under(world, wheel_regions(world, poses, chassis), by), len(poses))


def _shares(counts: dict[str, int], samples: int) -> dict[str, float]:
    return {k: round(counts[k] / samples, 4) for k in sorted(counts)}


class RunWatch:
    """One run, from the stack's messages.

    From the ground truth: the trajectory (``extend_trajectory``; a day's drive is thinned
    past ``TRAIL_POINTS``, which no evaluation run reaches), on a ``world`` the wheel
    share (``wheel_share()``, and by region ``region_share()``, counted as the poses come,
    so a monitor that runs all day holds counts, not a day of 50 Hz poses), the sim's curb
    contacts, the sensor time; from the planner's status the newest ``state: reason``; with
    ``ride`` (the evaluation's
    measures, left out by a long-running monitor) the terrain class under the chair at each
    ground-truth sample, every IMU-rate state as (stamp, accel z, wx, wy, wz) and every
    command as (stamp, v, w).  ``keep``: more keys
    (a wildcard too) whose messages are kept whole in ``kept[key]``, a test's view.

    ``reached`` is set by whoever ran the goals (the user core, ``rca up``'s summary), and
    ``seconds`` by a driver that knows the run's end better than the last sample."""

    INPUTS: dict[str, Input] = {
        "sim/ground_truth": Input("on_truth"), "planner/status": Input("on_status"),
        "state": Input("on_state"), "cmd_vel": Input("on_cmd")}
    OUTPUTS: tuple[str, ...] = ()

    def __init__(self, world: World | None = None, ride: bool = True, keep: Iterable[str] = ()):
        self.world, self.ride = world, ride
        self.reached, self.seconds, self.curb_contacts, self.status = False, 0.0, 0, ""
        self.touched = False              # a curb was touched: counted, or held against a step
        self.truth: m.GroundTruth | None = None
        self.trajectory: list[tuple[float, float]] = []
        self._trail_m = TRAIL_M
        self._poses: list[tuple[float, float, float]] = []    # not yet counted
        self._wheels: dict[str, int] = {}
        self._regions: dict[str, int] = {}
        self._samples = 0
        self.terrain: list[tuple[int, str]] = []
        self.imu: list[tuple[int, float, float, float, float]] = []
        self.commands: list[tuple[int, float, float]] = []
        self.kept: dict[str, list] = {key: [] for key in keep}
        more = {key: Input("on_kept", keyed=True) for key in self.kept if key not in self.INPUTS}
        if more:
            self.INPUTS = {**self.INPUTS, **more}

    def on_truth(self, t: m.GroundTruth) -> None:
        self.truth = t
        self.curb_contacts = t.curb_contacts          # the sim's own count
        self.touched |= t.curb_contacts > 0 or t.blocked
        if self.ride:
            self.terrain.append((t.header.stamp, t.terrain_class))
        if self.world is not None:
            self._poses.append(geometry.planar(t.pose))
            if len(self._poses) >= WHEEL_CHUNK:
                self._count_wheels()
        extend_trajectory(self.trajectory, t.pose.position.x, t.pose.position.y,
                          self._trail_m)
        if len(self.trajectory) > TRAIL_POINTS:
            del self.trajectory[1:-1:2]
            self._trail_m *= 2
        self.seconds = t.header.stamp * 1e-9
        self._keep("sim/ground_truth", t)

    def _count_wheels(self) -> None:
        assert self.world is not None
        index = wheel_regions(self.world, self._poses)     # once for both counts
        for counts, by in ((self._wheels, "class"), (self._regions, "region")):
            for k, n in counts_under(self.world, index, by).items():
                counts[k] = counts.get(k, 0) + n
        self._samples += len(self._poses)
        self._poses.clear()

    def wheel_share(self) -> dict[str, float]:
        """Of the ground-truth samples so far, the share with a wheel on each class (on a
        ``world``; empty without)."""
        if self._poses:
            self._count_wheels()
        return _shares(self._wheels, self._samples) if self._samples else {}

    def region_share(self) -> dict[str, float]:
        """As :meth:`wheel_share`, on each of the scenario's regions by id."""
        if self._poses:
            self._count_wheels()
        return _shares(self._regions, self._samples) if self._samples else {}

    def on_status(self, st: m.PlannerStatus) -> None:
        self.status = f"{st.state}: {st.reason}"
        self._keep("planner/status", st)

    def on_state(self, s: m.VehicleState) -> None:
        if self.ride:
            self.imu.append((s.header.stamp, s.linear_acceleration.z, s.angular_velocity.x,
                             s.angular_velocity.y, s.angular_velocity.z))
        self._keep("state", s)

    def on_cmd(self, c: m.TwistStamped) -> None:
        if self.ride:
            self.commands.append((c.header.stamp, c.twist.linear.x, c.twist.angular.z))
        self._keep("cmd_vel", c)

    def on_kept(self, key: str, msg: m.Message) -> None:
        self.kept[key].append(msg)

    def _keep(self, key: str, msg: m.Message) -> None:
        if key in self.kept:
            self.kept[key].append(msg)


def watch_on(bus, watch: RunWatch, deliver=None) -> CoreNode:
    """``watch`` fed from ``bus`` (each input on the bus's dispatcher, one at a time)."""
    return CoreNode(bus, watch, deliver=deliver)
