"""The service manifest: every table of the stack's services derives from the specs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

from services.cli import COMMANDS
from services.up.__main__ import configure, specs
from services.up.monitor import MAIN_KEY, SERVICES
from shared.config import SECTIONS
from shared.keys import IDENTITIES, OWN, TOPICS, matches, topic
from shared.manifest import ServiceSpec, inputs, load, outputs, service, services


def test_every_service_folder_with_a_manifest_is_found_in_start_order():
    names = [s.name for s in services()]
    assert names == ["router", "recorder", "estimator", "terrain", "adapt", "planner", "base",
                     "viewer", "ros2", "drivers", "camera", "sim"]
    assert [s.order for s in services()] == sorted(s.order for s in services())
    with pytest.raises(KeyError, match="no service 'odometry'"):
        service("odometry")


def test_each_core_output_lists_its_service_among_the_writers():
    for s in services():
        for key in outputs(s):
            assert s.certificate in topic(key).writers, (s.name, key)
        for key in inputs(s):
            assert any(matches(key, t.name) or matches(t.name, key) for t in TOPICS), key


def test_commands_identities_sections_and_the_monitor_derive_from_the_specs():
    for s in services():
        assert COMMANDS[s.cli][0] == s.module
        assert s.certificate is None or s.certificate in IDENTITIES
        if s.section:
            assert SECTIONS[s.section[0]] == s.section[1]
            load(s.section[1])                       # the model is where it says
        assert MAIN_KEY[s.name] == s.main_output
    assert set(SERVICES) == {"sim", "estimator", "terrain", "planner", "recorder"}
    assert all(t.writers == (OWN,) or set(t.writers) <= set(IDENTITIES) for t in TOPICS)


def test_the_ros2_bridges_core_takes_every_key_it_puts_on_ros():
    from services.ros2.bridge import PUBLISHED
    assert tuple(dict.fromkeys(key for key, *_ in PUBLISHED)) == inputs(service("ros2"))


def _up_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure(parser)
    return parser.parse_args(list(argv))


def test_rca_up_starts_what_this_run_asks_for_in_the_manifest_order():
    names = [p.name for p in specs(_up_args(), "tcp/127.0.0.1:7447", own_router=True)]
    assert names == ["router", "estimator", "terrain", "planner", "sim"]
    argv = {p.name: p.argv for p in specs(_up_args("--record", "out/s", "--view", "--no-sim",
                                                   "--backend", "semantic"),
                                          "tcp/127.0.0.1:7447", own_router=False)}
    assert list(argv) == ["recorder", "estimator", "terrain", "planner", "viewer"]
    assert argv["terrain"][3:6] == ["terrain", "--backend", "semantic"]
    assert argv["recorder"][3:7] == ["recorder", "--out", "out/s", "--autostart"]
    assert argv["viewer"][3:6] == ["view", "--port", "8765"]
    # the vehicle's composition: the boundary's two services, the sim as a ROS 2 robot
    argv = {p.name: p.argv for p in specs(_up_args("--vehicle"), "tcp/127.0.0.1:7447",
                                          own_router=False)}
    assert list(argv) == ["estimator", "terrain", "planner", "base", "drivers", "sim"]
    assert argv["base"][3:6] == ["base", "--motor", "ros2"] and "--ros2" in argv["sim"]
    assert "sim" not in [p.name for p in specs(_up_args("--vehicle", "--no-sim"),
                                               "tcp/127.0.0.1:7447", own_router=False)]


def test_a_manifest_that_is_not_a_spec_is_refused(tmp_path, monkeypatch):
    import services as package
    fake = tmp_path / "odometry"
    fake.mkdir()
    (fake / "__init__.py").write_text("")
    (fake / "service.py").write_text("SERVICE = {'name': 'odometry'}\n")
    monkeypatch.setattr(package, "__path__", [*package.__path__, str(tmp_path)])
    services.cache_clear()
    try:
        with pytest.raises(TypeError, match="odometry/service.py: SERVICE is not a ServiceSpec"):
            services()
    finally:
        services.cache_clear()
        monkeypatch.undo()
        for name in ("services.odometry.service", "services.odometry"):
            sys.modules.pop(name, None)
    assert isinstance(services()[0], ServiceSpec)


def test_rca_up_secure_hands_each_process_its_own_certificate_folder_only(tmp_path):
    """No process of ``rca up --secure`` is given another identity's key or the CA's: each
    ``--certs`` folder holds its own certificate and key and the CA's certificate."""
    from shared import security

    certs = tmp_path / "certs"
    security.init_certs(certs, sim=True)
    given = {p.name: Path(p.argv[p.argv.index("--certs") + 1])
             for p in specs(_up_args("--secure", str(certs), "--record", "out/s", "--view"),
                            security.SECURE_ROUTER, own_router=True, vehicle="wheelchair")}
    assert set(given) == {"router", "recorder", "estimator", "terrain", "planner", "viewer",
                          "sim"}
    for name, folder in given.items():
        identity = "router" if name == "router" else service(name).certificate
        files = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
        assert files - {security.REGISTRY_FILE} == {"ca.pem", f"{identity}.pem",
                                                    f"{identity}.key"}, name
