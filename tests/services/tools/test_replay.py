"""What ``rca replay`` sends again."""

from __future__ import annotations

from services.tools.replay import replayed


def test_a_replay_never_resends_commands_unless_named_one_by_one():
    for name in ("estop", "goal", "cmd_vel"):
        assert not replayed(name, ["**"])
        assert not replayed(name, ["*"])
        assert replayed(name, ["sensors/**", name])
    assert replayed("sensors/imu", ["**"]) and replayed("odom", ["**"])
    assert not replayed("sensors/imu", ["odom"])
    assert not replayed("stats/terrain", ["**"]) and not replayed("health/sim", ["health/sim"])
