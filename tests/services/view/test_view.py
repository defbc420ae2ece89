"""``rca view`` against a WebSocket client speaking foxglove.sdk.v1: the channels it
advertises, live messages on subscribe, and a goal published from the app reaching the
bus.  The mapping is the one ``rca export foxglove`` writes (tests/services/test_cli.py)."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from shared import messages as m
from shared.bus import Bus
from tests.conftest import free_port, loopback_config, read_until, wait_until
from tests.stack import ROOT

pytestmark = pytest.mark.integration   # closed-loop drives and real processes: `make test` only

websockets = pytest.importorskip("websockets")
RCA = [sys.executable, "-m", "services.cli"]


def _messages(stamp: int) -> list[tuple[str, m.Message]]:
    pixels = np.zeros((1024, 1280, 3), np.uint8)
    cost = np.full((80, 80), 0.3, np.float32)
    return [
        ("sensors/camera/image", m.Image.from_array(
            m.Header(stamp=stamp, frame_id="camera_optical"), pixels)),
        ("terrain/costmap", m.Costmap(header=m.Header(stamp=stamp, frame_id="base_link"),
                                      resolution=0.1, origin_x=0.0, origin_y=-4.0, cost=cost,
                                      backend="rca")),
        ("odom", m.Odometry(header=m.Header(stamp=stamp, frame_id="odom"),
                            pose=m.Pose(position=m.Vector3(x=1.0), orientation=m.Quaternion()))),
        ("planner/path", m.Path(header=m.Header(stamp=stamp, frame_id="odom"),
                                poses=np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0]]))),
    ]


async def _session(port: int, publish, goals) -> dict:
    """Connect, wait for the advertised channels, subscribe to three, read a message of
    each, then publish a goal as the app would, then an estop, and read the base's
    confirmation."""
    # close_timeout: the server does not always answer the close frame, and the client
    # would wait its default 10 s for it (half the runs here took 12 s, not 2)
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  close_timeout=1) as ws:
        channels: dict[str, dict] = {}
        info = None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 30
        wanted = ("rca/wheelchair/sensors/camera/image", "rca/wheelchair/terrain/costmap",
                  "/tf")
        advertised = (*wanted, "rca/wheelchair/planner/path/scene", "/rca/estop/confirmation")
        while not all(w in channels for w in advertised):
            publish()
            try:
                raw = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                assert loop.time() < deadline, f"advertised only {sorted(channels)}"
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(wanted)]}))
        got: dict[int, bytes] = {}
        while len(got) < len(wanted):
            publish()        # again after a quiet second: the first may beat the subscription
            try:
                raw = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                assert loop.time() < deadline + 10, f"messages only on {sorted(got)}"
                continue
            if isinstance(raw, bytes) and raw[0] == 0x01:          # message data
                sub, _t = struct.unpack_from("<IQ", raw, 1)
                got[sub] = raw[13:]
        # the app publishes a goal (ClientPublish)
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 7, "topic": "/rca/goal", "encoding": "json", "schemaName": "rca.Goal"}]}))
        body = json.dumps({"x": 4.5, "y": -1.0}).encode()
        for _ in range(50):               # until the server has taken the advertisement
            await ws.send(b"\x01" + struct.pack("<I", 7) + body)
            if await asyncio.to_thread(wait_until, lambda: bool(goals), 0.2):
                break
        # an estop from the app, and what the base says to it
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 9, "channelId": channels["/rca/estop/confirmation"]["id"]}]}))
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 8, "topic": "/rca/estop", "encoding": "json", "schemaName": "rca.EStop"}]}))
        confirmation = None
        while confirmation is None:
            await ws.send(b"\x01" + struct.pack("<I", 8) + json.dumps({"engaged": True}).encode())
            try:
                raw = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                assert loop.time() < deadline + 30, "no confirmation of the estop"
                continue
            if isinstance(raw, bytes) and raw[0] == 0x01 and \
                    struct.unpack_from("<I", raw, 1)[0] == 9:
                confirmation = json.loads(raw[13:])
        return {"info": info, "channels": channels, "got": got, "wanted": wanted,
                "confirmation": confirmation}


def test_a_foxglove_client_sees_the_channels_and_live_messages_and_can_send_a_goal():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    router = subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL,
                              cwd=ROOT)
    view = subprocess.Popen(RCA + ["view", "--connect", endpoint, "--port", str(port),
                                   "--allow-publish"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        read_until(view.stdout, "rca view: ws://")
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            goals: list[m.Goal] = []
            bus.subscribe("goal", goals.append)
            latched: list[m.EStop] = []                  # the tester is the base: it latches
            bus.subscribe("estop", latched.append)
            bus.queryable("base/estop", lambda q: m.EStop(
                header=m.Header(stamp=stamp[0]), engaged=bool(latched) and latched[-1].engaged,
                reason=latched[-1].reason if latched else ""))
            stamp = [1_000_000_000]
            pubs = {k: bus.publisher(k) for k, _ in _messages(0)}
            assert wait_until(lambda: all(p.matched for p in pubs.values()), 20)

            def publish():
                stamp[0] += 600_000_000               # past the camera decimation (2 Hz)
                for key, msg in _messages(stamp[0]):
                    pubs[key].put(msg)

            out = asyncio.run(_session(port, publish, goals))
            assert wait_until(lambda: goals, 10), "the app's goal did not reach the bus"
    finally:
        for p in (view, router):
            p.terminate()
            p.wait(timeout=20)
    assert out["info"]["name"] == "rca"
    assert "clientPublish" in out["info"]["capabilities"]
    ch = out["channels"]
    assert ch["rca/wheelchair/sensors/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert ch["rca/wheelchair/terrain/costmap"]["schemaName"] == "foxglove.Grid"
    assert ch["/tf"]["schemaName"] == "foxglove.FrameTransform"
    assert ch["rca/wheelchair/planner/path/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert all(len(out["got"][i]) > 0 for i in range(len(out["wanted"])))
    assert goals[-1].point.x == pytest.approx(4.5) and goals[-1].point.y == pytest.approx(-1.0)
    # stamped in the stack's sensor time (the newest stamp the view saw), not the wall clock
    assert 1_000_000_000 < goals[-1].header.stamp <= stamp[0]
    # the base's answer to the app's estop, not an echo of the request
    c = out["confirmation"]
    assert c["confirmed"] is True and c["engaged"] is True and c["requested"] is True
    assert c["reason"] == "from Foxglove" and c["stamp"] >= 1_000_000_000
