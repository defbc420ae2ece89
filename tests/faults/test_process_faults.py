"""Faults that need a stack of their own: the recorder's disk filling up, and strangers on
the secure bus."""

from __future__ import annotations

import contextlib
import json
import math
import resource
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from shared import messages as m
from shared import security
from shared.bus import Bus, RequestError
from shared.mcapio import read, read_metadata
from shared.transport import zenoh_config
from tests.conftest import free_port, loopback_config, read_until, wait_until
from tests.faults.conftest import path_length, xy
from tests.stack import ROOT, SCENE, Up

pytestmark = [pytest.mark.integration, pytest.mark.realtime]  # the stack as processes

LIMIT = 4_000_000      # bytes: the recorder's file-size limit, standing in for a full disk


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


@contextlib.contextmanager
def _recorder_on_a_router(out, *extra: str, **popen):
    """A router and ``rca recorder --autostart`` on it as processes, recording into ``out``:
    yields (endpoint, the recorder's process) once it records; both killed at the end if
    still running."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                               endpoint], stderr=subprocess.DEVNULL, cwd=ROOT)
    recorder = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "recorder", "--out", str(out), "--autostart",
         "--connect", endpoint, *extra], stderr=subprocess.PIPE, text=True, cwd=ROOT, **popen)
    try:
        read_until(recorder.stderr, "recording to")
        yield endpoint, recorder
    finally:
        for p in (recorder, router):
            if p.poll() is None:
                p.kill()
                p.wait()


def test_a_full_disk_stops_the_recording_keeps_the_file_and_the_service(tmp_path, figures):
    """Promise: when the disk is full, recording stops and says why; what was written stays
    readable; the recorder keeps answering (and exits 0 when told to stop)."""
    with _recorder_on_a_router(tmp_path, preexec_fn=_limit_file_size) as (endpoint, recorder):
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            pub = bus.publisher("sensors/points", block=True)
            assert wait_until(lambda: pub.matched, 10)
            rng = np.random.default_rng(0)
            sent, t0 = 0, time.monotonic()

            def status():
                return bus.request("recorder/control", m.RecorderRequest(
                    header=m.Header(stamp=0)), timeout=2.0)

            def flushed(before: int) -> bool:
                """The file grew (a chunk was written), or the recorder gave up."""
                nonlocal failed
                try:
                    return status().bytes > before
                except RequestError as exc:
                    failed = str(exc)
                    return True

            # ten clouds (480 kB), then wait for the chunk to reach the file: several chunks
            # are written before the 4 MB limit, as a vehicle's steady stream would
            failed = None
            while failed is None and time.monotonic() - t0 < 60:
                before = status().bytes
                for _ in range(10):
                    pub.put(m.PointCloud(header=m.Header(stamp=sent * 100_000_000),
                                         points=rng.random((4000, 3), dtype="float32")))
                    sent += 1
                assert wait_until(lambda b=before: flushed(b), 10), "no chunk was written"
            assert failed is not None, "the recorder never noticed the full disk"
            try:                  # the service still answers, with the reason
                status()
                still = "recording"
            except RequestError as exc:
                still = str(exc)
        recorder.terminate()
        rc = recorder.wait(timeout=20)
    [path] = list(tmp_path.glob("*.mcap"))
    records = list(read([path]))
    figures["recorder disk full (a 4 MB file-size limit)"] = {
        "clouds sent": sent, "readable messages": len(records),
        "file bytes": path.stat().st_size, "reason": failed.split(": ", 1)[-1]}
    assert "File too large" in failed and "not recording" in still
    assert len(records) > 10 and path.stat().st_size <= LIMIT
    assert rc == 0


def test_the_disk_floor_stops_the_recording_whole_and_says_so(tmp_path, figures):
    """Promise: at ``[recorder] min_free_gb`` the recorder closes its file whole and says
    "recording stopped: disk below N GB" in its status reply and its stats (``rca status``
    shows it), and ``rca record start`` refuses below the floor.  The floor is set 20 MB
    below the disk's free space at start, so some MB of clouds reach it (or, with the
    suite writing beside it, less)."""
    import shutil

    floor_gb = (shutil.disk_usage(tmp_path).free - 20_000_000) / 1e9
    config = tmp_path / "floor.toml"
    config.write_text(f"[recorder]\nmin_free_gb = {floor_gb!r}\nflush_interval_s = 0.1\n")
    out = tmp_path / "sessions"
    with _recorder_on_a_router(out, "--config", str(config)) as (endpoint, recorder):
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            pub = bus.publisher("sensors/points", block=True)
            assert wait_until(lambda: pub.matched, 10)

            def ask(op: str = "status") -> m.RecorderReply:
                return bus.request("recorder/control", m.RecorderRequest(
                    header=m.Header(stamp=0), op=op), timeout=2.0)

            rng = np.random.default_rng(0)
            sent = 0
            while ask().recording and sent < 2000:      # 96 MB at most
                before = ask().bytes
                for _ in range(10):        # 480 kB, then wait for it to reach the file
                    pub.put(m.PointCloud(header=m.Header(stamp=sent * 100_000_000),
                                         points=rng.random((4000, 3), dtype="float32")))
                    sent += 1
                assert wait_until(lambda b=before: not ask().recording or ask().bytes > b, 10)
            reply = ask()
            assert not reply.recording, "the floor never stopped the recording"
            assert reply.stopped == f"recording stopped: disk below {floor_gb:.3g} GB"
            with pytest.raises(RequestError, match=f"cannot record: disk below {floor_gb:.3g} GB"):
                ask("start")
            status = subprocess.run([sys.executable, "-m", "services.cli", "status",
                                     "--connect", endpoint], capture_output=True, text=True,
                                    cwd=ROOT, timeout=60).stdout
        recorder.terminate()
        rc = recorder.wait(timeout=20)
    [path] = list(out.glob("*.mcap"))
    meta, _ = read_metadata(path)
    records = list(read([path]))
    figures["recorder at its disk floor (20 MB below the free space at start)"] = {
        "clouds sent": sent, "readable messages": len(records), "said": reply.stopped,
        "file MB": round(path.stat().st_size / 1e6, 2)}
    assert "rca.drops" in meta                     # closed as a stop closes it: whole
    assert len(records) == reply.messages > 0
    assert f"recorder disk: recording stopped: disk below {floor_gb:.3g} GB" in status
    assert rc == 0


def _connects(cfg, tls: dict | None = None) -> bool:
    conf = zenoh_config(cfg)
    if tls is not None:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    try:
        zenoh.open(conf).close()
        return True
    except zenoh.ZError:
        return False


def test_strangers_on_the_secure_stack_cannot_drive_stop_or_forge(tmp_path, figures):
    """Promise: with ``rca up --secure`` only the planner's cmd_vel reaches the base and only
    the user's estop and goal count; a viewer (a valid certificate of the wrong identity)
    is ignored, and a client without one cannot connect at all."""
    certs = tmp_path / "certs"
    security.init_certs(certs, sim=True)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with Up(tmp_path, endpoint, "--backend", "geometric", "--record", str(tmp_path / "rec"),
            scene=SCENE, certs=str(certs)) as up:
        viewer, truth = up.watch.bus, up.watch.truth      # the viewer: it may watch, no more
        cmd, estop = viewer.publisher("cmd_vel"), viewer.publisher("estop")
        health = viewer.session.liveliness().declare_token(viewer.keys.health("ghost"))
        try:
            assert wait_until(lambda: len(truth) > 50, 30), "the viewer sees nothing"
            t0, n = time.monotonic(), 0
            while time.monotonic() - t0 < 4.0:   # 2 m/s, steering, estop toggles: one per
                seen = len(truth)                # sample of the sim's truth (50 Hz)
                cmd.put(m.TwistStamped(header=m.Header(stamp=truth[-1].header.stamp),
                                       twist=m.Twist(linear=m.Vector3(x=2.0),
                                                     angular=m.Vector3(z=1.0))))
                estop.put(m.EStop(header=m.Header(stamp=0), engaged=n % 2 == 0))
                n += 1
                assert wait_until(lambda s=seen: len(truth) > s, 5)
            operator_cfg = loopback_config(connect=endpoint, mode="client")
            operator_cfg.zenoh.certs = str(certs)
            with Bus(operator_cfg, "operator", stats=False, identity="operator") as other:
                alive = set(other.alive(1.0))     # the viewer's own session sees its token
            port = endpoint.rsplit(":", 1)[1]
            plain_ok = _connects(loopback_config(connect=f"tcp/127.0.0.1:{port}", mode="client"))
            anonymous = loopback_config(connect=endpoint, mode="client")
            anonymous_ok = _connects(anonymous, {"root_ca_certificate": str(certs / "ca" / "ca.pem")})
        finally:
            health.undeclare()
        assert up.proc.wait(timeout=120) == 0, up.log()     # it reached its goal regardless
    speeds = [math.dist(xy(a), xy(b)) / ((b.header.stamp - a.header.stamp) * 1e-9)
              for a, b in zip(truth[::10], truth[10::10])]
    figures["strangers on the secure stack (viewer certificate; no certificate)"] = {
        "stranger commands sent": n, "peak speed m/s": round(max(speeds), 2),
        "path m": round(path_length(truth), 1), "forged health token shown": "ghost" in alive,
        "plain TCP connected": plain_ok, "TLS without a certificate connected": anonymous_ok}
    assert max(speeds) <= 1.05          # the planner's own pace, never the stranger's 2 m/s
    assert "ghost" not in alive and not plain_ok and not anonymous_ok
    # the recorder, as itself on the secure bus, names the model that served the session
    [path] = (tmp_path / "rec").glob("*.mcap")
    assert read_metadata(path)[0]["rca.models"] == {"geometric": "geometric"}
