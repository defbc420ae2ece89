"""`rca sim` over real Zenoh: every sensor key at its configured rate, decodable with plain
msgpack by the documented contract; bad commands are refused and counted."""

from __future__ import annotations

import signal
import subprocess
import sys

import msgpack
import numpy as np
import pytest

from shared import messages as m
from shared.bus import Bus
from tests.conftest import loopback_config, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes

KEYS = {"sensors/imu": 200, "odom": 50, "sensors/points": 10, "sensors/camera/image": 5,
        "sensors/camera/info": 1, "clock": 10, "sim/ground_truth": 50}


def test_sim_publishes_every_key_at_its_rate(endpoint):
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                               endpoint], stderr=subprocess.DEVNULL)
    sim = subprocess.Popen([sys.executable, "-m", "services.cli", "sim", "--scenario",
                            "scene2_tactile", "--speed", "2", "--connect", endpoint],
                           stderr=subprocess.PIPE, text=True)
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            raw: dict[str, list[dict]] = {k: [] for k in KEYS}
            prefix = bus.keys.prefix + "/"

            def keep(key, payload):
                name = key[len(prefix):]
                if name in raw:   # plain msgpack: nothing of ours is needed to read the wire
                    raw[name].append(msgpack.unpackb(payload))

            bus.subscribe_raw(bus.keys.all, keep)
            stats = []
            bus.subscribe("stats/sim", stats.append)
            assert wait_until(lambda: "sim" in bus.alive(0.5), 20)
            assert wait_until(lambda: len(raw["sensors/camera/image"]) >= 12, 30)
            cmd = bus.publisher("cmd_vel")
            cmd.put(m.TwistStamped(header=m.Header(stamp=0), twist=m.Twist(
                linear=m.Vector3(x=0.5))))                   # computed seconds of sim time ago
            bus.session.put(bus.keys["cmd_vel"], b"\x01 not a command")   # garbage
            assert wait_until(lambda: any(s.counters.get("cmd_stale") == 1 and
                                          s.keys["cmd_vel"].decode_errors == 1
                                          for s in stats if "cmd_vel" in s.keys), 10)
        sim.send_signal(signal.SIGTERM)
        assert sim.wait(timeout=10) == 0
    finally:
        for p in (sim, router):
            if p.poll() is None:
                p.kill()
                p.wait()
    for name, rate in KEYS.items():
        msgs = raw[name]
        stamps = np.array([x["header"]["stamp"] for x in msgs])
        assert len(msgs) >= 3, name
        assert np.all(np.diff(stamps) > 0), name
        measured = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        assert abs(measured - rate) / rate < 0.02, (name, measured)
    image = raw["sensors/camera/image"][-1]
    assert (image["width"], image["height"], image["encoding"]) == (1280, 1024, "rgb8")
    assert len(image["data"]) == 1280 * 1024 * 3
    info = raw["sensors/camera/info"][-1]
    k = np.frombuffer(info["k"]["data"], dtype=info["k"]["dtype"]).reshape(info["k"]["shape"])
    assert k[0, 0] == 800.0 and info["width"] == 1280
    pts = raw["sensors/points"][-1]["points"]
    assert pts["dtype"] == "float32" and pts["shape"][1] == 3
    assert len(pts["data"]) == pts["shape"][0] * 12
