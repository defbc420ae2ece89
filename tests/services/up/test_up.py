"""``rca up`` end to end: real processes on a real Zenoh router, supervised."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.planner.config import PlannerSettings
from services.planner.core import Smoother
from shared.mcapio import info, read, read_metadata
from tests.conftest import free_port, wait_until
from tests.stack import Up, stack_pids

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes

ROOT = Path(__file__).parents[3]


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_port()}"


def test_up_reaches_the_goal_swaps_backend_live_and_records_every_key(tmp_path, endpoint):
    with Up(tmp_path, endpoint, "--backend", "geometric", "--record",
            str(tmp_path / "rec")) as up:
        watch = up.watch
        assert wait_until(watch.driving, 30)
        status = subprocess.run([sys.executable, "-m", "services.cli", "status", "--connect",
                                 endpoint, "--wait", "1.5"], capture_output=True, text=True,
                                cwd=ROOT, timeout=30)
        assert status.returncode == 0, status.stdout + status.stderr
        for service in ("estimator", "terrain", "planner", "recorder", "sim"):
            assert any(line.startswith(service) and " yes " in line
                       for line in status.stdout.splitlines()), status.stdout
        assert "terrain backend: geometric" in status.stdout
        swap = subprocess.run([sys.executable, "-m", "services.cli", "backend", "rca",
                               "--connect", endpoint], capture_output=True, text=True,
                              cwd=ROOT, timeout=60)
        assert swap.returncode == 0, swap.stdout + swap.stderr
        assert up.proc.wait(timeout=120) == 0, up.log()
    names = [c.backend for c in watch.costmaps]
    assert "geometric" in names and "rca" in names
    first_rca = names.index("rca")
    stamps = [c.header.stamp for c in watch.costmaps]
    # costmaps kept flowing through the swap: no gap longer than 2 frames (5 Hz)
    assert max(b - a for a, b in zip(stamps[first_rca - 5:], stamps[first_rca - 4:])) < 0.45e9
    text = up.log()
    assert "goal reached" in text and "rca replay" in text
    assert "a wheel on, of the time: " in text       # counted as the run went
    [path] = list((tmp_path / "rec").glob("*.mcap"))
    got = info([path])
    keys = {k.split("/", 2)[2] for k in got.channels}
    for key in ("sensors/imu", "sensors/camera/image", "sensors/camera/info", "sensors/points",
                "odom", "clock", "sim/ground_truth", "state", "state/spectrum", "comfort",
                "terrain/costmap", "terrain/image_cost", "goal", "cmd_vel", "planner/path",
                "planner/status", "stats/terrain", "stats/planner"):
        assert key in keys, key
    assert got.complete
    # nothing is lost between the stack and the file: every costmap this test saw within the
    # span the recording covers is in it (a CI run once lacked 3 of 85, uncounted)
    recorded = {r.publish_time for r in read([path]) if r.topic.endswith("/terrain/costmap")
                and r.valid}
    span = [s for s in stamps if min(recorded) <= s <= max(recorded)]
    assert len(span) > 20 and not set(span) - recorded, sorted(set(span) - recorded)
    assert read_metadata(path)[0]["rca.missing"] == {}     # by the publishers' own count
    # the session names the models that made its costmaps, before and after the swap
    served = read_metadata(path)[0]["rca.models"]
    assert served["geometric"] == "geometric"
    assert [b for i, b in served.items() if i.startswith("rca.onnx@")] == ["rca"], served


def test_a_killed_terrain_service_stops_the_chair_is_restarted_and_driving_resumes(
        tmp_path, endpoint):
    # a restarted terrain service is back within about 0.6 s of sensor time: a costmap
    # timeout of 0.25 s makes the gap one the planner must stop for, whatever the load
    config = tmp_path / "vehicle.toml"
    config.write_text("[planner]\ncostmap_timeout = 0.25\n")
    with Up(tmp_path, endpoint, "--backend", "geometric", "--config", str(config)) as up:
        watch = up.watch
        assert wait_until(lambda: watch.driving() and len(watch.costmaps) > 5, 30)
        os.kill(stack_pids(endpoint)["terrain"], signal.SIGKILL)
        last = watch.costmaps[-1].header.stamp
        assert wait_until(lambda: any(s.state == "stopped" and "costmap" in s.reason
                                      for s in watch.status if s.header.stamp > last), 10)
        stop = next(s for s in watch.status if s.header.stamp > last and s.state == "stopped")
        # the planner stops within its costmap timeout (plus one 20 Hz cycle) of the last
        # costmap it had (its status says which: this watcher may have missed the last one)
        assert stop.costmap_stamp is not None and stop.costmap_stamp >= last
        assert stop.header.stamp - stop.costmap_stamp <= 0.30e9
        assert wait_until(lambda: "terrain exited" in up.log(), 10)
        assert wait_until(lambda: any(c.header.stamp > last for c in watch.costmaps), 30)
        back = next(c.header.stamp for c in watch.costmaps if c.header.stamp > last)
        assert up.proc.wait(timeout=120) == 0, up.log()
    # while the terrain was down the chair braked toward a stand: hardly faster than when
    # the planner saw the costmap go stale, then on its stop curve (1.2 m/s², 6 m/s³),
    # however long the restart took (the curve's tail is slow: a mean deceleration over
    # the window depends on when the terrain came back)
    down = [c for c in watch.cmds if stop.header.stamp <= c.header.stamp < back]
    speeds = [c.twist.linear.x for c in down]
    peak = int(np.argmax(speeds))
    assert speeds[peak] <= speeds[0] + 0.05
    assert all(b <= a + 1e-9 for a, b in zip(speeds[peak:], speeds[peak + 1:]))
    s = PlannerSettings()
    curve = Smoother(s.max_accel, s.max_jerk)
    curve.value = speeds[peak]
    for cmd in down[peak + 1:]:          # one command a cycle, each a cycle's braking
        expected = curve.step(0.0, 1.0 / s.rate_hz, s.stop_accel, s.stop_jerk)
        assert cmd.twist.linear.x <= expected + 0.02
    assert "restarted (1/3)" in up.log()
