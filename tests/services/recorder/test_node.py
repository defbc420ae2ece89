"""`rca recorder` over real Zenoh with a live simulator: round trip, kill -9, SIGTERM,
Foxglove export, and a replay through the estimator that gives the live spectra."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from services.tools.export import export_foxglove
from shared import messages as m
from shared.bus import Bus, RequestError
from shared.codec import decode
from shared.mcapio import read, read_metadata
from tests.conftest import key_stats, loopback_config, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes

RCA = [sys.executable, "-m", "services.cli"]


def recorded(bus: Bus) -> int:
    """How many messages the recorder says it wrote; 0 while it does not answer (a busy
    recorder's reply can miss the query's timeout)."""
    try:
        return bus.request("recorder/control", m.RecorderRequest(header=m.Header(stamp=0))).messages
    except RequestError:
        return 0


SIM_KEYS = ("sensors/imu", "odom", "sensors/points", "sensors/camera/image", "sim/ground_truth")


class Stack:
    """Processes on one router; every one is stopped (and checked) at the end."""

    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self.procs: dict[str, subprocess.Popen] = {}
        self.start("router", "router", "--listen", endpoint)

    def start(self, name: str, *args: str) -> subprocess.Popen:
        extra = [] if args[0] == "router" else ["--connect", self.endpoint]
        self.procs[name] = subprocess.Popen(RCA + list(args) + extra + ["--log-level", "WARNING"],
                                            stderr=subprocess.PIPE, text=True)
        return self.procs[name]

    def stop(self, name: str, sig=signal.SIGTERM) -> int:
        p = self.procs.pop(name)
        p.send_signal(sig)
        return p.wait(timeout=15)

    def close(self) -> None:
        for name in list(self.procs)[::-1]:
            if self.procs[name].poll() is None:
                self.stop(name)


def bus_for(endpoint: str, vehicle: str = "wheelchair") -> Bus:
    return Bus(loopback_config(connect=endpoint, mode="client", vehicle=vehicle), "tester",
               stats=False)


def test_round_trip_garbage_sigterm_and_foxglove(endpoint, tmp_path):
    stack = Stack(endpoint)
    try:
        with bus_for(endpoint) as bus:
            seen: dict[str, list[bytes]] = {k: [] for k in SIM_KEYS}
            prefix = bus.keys.prefix + "/"
            bus.subscribe_raw(bus.keys.all, lambda key, payload: seen[key[len(prefix):]].append(
                payload) if key[len(prefix):] in seen else None)
            stats: list[m.Stats] = []
            bus.subscribe("stats/recorder", stats.append)
            stack.start("recorder", "recorder", "--out", str(tmp_path))
            assert wait_until(lambda: "recorder" in bus.alive(0.5), 20)
            out = subprocess.run(RCA + ["record", "start", "--connect", endpoint],
                                 capture_output=True, text=True, timeout=30)
            assert out.returncode == 0 and "recording" in out.stdout, out
            stack.start("sim", "sim", "--scenario", "tour", "--speed", "3")
            assert wait_until(lambda: len(seen["sensors/camera/image"]) >= 50, 60)  # 10 s
            bus.session.put(bus.keys["sensors/imu"], b"\x00 not msgpack")
            # the recorder has written the bad bytes (flagged invalid) before the status
            assert wait_until(lambda: any(st.counters.get("invalid", 0) >= 1 for st in stats), 20)
            status = bus.request("recorder/control", m.RecorderRequest(header=m.Header(stamp=0)))
            assert status.recording and status.messages > 2000 and not status.drops
            stack.stop("sim")
            assert stack.stop("recorder") == 0
    finally:
        stack.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    meta, complete = read_metadata(files[0])
    assert complete and meta["rca.drops"] == {} and meta["rca.invalid"] == {"count": "1"}
    with open(files[0], "rb") as f:                    # SIGTERM left the summary and the index
        assert make_reader(f).get_summary().statistics.message_count > 2000
    recorded: dict[str, list[bytes]] = {k: [] for k in SIM_KEYS}
    flagged = []
    for rec in read(files):
        name = rec.topic.split("/", 2)[2]
        if not rec.valid:
            flagged.append(rec.data)
        elif name in recorded:
            recorded[name].append(rec.data)
    assert flagged == [b"\x00 not msgpack"]
    for name in SIM_KEYS:
        ours, theirs = recorded[name], [p for p in seen[name] if p != b"\x00 not msgpack"]
        seqs = [decode(m.Imu if name == "sensors/imu" else m.Stamped, p).header.seq
                for p in ours]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), name      # nothing missing
        assert seqs[0] == 0                                   # recording began before the sim
        # byte-identical to what this test's own subscriber got, message by message: on a
        # loaded machine its inbox may drop a few (as any subscriber's may), the recorder's not
        model = m.Imu if name == "sensors/imu" else m.Stamped
        got = {decode(model, p).header.seq: p for p in theirs}
        compared = [(p, got[q]) for q, p in zip(seqs, ours) if q in got]
        assert len(compared) >= 0.95 * len(ours), (name, len(compared), len(ours))
        assert all(a == b for a, b in compared), name
    fox = tmp_path / "foxglove.mcap"
    assert export_foxglove([str(files[0])], str(fox)) > 2000
    with open(fox, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schemas["rca/wheelchair/sensors/camera/image"] == "foxglove.RawImage"
    assert schemas["rca/wheelchair/odom/pose"] == "foxglove.PoseInFrame"
    assert schemas["/tf"] == "foxglove.FrameTransform"
    assert schemas["rca/wheelchair/sensors/imu"] == "rca.Imu"


def test_kill_9_leaves_a_readable_file_with_bounded_loss(endpoint, tmp_path):
    stack = Stack(endpoint)
    try:
        with bus_for(endpoint) as bus:
            stack.start("recorder", "recorder", "--out", str(tmp_path), "--autostart")
            assert wait_until(lambda: "recorder" in bus.alive(0.5), 20)
            stack.start("sim", "sim", "--scenario", "tour", "--speed", "2", "--jpeg", "80")
            assert wait_until(lambda: recorded(bus) > 3000, 60)
            killed_at = time.time_ns()
            stack.stop("recorder", signal.SIGKILL)
    finally:
        stack.close()
    path = next(tmp_path.glob("*.mcap"))
    _, complete = read_metadata(path)
    assert not complete
    kept = list(read([path]))
    assert len(kept) > 2000
    assert killed_at - kept[-1].log_time < 1.0e9        # at most 1 s lost (flush every 0.5 s)
    out = subprocess.run(RCA + ["record", "recover", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "from a crashed file" in out.stdout
    fixed = Path(str(path.with_suffix("")) + ".recovered.mcap")
    with open(fixed, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == len(kept)
    info = subprocess.run(RCA + ["record", "info", str(path)], capture_output=True, text=True)
    assert "INCOMPLETE" in info.stdout and "rca/wheelchair/sensors/imu" in info.stdout


def test_replay_through_the_estimator_gives_the_live_spectra(endpoint, tmp_path):
    stack = Stack(endpoint)
    try:
        with bus_for(endpoint) as bus:
            heard: list[m.Spectrum] = []
            bus.subscribe("state/spectrum", heard.append)
            stack.start("recorder", "recorder", "--out", str(tmp_path), "--autostart")
            stack.start("estimator", "estimator")
            assert wait_until(lambda: {"recorder", "estimator"} <= set(bus.alive(0.5)), 20)
            sim = stack.start("sim", "sim", "--scenario", "tour", "--speed", "3",
                              "--duration", "6")
            assert sim.wait(timeout=60) == 0            # the sim stops by itself after 6 s
            stack.procs.pop("sim")
            # 6 s of IMU at 200 Hz make (1200 - 256) // 128 + 1 = 8 windows; the recorder
            # hears them as this test does
            assert wait_until(lambda: len(heard) >= 8, 20), len(heard)
            assert stack.stop("recorder") == 0
        path = str(next(tmp_path.glob("*.mcap")))
        live = [decode(m.Spectrum, r.data) for r in read([path])
                if r.valid and r.topic.endswith("/state/spectrum")]
        assert len(live) >= 7
        stack.stop("estimator")
        # a second estimator on another vehicle id hears the recording
        with bus_for(endpoint, vehicle="replayed") as bus:
            again = []
            bus.subscribe("state/spectrum", again.append)
            stack.start("estimator2", "estimator", "--vehicle", "replayed")
            assert wait_until(lambda: "estimator" in bus.alive(0.5), 20)
            # at 1x, as live: zenoh keeps the order within a key, not across keys, so a replay
            # much faster than real time on a loaded machine can skew odometry against the IMU
            out = subprocess.run(RCA + ["replay", path, "--rate", "1", "--topics",
                                        "sensors/imu", "odom", "--vehicle", "replayed",
                                        "--connect", endpoint],
                                 capture_output=True, text=True, timeout=120)
            assert out.returncode == 0, out.stderr
            assert wait_until(lambda: len(again) >= len(live), 30)
    finally:
        stack.close()
    assert [s.start_stamp for s in again[:len(live)]] == [s.start_stamp for s in live]
    worst = max(np.abs(a.amplitudes - b.amplitudes).max() for a, b in zip(again, live))
    peak = max(np.abs(s.amplitudes).max() for s in live)
    # float32 spectra of the same samples; on a loaded machine the replay's keys can arrive
    # in another order across IMU and odometry (above), which one CI run showed as 1.8e-6
    # against peaks near 0.1: agreement is to 1e-4 of the peak, a lost or shifted sample
    # is far more
    assert worst <= 1e-4 * peak, (worst, peak)


def test_a_stop_waits_for_the_batch_in_flight(bus_pair, tmp_path):
    """A stop that comes while the writer holds a batch: every message the recorder took is
    in the file (sessions started and stopped again and again under a full queue)."""
    from services.recorder.node import RecorderNode

    server, client = bus_pair
    node = RecorderNode(server, loopback_config(), str(tmp_path))
    pub = client.publisher("sensors/imu", block=True)
    pattern = server.keys["sensors/imu"]      # the recorder subscribes per key
    try:
        for session in range(6):
            client.request("recorder/control", m.RecorderRequest(header=m.Header(stamp=0),
                                                                 op="start"))
            assert wait_until(lambda: pub.matched, 10)
            before = key_stats(server, pattern).msgs_in
            for i in range(400):
                pub.put(m.Imu(header=m.Header(stamp=session * 1_000_000 + i),
                              angular_velocity=m.Vector3(),
                              linear_acceleration=m.Vector3(z=9.81)))
            # all 400 reached the recorder; the writer may still hold the last batch
            assert wait_until(lambda n=before + 400: key_stats(server, pattern).msgs_in >= n, 20)
            reply = client.request("recorder/control", m.RecorderRequest(
                header=m.Header(stamp=0), op="stop"))
            assert not reply.recording and reply.drops == {}
            imu = [r for r in read([reply.path]) if r.topic.endswith("/sensors/imu")]
            assert len(imu) == 400, (session, len(imu))
    finally:
        node.close()


def test_a_stop_on_a_disk_too_slow_counts_what_it_could_not_write(bus_pair, tmp_path,
                                                                  monkeypatch):
    """A stop waits ``STOP_WAIT_S`` for the queue; what a stalled disk still holds then is
    counted with the drops, in the reply and the file: written plus dropped is every sample
    the recorder took."""
    import threading

    from services.recorder import node as recorder_node

    server, client = bus_pair
    node = recorder_node.RecorderNode(server, loopback_config(), str(tmp_path))
    monkeypatch.setattr(recorder_node, "STOP_WAIT_S", 0.2)
    writing, disk_back = threading.Event(), threading.Event()
    record = node.core.record

    def stalled(key, payload, log_time):        # the first write hangs, as a dying disk does
        if not writing.is_set():
            writing.set()
            disk_back.wait(30)
        record(key, payload, log_time)

    node.core.record = stalled
    pub = client.publisher("sensors/imu", block=True)
    pattern = server.keys["sensors/imu"]

    def imu(i):
        return m.Imu(header=m.Header(stamp=i), angular_velocity=m.Vector3(),
                     linear_acceleration=m.Vector3(z=9.81))

    stop: dict = {}
    try:
        client.request("recorder/control", m.RecorderRequest(header=m.Header(stamp=0),
                                                             op="start"))
        assert wait_until(lambda: pub.matched, 10)
        before = key_stats(server, pattern).msgs_in
        pub.put(imu(1))
        assert writing.wait(10)                  # the writer holds the first sample
        for i in range(2, 201):
            pub.put(imu(i))
        assert wait_until(lambda: key_stats(server, pattern).msgs_in >= before + 200, 20)
        assert wait_until(lambda: len(node._queue) == 199, 10)    # all queued behind it
        asker = threading.Thread(target=lambda: stop.update(reply=client.request(
            "recorder/control", m.RecorderRequest(header=m.Header(stamp=0), op="stop"),
            timeout=30)))
        asker.start()
        assert wait_until(lambda: node.drops.get("sensors/imu") == 199, 10)   # gave up
        disk_back.set()
        asker.join(30)
        reply = stop["reply"]
        imu_written = [r for r in read([reply.path]) if r.topic.endswith("/sensors/imu")]
        assert len(imu_written) == 1 and reply.drops == {"sensors/imu": 199}
        meta, clean = read_metadata(reply.path)
        assert clean and meta["rca.drops"] == {"sensors/imu": "199"}
    finally:
        disk_back.set()
        node.close()


def test_autostart_that_cannot_record_exits_2_with_the_reason(endpoint, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    stack = Stack(endpoint)
    try:
        out = subprocess.run(RCA + ["recorder", "--out", str(blocker / "sessions"), "--autostart",
                                    "--connect", endpoint], capture_output=True, text=True,
                             timeout=60)
    finally:
        stack.close()
    assert out.returncode == 2, out.stderr
    assert "refusing to start recorder: cannot record" in out.stderr
    assert "Traceback" not in out.stderr
