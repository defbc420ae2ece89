"""The stack over real Zenoh: sim, estimator, terrain (geometric) and planner drive to a goal."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from shared import messages as m
from shared.bus import Bus
from tests.conftest import loopback_config, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes

RCA = [sys.executable, "-m", "services.cli"]


def test_the_stack_drives_to_the_goal_without_touching_a_curb(endpoint, tmp_path):
    scene = tmp_path / "short.toml"
    scene.write_text('name = "short"\nsize = [16.0, 8.0]\nstart = [1.5, 2.0, 0.0]\n'
                     'goals = [[12.0, 2.0]]\nbackground = "asphalt"\n'
                     '[[regions]]\nid = "kerb"\nterrain = "curb"\nrect = [0.0, 4.0, 16.0, 8.0]\n'
                     'elevation = 0.12\n'
                     '[[regions]]\nid = "gravel"\nterrain = "gravel"\nrect = [5.0, 0.0, 8.0, 2.6]\n')
    procs = [subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL)]
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            status, truth, cmds = [], [], []
            bus.subscribe("planner/status", status.append)
            bus.subscribe("sim/ground_truth", truth.append)
            bus.subscribe("cmd_vel", cmds.append)
            for args in (["estimator"], ["terrain", "--backend", "geometric"], ["planner"]):
                procs.append(subprocess.Popen(RCA + args + ["--connect", endpoint,
                                                            "--log-level", "WARNING"]))
            assert wait_until(lambda: {"estimator", "terrain", "planner"} <= set(bus.alive(0.5)),
                              30)
            procs.append(subprocess.Popen(RCA + ["sim", "--scenario", str(scene), "--speed", "1",
                                                 "--connect", endpoint, "--log-level", "WARNING"]))
            assert wait_until(lambda: any(s.state == "idle" for s in status), 20)  # no goal yet
            goal = bus.publisher("goal")
            assert wait_until(lambda: goal.matched, 10)      # the planner hears it
            goal.put(m.Goal(header=m.Header(stamp=0, frame_id="odom"),
                            point=m.Point2D(x=12.0, y=2.0)))
            # 12 s of driving (the bound was 150 s while scans were placed with a stale pose)
            assert wait_until(lambda: any(s.state == "goal_reached" for s in status), 60)
            assert not any(t.blocked for t in truth) and truth[-1].curb_contacts == 0
            assert abs(truth[-1].pose.position.x - 12.0) < 0.5
            assert max(abs(c.twist.linear.x) for c in cmds) <= 1.0
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=15) == 0


def test_a_route_search_runs_off_the_control_cycle(endpoint):
    """The core hands a search over and goes on: inputs reach it while the search runs; the
    route found comes back under the node's lock, and a route for a goal since replaced
    is dropped."""
    import threading

    import numpy as np

    from services.planner.core import PlannerCore
    from services.planner.node import PlannerNode
    from services.planner.route import Route

    def goal(x: float) -> m.Goal:
        return m.Goal(header=m.Header(stamp=0, frame_id="odom"), point=m.Point2D(x=x, y=0.0))

    with Bus(loopback_config(listen=endpoint), "planner", stats=False) as bus:
        core = PlannerCore()
        node = PlannerNode(bus, core)
        try:
            node.call("goal", core.on_goal, goal(5.0))
            started, release = threading.Event(), threading.Event()
            found = Route(points=np.array([[0.0, 0.0], [5.0, 0.0]]), cost=5.0, stamp=0)

            def slow_search():
                started.set()
                release.wait(10)
                return found

            core.route_search(slow_search, core._goal_id)
            assert started.wait(5)
            node.call("goal", core.on_goal, goal(6.0))     # delivered while it searches
            assert core.goal.point.x == 6.0 and core.route is None
            release.set()
            core.route_search(lambda: found, core._goal_id)  # one for the goal it now has
            assert wait_until(lambda: core.route is found, 5)
            assert core.counters["routes"] == 1              # the stale one was dropped
        finally:
            release.set()
            node.close()
