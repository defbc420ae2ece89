"""`rca estimator` over real Zenoh: a replayed ride in, state/spectrum/comfort out; the
published spectra, recorded to MCAP and recomputed offline from the recorded states, agree."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from fixtures.ride import Ride
from shared import messages as m
from shared.bus import Bus
from shared.codec import decode
from shared.keys import topic
from shared.spectra import windows_from_states
from tests.conftest import loopback_config, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes


def write_mcap(path, received: list[tuple[str, bytes]], keys) -> None:
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(library="rca-tests")
        channels = {}
        for i, (key, payload) in enumerate(received):
            if key not in channels:
                model = topic(keys.name_of(key)).model
                schema = writer.register_schema(model.__name__, "jsonschema",
                                                json.dumps(model.model_json_schema()).encode())
                channels[key] = writer.register_channel(key, "msgpack", schema)
            writer.add_message(channels[key], log_time=i, data=payload, publish_time=i)
        writer.finish()


def test_estimator_node_live_and_offline_agree(endpoint, tmp_path):
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                               endpoint], stderr=subprocess.DEVNULL)
    # the 8 s ride is sent at once: an inbox must hold all of it (the default bound, 1000
    # messages per key, is 5 s of IMU)
    estimator = subprocess.Popen([sys.executable, "-m", "services.cli", "estimator", "--connect",
                                  endpoint], stderr=subprocess.PIPE, text=True,
                                 env={**os.environ, "RCA_LIMITS_INBOX_MESSAGES": "4000"})
    ride = Ride(seconds=8.0, accel_noise=0.05, gyro_noise=0.005)
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            received: list[tuple[str, bytes]] = []
            outputs = {bus.keys[n] for n in ("state", "state/spectrum", "comfort")}
            bus.subscribe_raw(bus.keys.all, lambda key, payload: received.append((key, payload))
                              if key in outputs else None)
            stats = []
            bus.subscribe("stats/estimator", stats.append)
            assert wait_until(lambda: "estimator" in bus.alive(0.5), 20)
            pubs = {m.Imu: bus.publisher("sensors/imu", block=True),
                    m.Odometry: bus.publisher("odom", block=True)}
            assert wait_until(lambda: all(p.matched for p in pubs.values()), 10)
            for msg in ride.messages():
                pubs[type(msg)].put(msg)
            bus.session.put(bus.keys["sensors/imu"], b"\x00 garbage on the wire")
            n_states = lambda: sum(k == bus.keys["state"] for k, _ in received)  # noqa: E731
            assert wait_until(lambda: n_states() == 1600, 30), (
                n_states(), [{k: (v.msgs_in, v.drops, v.refused) for k, v in s.keys.items()}
                             for s in stats[-1:]])
            assert wait_until(lambda: any(s.keys.get("sensors/imu") and
                                          s.keys["sensors/imu"].decode_errors == 1
                                          for s in stats), 5)
            assert "rate_mismatches" in stats[-1].counters
        rc = (estimator.send_signal(signal.SIGTERM), estimator.wait(timeout=10))[1]
        assert rc == 0
    finally:
        for p in (estimator, router):
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=10)

    path = tmp_path / "ride.mcap"
    write_mcap(path, received, bus.keys)
    states, live = [], []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            name = bus.keys.name_of(channel.topic)
            if name == "state":
                states.append(decode(m.VehicleState, message.data, channel.topic))
            elif name == "state/spectrum":
                live.append(decode(m.Spectrum, message.data, channel.topic))
    assert len(states) == 1600 and len(live) == (1600 - 256) // 128 + 1
    offline = windows_from_states(states)
    assert [w.start_stamp for w in offline] == [s.start_stamp for s in live]
    assert max(np.abs(w.amplitudes - s.amplitudes).max() for w, s in zip(offline, live)) <= 1e-6


def test_estimator_on_a_live_simulator(endpoint):
    """sim -> estimator over the router: the three keys at their rates, in sensor time."""
    rca = [sys.executable, "-m", "services.cli"]
    procs = [subprocess.Popen(rca + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL)]
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            got = {"state": [], "state/spectrum": [], "comfort": []}
            for name, sink in got.items():
                bus.subscribe(name, sink.append)
            procs.append(subprocess.Popen(rca + ["estimator", "--connect", endpoint]))
            assert wait_until(lambda: "estimator" in bus.alive(0.5), 20)
            procs.append(subprocess.Popen(rca + ["sim", "--scenario", "tour", "--speed", "3",
                                                 "--connect", endpoint]))
            assert wait_until(lambda: len(got["comfort"]) >= 8, 40)
        stamps = np.array([s.header.stamp for s in got["state"]])
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        assert abs(rate - 200) < 2 and np.all(np.diff(stamps) == 5_000_000)
        assert all(s.orientation_source == "odometry" for s in got["state"][50:])
        spectra = got["state/spectrum"]
        assert len(spectra) >= 4
        assert {s.end_stamp - s.start_stamp for s in spectra} == {255 * 5_000_000}
        comfort = [c.header.stamp for c in got["comfort"]]
        assert set(np.diff(comfort)) == {500_000_000}
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=10) == 0
