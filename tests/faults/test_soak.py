"""The chaos soak, short: ``bench/soak.py`` for 45 s (the secure stack recording, goals 12 m
apart driven back and forth, each of the four services killed once, the estop once), and
what it promises over a day: every kill is restarted and serves again, the goals are
reached, the base confirms the estop, every part of the recording reads back and only a
recorder's kill leaves a gap in it; and at the end ``rca up`` stops on SIGINT with every
process and closes the recording.  (``docs/reliability.md`` has the 30-minute run.)"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import free_port
from tests.stack import ROOT

SOAK_SCENE = str(ROOT / "tests" / "data" / "soak.toml")

pytestmark = [pytest.mark.integration, pytest.mark.realtime]   # the stack as processes


def test_a_short_soak_restarts_every_kill_and_keeps_the_recording(tmp_path, figures):
    out = tmp_path / "soak.json"
    # 45 s, a kill every 10 s (the estop at 27.5 s, between the second kill and the third):
    # a 12 m leg leaves room to reach a goal (2 were reached in a run here); the last kill
    # (at 40 s) has the soak's 30 s of grace to come back
    done = subprocess.run([sys.executable, "-m", "bench.soak", "--minutes", "0.75",
                           "--kill-every", "10", "--scenario", SOAK_SCENE,
                           "--port", str(free_port()), "--json",
                           str(out), "--keep", str(tmp_path / "run")], cwd=ROOT,
                          capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads(out.read_text())
    figures["soak, 45 s, a kill every 10 s"] = {
        "kills": [(k["service"], k.get("back_s"), k.get("stood_s")) for k in report["kills"]],
        "goals reached": report["goals_reached"], "estop": report["estop"],
        "recording gaps": report["recording"]["gaps"]}
    kills = report["kills"]
    assert sorted(k["service"] for k in kills) == ["estimator", "planner", "recorder", "terrain"]
    assert all(k.get("back_s") is not None and k["back_s"] < 30 for k in kills), kills
    assert report["goals_reached"] >= 1
    estop = report["estop"]
    assert estop["base says engaged"] and estop["base says released"]
    assert estop["planner says"] == "estop engaged"
    rec = report["recording"]
    assert rec["parts"] and all(p["messages"] > 0 and p["invalid"] == 0 for p in rec["parts"])
    assert len(rec["parts"]) == 2                      # the recorder's kill: a second part
    assert all(g["after kill of"] == "recorder" for g in rec["gaps"]), rec["gaps"]
    assert report["stop"] == {"rca up exit code": 130, "every process stopped": True,
                              "left running": []}
    assert rec["parts"][-1]["complete"]            # the restarted recorder closed its file
