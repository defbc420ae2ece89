"""The key table: one entry per key, models and docs in step."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.tools.keys import markdown_table
from shared import messages as m
from shared.keys import TOPICS, Keys, topic

DOC = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"


def test_docs_show_the_table_in_code():
    text = DOC.read_text()
    start = text.index("<!-- keys:begin -->") + len("<!-- keys:begin -->")
    assert text[start:text.index("<!-- keys:end -->")].strip() == markdown_table()


def test_every_key_has_one_model_and_the_design_keys_exist():
    names = [t.name for t in TOPICS]
    assert len(names) == len(set(names))
    for name in ["sensors/imu", "sensors/camera/image", "sensors/camera/info", "sensors/points",
                 "odom", "state", "state/spectrum", "comfort", "terrain/costmap",
                 "terrain/image_cost", "terrain/backend", "terrain/infer", "goal", "cmd_vel",
                 "planner/path", "recorder/control", "health/{service}", "stats/{service}"]:
        assert name in names
    for t in TOPICS:
        if t.kind == "liveliness":
            assert t.model is None
        else:
            assert issubclass(t.model, m.Message)
        assert (t.request is not None) == (t.kind == "query")


def test_keys_are_built_from_the_vehicle_id():
    keys = Keys("chair-7")
    assert keys["sensors/imu"] == "rca/chair-7/sensors/imu"
    assert keys.stats("terrain") == "rca/chair-7/stats/terrain"
    assert keys.health("planner") == "rca/chair-7/health/planner"
    assert keys.all == "rca/chair-7/**"
    assert keys.name_of("rca/chair-7/odom") == "odom"
    assert topic("stats/terrain").model is m.Stats
    with pytest.raises(KeyError):
        keys["sensors/sonar"]
    for bad in ("", "a/b", "a*", "x y"):
        with pytest.raises(ValueError):
            Keys(bad)
