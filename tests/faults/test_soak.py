"""The chaos soak, short: ``bench/soak.py`` for 75 s (the secure stack recording, goals
back and forth, each of the four services killed once, the estop once), and what it
promises over a day: every kill is restarted and serves again, the goals are reached, the
base confirms the estop, every part of the recording reads back and only a recorder's kill
leaves a gap in it; and at the end ``rca up`` stops on SIGINT with every process and closes
the recording.  (``docs/reliability.md`` has the 30-minute run.)"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import free_port
from tests.stack import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.realtime]   # the stack as processes


def test_a_short_soak_restarts_every_kill_and_keeps_the_recording(tmp_path, figures):
    out = tmp_path / "soak.json"
    # 75 s, a kill every 17 s: the first leg (26 m) with four kills and the estop's 3 s hold
    # takes 55-60 s of sim time (60.2 s in one CI run: 60 s left no room)
    done = subprocess.run([sys.executable, "-m", "bench.soak", "--minutes", "1.25",
                           "--kill-every", "17", "--port", str(free_port()), "--json",
                           str(out), "--keep", str(tmp_path / "run")], cwd=ROOT,
                          capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads(out.read_text())
    figures["soak, 75 s, a kill every 17 s"] = {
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
