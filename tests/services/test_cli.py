"""The `rca` command line, the compose file, and `rca echo` against a live router."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from services.cli import COMMANDS, command_parser, main
from shared import messages as m
from shared.bus import Bus
from shared.keys import IDENTITIES
from tests.conftest import loopback_config, wait_until

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"


def rca(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def test_help_lists_every_command():
    out = rca("--help")
    assert out.returncode == 0
    for name in COMMANDS:
        assert name in out.stdout
    assert rca("no-such-command").returncode == 2


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_help(name, capsys):
    """In this process (``rca --help`` above runs the entry point itself): a process per
    command cost half a second each."""
    with pytest.raises(SystemExit) as done:
        main([name, "--help"])
    assert done.value.code == 0 and f"rca {name}" in capsys.readouterr().out


def test_vehicle_side_commands_never_import_torch():
    code = ("import sys; from services.cli import COMMANDS, command_parser\n"
            "[command_parser(n) for n in COMMANDS]\n"
            "assert 'torch' not in sys.modules, 'torch imported'")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


def test_keys_and_schema():
    out = rca("keys", "--vehicle", "chair2")
    assert "rca/chair2/sensors/camera/image" in out.stdout
    schema = json.loads(rca("schema", "terrain/costmap").stdout)
    assert {"header", "cost", "resolution"} <= set(schema["required"])
    assert json.loads(rca("schema", "terrain/backend", "--request").stdout)["title"] == \
        "BackendRequest"
    assert rca("schema", "sensors/sonar").returncode == 2
    bad = rca("keys", "--vehicle", "chair 2")
    assert bad.returncode == 2 and "rca keys: vehicle id 'chair 2' may use only" in bad.stdout


def test_files_that_are_not_recordings_are_refused_and_nothing_is_written(tmp_path, capsys):
    notes, missing, out = tmp_path / "notes.txt", tmp_path / "missing.mcap", tmp_path / "o.mcap"
    notes.write_text("not a recording\n")
    assert main(["replay", str(notes)]) == 2                     # before any router is asked
    assert main(["record", "info", str(notes)]) == 1
    assert main(["record", "recover", str(notes), "-o", str(out)]) == 1
    assert main(["export", "foxglove", str(notes), str(out)]) == 1
    assert main(["export", "foxglove", str(missing), str(out)]) == 1
    assert main(["replay", str(missing)]) == 2
    said = capsys.readouterr().out
    assert said.count(f"{notes}: not an MCAP file") == 4, said
    assert said.count(f"No such file or directory: '{missing}'") == 2, said
    assert not out.exists()


def compose_services() -> dict:
    return yaml.safe_load(COMPOSE.read_text())["services"]


def test_compose_file_validates():
    exe = shutil.which("docker-compose")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose is missing: .ci/run installs it")
        pytest.skip("docker-compose (Debian package) is not installed")
    for profile in ([], ["--profile", "vehicle"], ["--profile", "sim"]):
        out = subprocess.run([exe, "-f", str(COMPOSE), *profile, "config", "-q"],
                             capture_output=True, text=True, cwd=ROOT)
        assert out.returncode == 0, (profile, out.stderr)


def test_compose_services_run_real_rca_commands():
    services = compose_services()
    assert services["sim"]["profiles"] == ["sim"]
    # on a real chair: the ROS 2 boundary's two services, and no simulator
    assert [n for n, svc in services.items() if "vehicle" in svc.get("profiles", [])] == \
        ["drivers", "base"]
    assert services["base"]["command"][:3] == ["base", "--motor", "ros2"]
    assert services["zenohd"]["image"].startswith("eclipse/zenoh:")
    # the secure bus by default: the generated router config, published on loopback only
    assert services["zenohd"]["command"] == ["-c", "/app/config/zenoh/router-secure.json5"]
    assert services["zenohd"]["ports"] == ["127.0.0.1:7448:7448"]
    assert [v for v in services["zenohd"]["volumes"] if "certs" in v] == \
        ["./certs/router:/certs:ro"]
    # one /dev/shm, the router's, for the whole stack: large messages in shared memory
    assert services["zenohd"]["ipc"] == "shareable"
    for name, svc in services.items():
        if name == "zenohd":
            continue
        assert svc["image"].startswith("rca-nav"), name
        assert svc["environment"]["RCA_ZENOH_CONNECT"] == "tls/zenohd:7448"
        assert svc["environment"]["RCA_ZENOH_CERTS"] == "/certs"
        identity = {"view": "viewer"}.get(svc["command"][0], svc["command"][0])
        # its own certificate folder only: no other identity's key, never the CA's
        assert [v for v in svc["volumes"] if "certs" in v] == \
            [f"./certs/${{RCA_VEHICLE_ID:-wheelchair}}/{identity}:/certs:ro"], name
        assert svc["ipc"] == "service:zenohd", name
        # not root: the owner of certs/, who alone can read its 0700 folders
        assert svc["user"] == "${RCA_UID:-1000}:${RCA_GID:-1000}", name
        assert command_parser(svc["command"][0]) and \
            {"view": "viewer"}.get(svc["command"][0], svc["command"][0]) in IDENTITIES
        command = svc["command"]
        assert command[0] in COMMANDS, f"{name}: {command[0]} is not an rca command"
        command_parser(command[0]).parse_args(command[1:])   # its flags parse


@pytest.mark.integration            # the router and rca echo as their own processes
def test_echo_prints_messages_from_the_bus(endpoint):
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                               endpoint], stderr=subprocess.DEVNULL, cwd=ROOT)
    try:
        with Bus(loopback_config(connect=endpoint, mode="client"), "tester", stats=False) as bus:
            echo = subprocess.Popen([sys.executable, "-m", "services.cli", "echo", "goal",
                                     "--count", "2", "--timeout", "20", "--connect", endpoint],
                                    stdout=subprocess.PIPE, text=True, cwd=ROOT)
            pub = bus.publisher("goal")
            assert wait_until(lambda: pub.matched, 20)
            pub.put(m.Goal(header=m.Header(stamp=5, frame_id="odom"), point=m.Point2D(x=3, y=1)))
            pub.put(m.Goal(header=m.Header(stamp=6, frame_id="base_link"), heading=0.5))
            out, _ = echo.communicate(timeout=20)
            assert echo.returncode == 0
            lines = [json.loads(line) for line in out.splitlines()]
            assert lines[0]["point"] == {"x": 3.0, "y": 1.0} and lines[1]["heading"] == 0.5
    finally:
        router.terminate()
        router.wait(timeout=5)


@pytest.mark.integration
def test_echo_without_router_fails_clearly():
    out = rca("echo", "goal", "--connect", "tcp/127.0.0.1:9", "--count", "1", timeout=60)
    assert out.returncode == 1 and "cannot reach the Zenoh router" in out.stdout
    assert "Traceback" not in out.stderr


def test_the_image_carries_every_package_the_project_installs():
    """``pip install .`` in the Dockerfile installs only the packages it copied in."""
    import tomllib

    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]["include"]
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in (p.rstrip("*") for p in include):
        assert f"COPY {package} ./{package}\n" in dockerfile, package


def test_the_image_runs_as_a_user_whose_python_may_only_be_given_ipc_lock():
    """The last USER is not root, and the interpreter's file capability is CAP_IPC_LOCK,
    permitted only (no effective bit: a container not given it still starts)."""
    dockerfile = (ROOT / "Dockerfile").read_text()
    users = [line.split()[1] for line in dockerfile.splitlines() if line.startswith("USER ")]
    assert users and users[-1].split(":")[0] not in ("0", "root")
    # VFS_CAP_REVISION_2 without VFS_CAP_FLAGS_EFFECTIVE; permitted: bit 14, CAP_IPC_LOCK
    assert "struct.pack('<5I', 0x02000000, 1 << 14, 0, 0, 0)" in dockerfile
