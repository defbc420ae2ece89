"""The stack over real Zenoh: sim, estimator, terrain (geometric) and planner drive to a goal."""

from __future__ import annotations

import signal
import subprocess
import sys

from shared import messages as m
from shared.bus import Bus
from tests.conftest import loopback_config, wait_until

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
            assert wait_until(lambda: any(s.state == "goal_reached" for s in status), 60)
            assert not any(t.blocked for t in truth)
            assert abs(truth[-1].pose.position.x - 12.0) < 0.5
            assert max(abs(c.twist.linear.x) for c in cmds) <= 1.0
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=15) == 0
