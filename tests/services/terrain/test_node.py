"""`rca terrain` over real Zenoh: costmaps from the simulator's camera, live backend swaps,
the infer queryable, and bad input answered without a crash."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import onnxruntime as ort
import pytest

from fixtures import onnx_models as build
from shared import messages as m
from shared.bus import Bus, RequestError
from tests.conftest import loopback_config, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes

RCA = [sys.executable, "-m", "services.cli"]


@pytest.fixture
def models(tmp_path):
    return {"rca": build.brightness_model(tmp_path / "rca.onnx", gain=4.0),
            "semantic": build.semantic_model(tmp_path / "semantic.onnx"), "dir": tmp_path}


def test_terrain_serves_swaps_and_answers(endpoint, models, tmp_path):
    config = tmp_path / "vehicle.toml"
    # a GPU first, as a chair with one is configured: on a CPU build it starts on the CPU
    config.write_text(f'[terrain]\nbackend = "rca"\nmodels_dir = "{tmp_path}"\n'
                      'providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]\n'
                      f'[terrain.models]\nrca = "{models["rca"]}"\n'
                      f'semantic = "{models["semantic"]}"\n')
    log = open(tmp_path / "terrain.log", "w")
    procs = [subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL)]
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            costmaps, image_costs, stats = [], [], []
            bus.subscribe("terrain/costmap", costmaps.append)
            bus.subscribe("terrain/image_cost", image_costs.append)
            bus.subscribe("stats/terrain", stats.append)
            procs.append(subprocess.Popen(RCA + ["terrain", "--config", str(config),
                                                 "--connect", endpoint], stderr=log))
            assert wait_until(lambda: "terrain" in bus.alive(0.5), 30)
            # the tour: asphalt then pavers 5.5 m ahead: the camera sees both
            procs.append(subprocess.Popen(RCA + ["sim", "--scenario", "tour", "--speed", "1",
                                                 "--connect", endpoint]))
            assert wait_until(lambda: len(costmaps) >= 5, 30)
            first = costmaps[-1]
            assert first.backend == "rca" and first.cost.shape == (80, 80)
            assert np.isnan(first.cost[:, :9]).all() and np.isfinite(first.cost).mean() > 0.3
            assert image_costs[-1].rows == 2 and image_costs[-1].cols == 5

            # a live swap: every frame keeps its costmap, old backend then new
            n0 = len(costmaps)
            out = subprocess.run(RCA + ["backend", "semantic", "--connect", endpoint],
                                 capture_output=True, text=True, timeout=60)
            assert out.returncode == 0 and "current: semantic" in out.stdout, out
            assert wait_until(lambda: costmaps[-1].backend == "semantic", 10)
            after = costmaps[n0 - 1:]
            names = [c.backend for c in after]
            switch = names.index("semantic")
            assert names == ["rca"] * switch + ["semantic"] * (len(names) - switch)
            # the frame after the last rca map got the first semantic one: none lost at the swap
            assert after[switch].header.stamp - after[switch - 1].header.stamp == 200_000_000

            # refusals: unknown backend, bad model, a path; the current backend keeps serving
            bad = tmp_path / "bad.onnx"
            bad.write_bytes(b"garbage")
            req = m.BackendRequest(header=m.Header(stamp=0), op="set", backend="lidar")
            with pytest.raises(RequestError, match="unknown backend 'lidar'"):
                bus.request("terrain/backend", req)
            with pytest.raises(RequestError, match="onnxruntime can open"):
                bus.request("terrain/backend", req.model_copy(update={
                    "backend": "rca", "model": "bad.onnx"}))
            with pytest.raises(RequestError, match="not by a path"):
                bus.request("terrain/backend", req.model_copy(update={
                    "backend": "rca", "model": str(bad)}))
            reply = bus.request("terrain/backend", m.BackendRequest(header=m.Header(stamp=0)))
            assert reply.current == "semantic" and set(reply.model_ids) == {"rca", "semantic"}
            n1 = len(costmaps)
            assert wait_until(lambda: len(costmaps) > n1 + 2, 5)

            # garbage and a mismatched frame: counted, and serving goes on
            # with keep=1 a newer camera frame may replace one not yet decoded (load shedding),
            # so each bad frame is sent until the service reports it
            def until(send, counted, timeout=15.0):
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    send()
                    if wait_until(counted, 0.5):
                        return True
                return False

            assert until(lambda: bus.session.put(bus.keys["sensors/camera/image"],
                                                 b"\x00\x01 not an image"),
                         lambda: any(s.keys.get("sensors/camera/image", m.KeyStats())
                                     .decode_errors >= 1 for s in stats))
            small = m.Image.from_array(m.Header(stamp=costmaps[-1].header.stamp),  # on the clock
                                       np.zeros((48, 64, 3), np.uint8))
            image_pub = bus.publisher("sensors/camera/image")
            assert until(lambda: image_pub.put(small),
                         lambda: any(s.counters.get("refused sensors/camera/image", 0) >= 1 for s in stats))
            n2 = len(costmaps)
            assert wait_until(lambda: len(costmaps) > n2 + 2, 5)

            # the inference-server face
            frame = m.Image.from_array(m.Header(stamp=42), np.full((1024, 1280, 3), 200,
                                                                   np.uint8))
            got = bus.request("terrain/infer", m.InferRequest(header=m.Header(stamp=42),
                                                              image=frame, backend="rca"))
            assert got.header.stamp == 42 and got.backend == "rca"
            assert np.nanmin(got.cost) > 0.5                 # bright: the model calls it costly
            with pytest.raises(RequestError, match="camera is 1280x1024"):
                bus.request("terrain/infer", m.InferRequest(header=m.Header(stamp=1), image=small))
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=15) == 0
        log.close()
    said = (tmp_path / "terrain.log").read_text()
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        assert "CUDAExecutionProvider not in this onnxruntime" in said, said
        assert "model rca.onnx runs on CPUExecutionProvider" in said, said


def test_a_bad_model_refuses_to_start(endpoint, tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"garbage")
    router = subprocess.Popen(RCA + ["router", "--listen", endpoint], stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run(RCA + ["terrain", "--model", str(bad), "--connect", endpoint],
                             capture_output=True, text=True, timeout=60)
    finally:
        router.send_signal(signal.SIGTERM)
        router.wait(timeout=10)
    assert out.returncode == 2 and "onnxruntime can open" in out.stderr
    assert "Traceback" not in out.stderr


def test_infer_never_sees_a_camera_change_half_done(bus_pair, models):
    """``terrain/infer`` runs while ``camera/info`` switches the camera back and forth: every
    reply is the costmap of the camera the frame fits, or the size refusal, never a mix of
    the two cameras' patch grid and projection."""
    import threading

    from services.terrain.core import TerrainCore
    from shared.camera import PinholeCamera
    from shared.wiring import CoreNode

    server, client = bus_pair
    cfg = loopback_config()
    node = CoreNode(server, TerrainCore.from_config(cfg, "rca", models["rca"]))
    cam = PinholeCamera.from_settings(cfg.camera)
    short = PinholeCamera(cam.k, cam.d, cam.width, 768, cam.base_from_camera)
    ramp = np.tile(np.linspace(0, 255, cam.width).astype(np.uint8)[None, :, None],
                   (cam.height, 1, 3))
    frame = m.Image.from_array(m.Header(stamp=7), ramp)
    expected = TerrainCore(node.core.s, cam, node.core.backend).evaluate(frame, node.core.backend)[1]
    infos = client.publisher("sensors/camera/info")
    assert wait_until(lambda: infos.matched, 10)
    stop = threading.Event()

    def flip():
        i = 0
        while not stop.is_set():
            infos.put((short if i % 2 else cam).to_info(m.Header(stamp=i)))
            i += 1
            stop.wait(0.003)

    flipper = threading.Thread(target=flip)
    flipper.start()
    answers, refusals = 0, 0
    try:
        for _ in range(60):
            try:
                got = client.request("terrain/infer", m.InferRequest(header=m.Header(stamp=7),
                                                                     image=frame), timeout=10)
            except RequestError as exc:
                assert "the camera is 1280x768" in str(exc), exc
                refusals += 1
                continue
            np.testing.assert_array_equal(got.cost, expected.cost)
            answers += 1
    finally:
        stop.set()
        flipper.join()
    assert answers + refusals == 60
