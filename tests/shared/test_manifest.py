"""The service manifest: every table of the stack's services derives from the specs."""

from __future__ import annotations

import argparse
import ast
import json
import sys
from importlib import metadata
from pathlib import Path

import pytest

from services.cli import COMMANDS
from services.up.__main__ import configure, specs
from services.up.monitor import MAIN_KEY, SERVICES
from shared.config import SECTIONS
from shared.keys import IDENTITIES, OWN, TOPICS, matches
from shared.manifest import GROUP, ServiceSpec, answers, asks, inputs, load, outputs, service, services

ROOT = Path(__file__).resolve().parents[2]


def test_every_service_folder_with_a_manifest_is_found_in_start_order():
    names = [s.name for s in services()]
    assert names == ["router", "recorder", "estimator", "terrain", "adapt", "planner", "base",
                     "viewer", "ros2", "drivers", "camera", "sim"]
    assert [s.order for s in services()] == sorted(s.order for s in services())
    with pytest.raises(KeyError, match="no service 'odometry'"):
        service("odometry")


def shipped_rights() -> dict[str, dict[str, set[str]]]:
    """What the shipped secure router lets each identity do on the vehicle's keys: the keys
    it may put, the queryables it may answer and those it may ask."""
    text = (ROOT / "config/zenoh/router-secure.json5").read_text()
    acl = json.loads(text.split("\n", 1)[1])["access_control"]
    rules = {r["id"]: r for r in acl["rules"]}
    kinds = {("ingress", "put"): "put", ("ingress", "declare_queryable,reply"): "answer",
             ("ingress", "query"): "ask"}
    rights: dict[str, dict[str, set[str]]] = {}
    for policy in acl["policies"]:
        identity, _, vehicle = policy["id"].partition("@")
        if vehicle != "wheelchair":
            continue
        mine = rights.setdefault(identity, {"put": set(), "answer": set(), "ask": set()})
        for rule in map(rules.get, policy["rules"]):
            kind = kinds.get((",".join(rule["flows"]), ",".join(rule["messages"])))
            if kind:
                mine[kind] |= {k.removeprefix("rca/wheelchair/") for k in rule["key_exprs"]}
    return rights


def test_each_identitys_rights_on_the_secure_bus_are_what_its_services_declare():
    """Both ways: a service whose core puts, answers or asks a key its rules do not allow
    fails, and so does a rule that no core (and no tool's row of the table) declares."""
    rights = shipped_rights()
    for identity, allowed in rights.items():
        mine = [s for s in services() if s.certificate == identity]
        for kind, declared in (("put", outputs), ("answer", answers), ("ask", asks)):
            tool = {t.name for t in TOPICS if identity in (
                t.tool_askers if kind == "ask" else t.tool_writers)
                and (t.kind == "pub") == (kind == "put")}
            expected = {k for s in mine for k in declared(s)} | tool
            if kind == "put":
                expected.add(f"stats/{identity}")
            assert allowed[kind] == expected, (identity, kind)
    assert set(rights) == set(IDENTITIES) - {"router"}
    for s in services():
        for key in inputs(s):
            assert any(matches(key, t.name) or matches(t.name, key) for t in TOPICS), key


#: what a node asks or puts beyond its core, only when told to run as another identity:
#: the view's app drives with ``--allow-publish --identity user``
AS_ANOTHER = {"viewer": {"goal", "estop", "base/estop"}}


def test_no_node_puts_answers_or_asks_a_key_its_service_does_not_declare():
    """Each service's code, read for the keys it names in ``publisher``, ``queryable`` and
    ``request`` calls: the recorder that once asked ``terrain/backend`` undeclared (and was
    refused on the secure bus) fails here."""
    for s in services():
        folder = ROOT / "services" / s.module.split(".")[1]
        declared = {"publisher": set(outputs(s)), "queryable": set(answers(s)),
                    "request": set(asks(s))}
        for path in folder.glob("*.py"):
            for call in ast.walk(ast.parse(path.read_text())):
                if (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
                        and call.func.attr in declared and call.args
                        and isinstance(call.args[0], ast.Constant)):
                    key = call.args[0].value
                    assert key in declared[call.func.attr] | AS_ANOTHER.get(s.name, set()), (
                        f"{path.relative_to(ROOT)}:{call.lineno}: {s.name} {call.func.attr}s "
                        f"{key} without declaring it")


def test_commands_identities_sections_and_the_monitor_derive_from_the_specs():
    for s in services():
        assert COMMANDS[s.cli][0] == s.module
        assert s.certificate is None or s.certificate in IDENTITIES
        if s.section:
            assert SECTIONS[s.section[0]] == s.section[1]
            load(s.section[1])                       # the model is where it says
        assert MAIN_KEY[s.name] == s.main_output
    assert set(SERVICES) == {"sim", "estimator", "terrain", "planner", "recorder"}
    assert all(t.tool_writers == (OWN,) or set(t.tool_writers + t.tool_askers) <= set(IDENTITIES)
               for t in TOPICS)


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


def test_every_service_folder_is_an_entry_point_and_a_bad_one_is_refused(tmp_path,
                                                                         monkeypatch):
    folders = {p.parent.name for p in (ROOT / "services").glob("*/service.py")}
    assert {s.module.split(".")[1] for s in services()} == folders
    (tmp_path / "odometry_service.py").write_text("SERVICE = {'name': 'odometry'}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    extra = metadata.EntryPoint("odometry", "odometry_service:SERVICE", GROUP)
    real = metadata.entry_points
    monkeypatch.setattr(metadata, "entry_points",
                        lambda **kw: (*real(**kw), extra) if kw.get("group") == GROUP
                        else real(**kw))
    services.cache_clear()
    try:
        with pytest.raises(TypeError, match="odometry_service:SERVICE: SERVICE is not a "
                                            "ServiceSpec"):
            services()
    finally:
        monkeypatch.undo()
        services.cache_clear()
        sys.modules.pop("odometry_service", None)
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


def test_a_service_a_run_may_add_declares_the_rca_up_option_that_adds_it():
    """``--record DIR``, ``--view``, ``--ros2``, ``--adapt``: each is the option of the service
    whose ``launch`` reads it, so an option and its service cannot drift apart."""
    optional = [s for s in services() if s.up_option is not None]
    assert {s.up_option[0] for s in optional} >= {"--record", "--view", "--ros2", "--adapt"}
    for spec in optional:
        flag, options = spec.up_option
        argv = [flag] + (["out/s"] if options.get("metavar") == "DIR" else [])
        names = lambda *a: [p.name for p in specs(_up_args(*a), "tcp/127.0.0.1:7447",  # noqa: E731
                                                  own_router=False)]
        assert spec.name in names(*argv) and spec.name not in names(), flag
