"""`rca router` and a service under the runner: wiring over the router, clean signal exits."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from shared import messages as m
from shared.bus import Bus
from tests.conftest import loopback_config, read_until, wait_until

pytestmark = pytest.mark.integration   # closed-loop drives and real processes: `make test` only


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def router(endpoint: str) -> subprocess.Popen:
    return start("-m", "services.cli", "router", "--listen", endpoint)


def service(endpoint: str, *extra: str) -> subprocess.Popen:
    return start("-m", "tests.services.counting_service", "--connect", endpoint, *extra)


def stop(proc: subprocess.Popen, sig=signal.SIGTERM) -> tuple[int, str]:
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err


def clean(stderr: str) -> bool:
    return not any(w in stderr for w in ("Traceback", "panicked", "Aborted", "Fatal Python"))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_router_and_service_exit_cleanly(endpoint, sig):
    r = router(endpoint)
    s = service(endpoint)
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            assert wait_until(lambda: {"router", "counting"} <= set(bus.alive(0.5)), 15)
            statuses = []
            bus.subscribe("planner/status", statuses.append)
            pub = bus.publisher("sensors/imu")
            assert wait_until(lambda: pub.matched, 10)
            for i in range(5):
                pub.put(m.Imu(header=m.Header(stamp=i), angular_velocity=m.Vector3(),
                              linear_acceleration=m.Vector3(z=9.81)))
            assert wait_until(lambda: len(statuses) == 5)
            assert statuses[-1].reason == "5 imu samples"

            rc, err = stop(s, sig)
            assert rc == 0 and clean(err), err
            assert wait_until(lambda: "counting" not in bus.alive(0.3))
        rc, err = stop(r, sig)
        assert rc == 0 and clean(err), err
    finally:
        for p in (s, r):
            if p.poll() is None:
                p.kill()


def test_a_service_is_up_only_once_its_node_is_built(tmp_path, endpoint):
    """``rca up`` starts the sim once every service is up: one announced before its node had
    subscribed (the learner, importing torch for tens of seconds on a loaded machine)
    missed the drive it was there to learn from."""
    hold = tmp_path / "hold"
    os.mkfifo(hold)
    r = router(endpoint)
    s = service(endpoint, "--hold", str(hold))
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            read_until(s.stderr, "building the node")          # its bus is open
            assert wait_until(lambda: "router" in bus.alive(0.5), 15)
            assert "counting" not in bus.alive(1.0)
            with open(hold, "w") as fifo:
                fifo.write("go")
            assert wait_until(lambda: "counting" in bus.alive(0.5), 15)
        rc, err = stop(s)
        assert rc == 0 and clean(err), err
    finally:
        stop(r)


def test_service_waits_for_a_late_router_and_exits_cleanly_while_waiting(endpoint):
    s = service(endpoint)
    read_until(s.stderr, "waiting for the Zenoh router")
    assert s.poll() is None  # still waiting, not crashed
    r = router(endpoint)
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            assert wait_until(lambda: "counting" in bus.alive(0.5), 15)
        rc, err = stop(s)
        assert rc == 0 and clean(err), err
    finally:
        stop(r)
    waiting = service(endpoint)   # no router now: SIGTERM while waiting still exits 0
    read_until(waiting.stderr, "waiting for the Zenoh router")
    rc, err = stop(waiting)
    assert rc == 0 and clean(err), err


def test_bad_config_is_refused(tmp_path, endpoint):
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nfx = -1\n")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "router", "--config", str(bad),
                           "--listen", endpoint], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "camera.fx" in proc.stderr
