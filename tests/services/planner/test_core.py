"""The planner core on synthetic worlds: a point-mass chair that follows cmd_vel exactly,
costmaps cut from a cost field, points from a height field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.config import PlannerSettings
from services.planner.core import PlannerCore
from shared import geometry
from shared import messages as m
from shared.comfort import RIDE_FULL_SCALE

GX = (np.arange(80) + 0.5) * 0.1
GY = -4 + (np.arange(80) + 0.5) * 0.1


class World:
    def __init__(self, cost=lambda x, y: np.full(x.shape, 0.1), height=None,
                 core: PlannerCore | None = None, confidence=None):
        self.cost, self.height, self.confidence = cost, height, confidence
        self.core = core or PlannerCore()
        self.x = self.y = self.yaw = 0.0
        self.v = self.w = 0.0
        self.t = 0
        self.trajectory, self.cmds, self.statuses = [], [], []
        self.costmaps = True

    def goal(self, x=None, y=None, heading=None, frame="odom"):
        self.core.on_goal(m.Goal(header=m.Header(stamp=self.t, frame_id=frame),
                                 point=m.Point2D(x=x, y=y) if x is not None else None,
                                 heading=heading))

    def _to_world(self, bx, by):
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * bx - s * by, self.y + s * bx + c * by

    def costmap(self) -> m.Costmap:
        bx, by = np.meshgrid(GX, GY)
        cost = self.cost(*self._to_world(bx, by)).astype(np.float32)
        cost[:, :10] = np.nan                          # the camera does not see under the chair
        conf = None
        if self.confidence is not None:
            conf = self.confidence(*self._to_world(bx, by)).astype(np.float32)
            conf[:, :10] = np.nan
        return m.Costmap(header=m.Header(stamp=self.t, frame_id="base_link"), resolution=0.1,
                         origin_x=0.0, origin_y=-4.0, cost=cost, backend="test",
                         confidence=conf)

    def step(self, seconds: float) -> World:
        for _ in range(int(seconds * 200)):
            st = m.VehicleState(
                header=m.Header(stamp=self.t, frame_id="odom"),
                position=m.Vector3(x=self.x, y=self.y),
                orientation=m.Quaternion.from_array(geometry.rpy_to_quat(0, 0, self.yaw)),
                angular_velocity=m.Vector3(z=self.w), linear_acceleration=m.Vector3())
            for o in self.core.on_state(st):
                if isinstance(o, m.TwistStamped):
                    self.v, self.w = o.twist.linear.x, o.twist.angular.z
                    self.cmds.append((self.t, self.v, self.w))
                elif isinstance(o, m.PlannerStatus):
                    self.statuses.append(o)
            if self.t % 200_000_000 == 0 and self.costmaps:
                self.core.on_costmap(self.costmap())
            if self.t % 100_000_000 == 0 and self.height is not None:
                px, py = np.meshgrid(np.arange(0.3, 6, 0.1), np.arange(-3, 3.01, 0.1))
                px, py = px.ravel(), py.ravel()
                pz = self.height(*self._to_world(px, py))
                self.core.on_points(m.PointCloud(header=m.Header(stamp=self.t), points=np.column_stack(
                    [px, py, pz]).astype(np.float32)))
            dt = 0.005
            self.yaw += self.w * dt
            self.x += self.v * math.cos(self.yaw) * dt
            self.y += self.v * math.sin(self.yaw) * dt
            self.t += 5_000_000
            self.trajectory.append((self.x, self.y))
        return self

    @property
    def state(self) -> str:
        return self.statuses[-1].state if self.statuses else ""


def test_straight_when_the_cost_is_uniform():
    w = World()
    w.goal(8.0, 0.0)
    w.step(20)
    assert w.state == "goal_reached"
    assert abs(w.x - 8.0) < 0.3 and max(abs(y) for _, y in w.trajectory) < 0.01


def test_around_a_costly_patch_when_a_cheap_way_exists():
    w = World(cost=lambda x, y: np.where((x > 3) & (x < 5.5) & (np.abs(y) < 1.2), 1.0, 0.05))
    w.goal(8.0, 0.0)
    w.step(30)
    assert w.state == "goal_reached"
    on_patch = [(x, y) for x, y in w.trajectory if 3 < x < 5.5 and abs(y) < 1.2 - 0.35]
    assert not on_patch


@pytest.mark.parametrize("margin", [0.0, 0.1])
def test_a_wheel_keeps_its_margin_from_costly_ground(margin):
    """Costly ground from y = 0.3 m: driving straight at y = 0, the left wheels (0.28 m
    out, at the default chair's contact points) would pass 2 cm from it.  Each wheel's
    track is read ``margin`` to either side, so the chair keeps its left wheels that far
    from the edge; with no margin it drives the straight line, the wheels just clear.  (A
    heading goal: no route, whose search keeps its own distance, only the local paths.)"""
    s = PlannerSettings(margin=margin)
    w = World(cost=lambda x, y: np.where(y > 0.3, 1.0, 0.05), core=PlannerCore(s))
    w.goal(heading=0.0)
    w.step(10)
    assert w.state == "driving" and w.x > 7.0
    left = max(y for x, y in w.trajectory if 2.0 < x < 7.0) + 0.28
    assert left + margin <= 0.3 + 1e-6
    if not margin:
        assert left > 0.25                  # the straight line: it was not pushed aside


def test_never_crosses_an_obstacle():
    wall = lambda x, y: np.where((x > 3.5) & (x < 3.8) & (y < 1.0), 0.4, 0.0)   # noqa: E731
    w = World(height=wall)
    w.goal(8.0, 0.0)
    w.step(40)
    assert w.state == "goal_reached"
    half = 0.35
    assert all(not (3.5 - half < x < 3.8 + half and y < 1.0 + half) for x, y in w.trajectory)


def test_a_curb_is_an_obstacle_whatever_the_costs_say():
    curb = lambda x, y: np.where(y > 1.0, 0.12, 0.0)   # noqa: E731  lower than 0.15, a step
    w = World(height=curb)
    w.goal(6.0, 3.0)
    w.step(20)
    assert max(y for _, y in w.trajectory) < 1.0 - 0.3   # never onto the step
    assert w.x > 3.0                                      # but along it, toward the goal


def test_stops_when_every_path_is_blocked_and_says_so():
    box = lambda x, y: np.where(np.hypot(x, y) > 0.8, 0.5, 0.0)   # noqa: E731  walls all round
    w = World(height=box)
    w.goal(8.0, 0.0)
    w.step(5)
    assert w.state == "stopped" and w.statuses[-1].reason == "every path is blocked"
    assert abs(w.v) < 0.01 and w.core.counters["blocked"] > 0
    assert math.hypot(w.x, w.y) < 0.8


def test_stops_on_stale_data_and_resumes():
    w = World()
    w.goal(20.0, 0.0)
    w.step(4)
    assert w.state == "driving" and w.v > 0.5
    w.costmaps = False
    w.step(2)
    assert w.state == "stopped" and w.statuses[-1].reason == "costmap stale" and abs(w.v) < 0.01
    w.costmaps = True
    w.step(3)
    assert w.state == "driving" and w.v > 0.3


def test_stale_state_stops_it():
    core = PlannerCore()
    w = World(core=core)
    w.goal(20.0, 0.0)
    w.step(3)
    late = w.costmap()
    late.header.stamp = w.t + 500_000_000          # a costmap 0.5 s after the last state
    out = core.on_costmap(late)
    assert out and out[-1].state == "stopped" and out[-1].reason == "state stale"
    stop = out[-1].header.stamp
    assert stop == late.header.stamp
    before = len(w.statuses)
    w.step(1)                                      # states of before the late costmap, then after
    after = [s.header.stamp for s in w.statuses[before:]]
    assert after and after == sorted(after) and after[0] >= stop, \
        "an output stamped before the stop the planner already sent"
    assert after[-1] > stop                        # the states' own stamps once past it
    core.on_estop(m.EStop(header=m.Header(stamp=w.t), engaged=True, reason="test"))
    later = w.costmap()
    later.header.stamp = w.t + 500_000_000
    assert core.on_costmap(later)[-1].reason == "estop engaged"   # the estop's, as the cycles


def test_no_goal_and_estop_stop_it_and_it_resumes():
    w = World()
    w.step(1)
    assert w.state == "idle" and w.statuses[-1].reason == "no goal" and abs(w.v) < 0.01
    w.goal(20.0, 0.0)
    w.step(3)
    assert w.state == "driving"
    w.core.on_estop(m.EStop(header=m.Header(stamp=w.t), engaged=True))
    w.step(2)
    assert w.statuses[-1].reason == "estop engaged" and abs(w.v) < 0.01
    w.core.on_estop(m.EStop(header=m.Header(stamp=w.t), engaged=False))
    w.step(2)
    assert w.state == "driving"


def test_commands_respect_the_acceleration_and_jerk_limits():
    s = PlannerSettings()
    w = World(cost=lambda x, y: np.where((x > 3) & (x < 5.5) & (np.abs(y) < 1.2), 1.0, 0.05))
    w.goal(8.0, 1.5)
    w.step(30)
    t = np.array([c[0] for c in w.cmds]) * 1e-9
    for k, (a_max, j_max) in ((1, (s.max_accel, s.max_jerk)), (2, (s.max_yaw_accel,
                                                                   s.max_yaw_jerk))):
        v = np.array([c[k] for c in w.cmds])
        a = np.diff(v) / np.diff(t)
        j = np.diff(a) / np.diff(t[1:])
        assert np.abs(a).max() <= a_max + 1e-6 and np.abs(j).max() <= j_max + 1e-6
    assert max(abs(c[1]) for c in w.cmds) <= s.max_speed + 1e-9


def test_slower_on_costlier_ground():
    def speed(cost):
        w = World(cost=lambda x, y: np.full(x.shape, cost))
        w.goal(30.0, 0.0)
        return w.step(8).v
    assert speed(0.8) < 0.6 * speed(0.05)


@pytest.mark.slow                   # three drives, simulated
def test_under_the_cruise_policy_costs_steer_and_do_not_slow():
    """The paper's protocol (``speed_policy = "cruise"``): costly ground is driven at
    ``cruise_speed`` as cheap ground is, where the speed law slows on it."""
    cruise = PlannerSettings(speed_policy="cruise", cruise_speed=0.9)

    def speed(cost, settings):     # 16 s: on costly ground it first turns toward unknown
        w = World(cost=lambda x, y: np.full(x.shape, cost), core=PlannerCore(settings))
        w.goal(60.0, 0.0)
        return w.step(16).v
    assert speed(0.3, cruise) == pytest.approx(0.9, abs=1e-3)
    assert speed(0.05, cruise) == pytest.approx(0.9, abs=1e-3)
    assert speed(0.3, PlannerSettings()) < 0.75


@pytest.mark.slow                   # 40 s of driving, simulated
def test_the_speed_law_holds_the_expected_ride_to_its_target():
    """On uniform ground it settles where cost x full scale x (v / ride_speed)^n is the
    target; ground that rides below the target at ride_speed gets max_speed."""
    s = PlannerSettings()

    def speed(cost):      # 16 s: on costly ground it first turns toward unknown ground
        w = World(cost=lambda x, y: np.full(x.shape, cost))
        w.goal(60.0, 0.0)
        return w.step(16).v
    assert speed(0.05) == pytest.approx(s.max_speed, abs=1e-3)
    for cost in (0.3, 0.6):
        felt = cost * RIDE_FULL_SCALE * (speed(cost) / s.ride_speed) ** s.speed_exponent
        assert felt == pytest.approx(s.ride_target, rel=0.02)


@pytest.mark.slow                   # two drives, simulated
def test_unfamiliar_ground_is_driven_as_ground_of_unknown_cost():
    """Smooth-looking ground (0.1) the model does not know (confidence 0.2): the speed law
    reads it as unknown_cost; familiar ground of the same cost gets full speed."""
    s = PlannerSettings()

    def speed(confidence):
        w = World(confidence=lambda x, y: np.full(x.shape, confidence))
        w.goal(60.0, 0.0)
        return w.step(16).v
    assert speed(0.9) == pytest.approx(s.max_speed, abs=1e-3)
    felt = s.unknown_cost * RIDE_FULL_SCALE * (speed(0.2) / s.ride_speed) ** s.speed_exponent
    assert felt == pytest.approx(s.ride_target, rel=0.02)


def test_the_route_goes_round_a_short_band_of_unfamiliar_ground():
    """A 2 m band of ground the model does not know lies across the way, with familiar
    ground of the same predicted cost round it: it goes round; with the confidence not
    used (min_confidence 0) it drives straight through."""
    def band(x, y):
        return np.where((x > 3) & (x < 5) & (np.abs(y) < 1.0), 0.2, 0.95)

    def widest(min_confidence):
        w = World(confidence=band, core=PlannerCore(PlannerSettings(
            min_confidence=min_confidence)))
        w.goal(10.0, 0.0)
        lateral = []
        while w.x < 8.0 and w.t < 60e9:
            w.step(0.2)
            if 3.0 < w.x < 5.0:
                lateral.append(abs(w.y))
        return min(lateral)
    assert widest(0.5) > 0.9          # every point in the band at its edge or beyond
    assert widest(0.0) < 0.3


def test_memory_keeps_a_patch_out_of_view_and_lets_it_decay():
    # no comfort weight: it drives straight across the band (this is about the memory, not
    # about whether a band of 1.8 m/s² is worth a search for a way round)
    core = PlannerCore(PlannerSettings(decay_time=6.0, comfort_weight=0.0))
    w = World(cost=lambda x, y: np.where((x > 2) & (x < 3), 0.9, 0.1), core=core)
    w.goal(30.0, 0.0)
    while w.x < 3.5:                              # until the chair has passed x = 3
        w.step(0.25)
    seen = core.cost.read(np.array([2.5]), np.array([0.0]), w.t, int(6e9))
    assert seen[0] == pytest.approx(0.9)          # behind, out of the camera's view, remembered
    gone = core.cost.read(np.array([2.5]), np.array([0.0]), w.t + int(6e9), int(6e9))
    assert np.isnan(gone[0])


def test_bad_costmaps_and_goals_are_refused_and_counted():
    core = PlannerCore()
    w = World(core=core)
    w.goal(8.0, 0.0)
    w.step(1)
    bad = w.costmap()
    bad.cost = np.full((80, 80), 5.0, np.float32)
    assert core.on_costmap(bad) == []
    wrong_frame = w.costmap()
    wrong_frame.header.frame_id = "odom"
    core.on_costmap(wrong_frame)
    assert core.counters["costmaps_refused"] == 2
    core.on_goal(m.Goal(header=m.Header(stamp=0), point=m.Point2D(x=1e9, y=0)))
    assert core.counters["goals_refused"] == 1 and core.goal.point.x == 8.0


def test_heading_goals_and_joystick_directions():
    w = World()
    w.goal(heading=math.pi / 2)                   # north, in odom
    w.step(8)
    # it turns as its camera shows the ground its wheels will take (the cells beside it
    # are unknown at the start), then heads north
    assert w.state == "driving" and w.y > 2.0 and abs(w.x) < 3.0
    assert abs(w.yaw - math.pi / 2) < 0.3
    w.goal(heading=-math.pi / 2, frame="base_link")   # joystick: to the right of the chair now
    w.step(10)
    assert w.x > 2.0


def test_time_going_back_starts_it_over_with_its_goal():
    """A state stamped 1 h ahead, then the real ones again: the planner starts over from
    the real time (its cycle clock is not left an hour ahead) and drives on to its goal."""
    w = World()
    w.goal(20.0, 0.0)
    w.step(3)
    assert w.state == "driving"
    bad = m.VehicleState(header=m.Header(stamp=w.t + 3600 * 10**9, frame_id="odom"),
                         position=m.Vector3(x=w.x, y=w.y), orientation=m.Quaternion(),
                         angular_velocity=m.Vector3(), linear_acceleration=m.Vector3())
    w.core.on_state(bad)
    n = len(w.statuses)
    w.step(3)
    assert w.core.counters["time_jumps"] == 1
    assert w.state == "driving" and len(w.statuses) - n >= 50   # 20 Hz again, at once
    assert w.core.goal is not None


def test_the_estop_stops_it_at_once_and_an_unknown_one_counts_as_engaged():
    w = World()
    w.goal(20.0, 0.0)
    w.step(3)
    out = w.core.on_estop(m.EStop(header=m.Header(stamp=w.t), engaged=True))
    status = [o for o in out if isinstance(o, m.PlannerStatus)]
    assert status and status[0].reason == "estop engaged"         # not at the next cycle
    w.core.on_estop(PlannerCore.INPUTS["estop"].unknown)           # what a node starts with
    w.step(1.5)
    assert w.statuses[-1].reason == "estop state unknown" and abs(w.v) < 0.01
    w.core.on_estop(m.EStop(header=m.Header(stamp=w.t - 3_000_000_000), engaged=False))
    w.step(0.5)                                    # a release from before the engage: refused
    assert w.statuses[-1].state == "stopped" and w.core.counters["estop_releases_refused"] == 1
    w.core.on_estop(m.EStop(header=m.Header(stamp=w.t), engaged=False))
    w.step(1.0)
    assert w.statuses[-1].state == "driving"


def test_a_scan_is_placed_with_the_pose_at_its_own_stamp():
    """A lidar scan reaches the planner before the state of its stamp (the estimator comes
    later on the bus).  With the chair pitching on rough ground, placing it with the last
    state's attitude tilts flat ground by the pitch since then and walls the way off with
    steps; the scan waits for the states around its stamp and takes the pose between them."""
    core = PlannerCore()

    def state(stamp: int, pitch: float) -> m.VehicleState:
        return m.VehicleState(header=m.Header(stamp=stamp, frame_id="odom"),
                              position=m.Vector3(x=0.05 * stamp / 1e9),
                              orientation=m.Quaternion.from_array(
                                  geometry.rpy_to_quat(0, pitch, 0)),
                              angular_velocity=m.Vector3(), linear_acceleration=m.Vector3())

    pitch = math.radians(1.5)                 # in 40 ms: a castor's jolt on coarse gravel
    scan_stamp, x_then = 20_000_000, 0.05 * 0.02
    bx, by = np.meshgrid(np.arange(0.5, 6.0, 0.05), np.arange(-2.0, 2.0, 0.05))
    flat = np.column_stack([bx.ravel(), by.ravel(), np.zeros(bx.size)])   # odom z = 0
    r = geometry.quat_to_matrix(geometry.rpy_to_quat(0, pitch / 2, 0))    # halfway
    body = (flat - [x_then, 0.0, 0.0]) @ r                                 # as the lidar saw it
    core.on_state(state(0, 0.0))
    core.on_points(m.PointCloud(header=m.Header(stamp=scan_stamp),
                                points=body.astype(np.float32)))
    assert not np.isfinite(core.obstacles.ground.value).any()      # held: no state at its stamp yet
    core.on_state(state(40_000_000, pitch))
    ground = core.obstacles.ground.value[np.isfinite(core.obstacles.ground.value)]
    assert ground.size > 1000 and np.abs(ground).max() < 0.005
    assert not (core.obstacles.obstacle.value == 1.0).any()
