"""The view's core alone: what goes to the app and at what rate, and what the app may put."""

from __future__ import annotations

import json

import pytest

from services.view.core import Confirm, ViewCore, Viewed
from shared import messages as m


def state(stamp: int) -> m.VehicleState:
    return m.VehicleState(header=m.Header(stamp=stamp, frame_id="odom"), position=m.Vector3(),
                          orientation=m.Quaternion(), angular_velocity=m.Vector3(),
                          linear_acceleration=m.Vector3())


def test_the_state_is_decimated_by_sensor_time_and_stats_keep_their_service():
    core = ViewCore(camera_hz=2.0, state_hz=20.0)
    shown = [core.on_message("state", state(i * 5_000_000)) for i in range(100)]   # 200 Hz
    assert sum(len(s) for s in shown) == 10                  # 0.5 s at 20 Hz: every 10th
    assert shown[0] == [Viewed("state", state(0))] and shown[1] == []
    stats = m.Stats(header=m.Header(stamp=7), service="terrain", interval_s=1.0, keys={})
    assert core.on_message("stats/*", stats) == [Viewed("stats/terrain", stats)]
    assert core.now == 495_000_000


def test_the_app_puts_goals_and_estops_in_sensor_time_or_is_told_why_not():
    core = ViewCore(camera_hz=2.0, state_hz=20.0)
    with pytest.raises(ValueError, match="no sensor time"):
        core.from_app("/rca/goal", b'{"x": 1, "y": 2}')
    core.on_message("state", state(42))
    [goal] = core.from_app("/rca/goal", json.dumps({"x": 1.5, "y": -2}).encode())
    assert isinstance(goal, m.Goal) and (goal.point.x, goal.point.y, goal.header.stamp) == \
        (1.5, -2.0, 42)
    estop, confirm = core.from_app("/rca/estop", b'{"engaged": true}')
    assert isinstance(estop, m.EStop) and estop.engaged and confirm == Confirm(estop)
    for topic, data, says in (("/rca/goal", b"not json", "not JSON"),
                              ("/rca/goal", b"[1, 2]", "a JSON object"),
                              ("/rca/goal", b'{"x": 1}', "'y'"),
                              ("/rca/goal", b'{"x": null, "y": 0}', "not a number"),
                              ("/cmd_vel", b"{}", "not a topic")):
        with pytest.raises(ValueError, match=says):
            core.from_app(topic, data)
