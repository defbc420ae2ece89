"""The secure bus over real TLS sessions on loopback: mTLS at the router, and one test per
access rule of the key table (who may put, answer, ask, declare a token)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import zenoh

from shared import security
from shared.bus import Bus
from shared.keys import IDENTITIES, OWN, TOPICS, askers, writers
from shared.transport import zenoh_config
from tests.conftest import free_port, loopback_config, wait_until

CLIENTS = [i for i in IDENTITIES if i != "router"]
PUB_KEYS = [t.name for t in TOPICS if t.kind == "pub" and OWN not in t.tool_writers]
QUERY_KEYS = [t.name for t in TOPICS if t.kind == "query"]
ROOT = Path(__file__).resolve().parents[2]


def secure_config(certs: Path, endpoint: str, mode: str = "client"):
    cfg = loopback_config(connect=endpoint if mode == "client" else None,
                          listen=endpoint if mode == "router" else None, mode=mode)
    cfg.zenoh.certs = str(certs)
    return cfg


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    security.init_certs(d, sim=True)
    return d


@pytest.fixture(scope="module")
def secure(certs):
    """A secure router, one raw session per identity, and a viewer that hears everything."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = Bus(secure_config(certs, endpoint, "router"), "router", mode="router")
    sessions = {who: zenoh.open(zenoh_config(secure_config(certs, endpoint), "client", who))
                for who in CLIENTS}
    heard: list[tuple[str, bytes]] = []
    sub = sessions["viewer"].declare_subscriber(
        "rca/wheelchair/**", lambda s: heard.append((str(s.key_expr), s.payload.to_bytes())))
    for who in CLIENTS:      # every session knows of the viewer's subscription before a test
        if who != "viewer":
            probe = sessions[who].declare_publisher(f"rca/wheelchair/stats/{who}")
            assert wait_until(lambda p=probe: p.matching_status.matching, 10)
            probe.undeclare()
    try:
        yield endpoint, sessions, heard
    finally:
        sub.undeclare()
        for s in sessions.values():
            s.close()
        router.close()


def _sync(sessions, heard, who: str) -> None:
    """Wait until ``who``'s own stats put has come through: everything ``who`` sent before it
    on its one link has then been handled by the router."""
    key = f"rca/wheelchair/stats/{who}"
    marker = f"sync {len(heard)}".encode()
    pub = sessions[who].declare_publisher(key)
    assert wait_until(lambda: pub.matching_status.matching, 5)
    pub.put(marker)
    assert wait_until(lambda: (key, marker) in heard, 5), f"{who}'s own stats did not arrive"
    pub.undeclare()


@pytest.mark.parametrize("name", PUB_KEYS)
def test_only_the_writers_of_a_key_reach_its_subscribers(secure, name):
    _, sessions, heard = secure
    allowed = writers(next(t for t in TOPICS if t.name == name))
    key = f"rca/wheelchair/{name}"
    senders = [w for w in CLIENTS if w != "viewer"]   # the viewer would hear itself locally
    for who in senders:
        sessions[who].put(key, f"from {who}".encode())
    for who in senders:
        _sync(sessions, heard, who)
    arrived = {p.decode().removeprefix("from ") for k, p in heard if k == key}
    assert arrived == {w for w in senders if w in allowed}


def test_stats_only_under_ones_own_name(secure):
    _, sessions, heard = secure
    sessions["terrain"].put("rca/wheelchair/stats/planner", b"forged")
    _sync(sessions, heard, "terrain")
    assert ("rca/wheelchair/stats/planner", b"forged") not in heard


def test_health_tokens_only_under_ones_own_name(secure):
    _, sessions, _ = secure
    forged = sessions["user"].liveliness().declare_token("rca/wheelchair/health/ghost")
    own = sessions["estimator"].liveliness().declare_token("rca/wheelchair/health/estimator")
    try:
        def alive():
            replies = sessions["viewer"].liveliness().get("rca/wheelchair/health/*", timeout=1.0)
            return {str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok is not None}
        assert wait_until(lambda: "estimator" in alive(), 5)
        assert "ghost" not in alive()
    finally:
        forged.undeclare()
        own.undeclare()


@pytest.mark.parametrize("name", QUERY_KEYS)
def test_only_the_askers_of_a_queryable_are_answered_and_only_by_its_writers(secure, name):
    _, sessions, _ = secure
    t = next(t for t in TOPICS if t.name == name)
    key = f"rca/wheelchair/{name}"
    answerers = []
    for who in CLIENTS:      # everyone tries to answer; only the writers may
        answerers.append(sessions[who].declare_queryable(
            key, lambda q, who=who: q.reply(key, who.encode())))
    try:
        asker = askers(t)[0]
        assert wait_until(lambda: any(r.ok is not None for r in sessions[asker].get(
            key, timeout=1.0)), 5)
        pending = {who: sessions[who].get(key, timeout=1.0,
                                          consolidation=zenoh.ConsolidationMode.NONE)
                   for who in CLIENTS}
        answered = {who: {r.ok.payload.to_bytes().decode() for r in replies if r.ok is not None}
                    for who, replies in pending.items()}
    finally:
        for q in answerers:
            q.undeclare()
    for who in CLIENTS:
        # a session's own queryable may answer it locally, without the router: not counted
        expected = {w for w in writers(t) if w in CLIENTS} if who in askers(t) else set()
        assert answered[who] - {who} == expected - {who}, who


def test_plain_tcp_and_tls_without_a_certificate_cannot_connect(secure, certs, tmp_path):
    endpoint, _, _ = secure
    port = endpoint.rsplit(":", 1)[1]

    def attempt(conf_json: dict) -> bool:
        conf = zenoh.Config()
        for k, v in conf_json.items():
            conf.insert_json5(k, json.dumps(v))
        try:
            zenoh.open(conf).close()
            return True
        except zenoh.ZError:
            return False

    base = {"mode": "client", "scouting/multicast/enabled": False}
    assert not attempt({**base, "connect/endpoints": [f"tcp/127.0.0.1:{port}"]})
    assert not attempt({**base, "connect/endpoints": [endpoint], "transport/link/tls": {
        "root_ca_certificate": str(certs / "ca" / "ca.pem")}})
    other = tmp_path / "other"
    security.init_certs(other)            # a certificate of another CA
    tls = security.client_tls(other, "planner", "wheelchair")
    tls["root_ca_certificate"] = str(certs / "ca" / "ca.pem")
    assert not attempt({**base, "connect/endpoints": [endpoint], "transport/link/tls": tls})
    assert attempt({**base, "connect/endpoints": [endpoint],
                    "transport/link/tls": security.client_tls(certs, "viewer", "wheelchair")})


def test_init_refuses_to_replace_a_ca_and_gives_each_key_a_folder_of_its_own(certs):
    """Each identity's folder holds its certificate (CN naming it and its vehicle), its key
    and the CA's certificate, nothing else; the CA's key has a folder of its own."""
    from cryptography import x509

    with pytest.raises(security.SecurityError, match="exists"):
        security.init_certs(certs)
    for who in IDENTITIES:
        folder = certs / "router" if who == "router" else certs / "wheelchair" / who
        assert sorted(p.name for p in folder.iterdir() if p.name != security.REGISTRY_FILE) == \
            sorted(["ca.pem", f"{who}.pem", f"{who}.key"])
        cert = x509.load_pem_x509_certificate((folder / f"{who}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == \
            ("router.rca" if who == "router" else f"{who}.wheelchair.rca")
        assert (folder / f"{who}.key").stat().st_mode & 0o777 == 0o600
        assert folder.stat().st_mode & 0o777 == 0o700
    assert sorted(p.name for p in (certs / "ca").iterdir()) == ["ca.key", "ca.pem"]
    assert not [p for p in certs.rglob("ca.key") if p.parent.name != "ca"]
    with pytest.raises(security.SecurityError, match="no identity"):
        security.client_tls(certs, "stranger")


def test_the_shipped_router_config_is_the_generated_one():
    """docker-compose's zenohd reads config/zenoh/router-secure.json5: it must be exactly
    what the key table generates (``rca certs router-config /certs --unchecked ...``)."""
    shipped = (ROOT / "config/zenoh/router-secure.json5").read_text()
    assert shipped == security.router_config_text("/certs", ["tls/0.0.0.0:7448"], check=False,
                                                  vehicles=["wheelchair"])


def test_keys_are_created_private_whatever_the_umask(tmp_path, monkeypatch):
    """Each key is created 0600: with a umask of 0, a key written and then chmod-ed is
    world-readable between the two (a chmod finding a readable key fails this test); a
    key file that is there already is replaced, not written through."""
    (tmp_path / "c" / "wheelchair" / "user").mkdir(parents=True)
    (tmp_path / "c" / "wheelchair" / "user" / "user.key").write_text("old")
    os.chmod(tmp_path / "c" / "wheelchair" / "user" / "user.key", 0o644)
    readable = []
    chmod = os.chmod

    def watched_chmod(path, mode, *args, **kwargs):
        if Path(path).suffix == ".key" and Path(path).stat().st_mode & 0o077:
            readable.append(Path(path).name)
        chmod(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "chmod", watched_chmod)
    old = os.umask(0)
    try:
        written = security.init_certs(tmp_path / "c", force=True)
    finally:
        os.umask(old)
    keys = [p for p in written if p.suffix == ".key"]
    assert len(keys) > 3 and all(p.stat().st_mode & 0o777 == 0o600 for p in keys)
    assert all(p.parent.stat().st_mode & 0o777 == 0o700 for p in keys)   # the old one too
    assert not readable, readable


def test_a_vehicles_certificates_have_no_simulator_and_say_how_to_get_one(tmp_path):
    """Without --sim no sim certificate exists, so on a vehicle only the drivers can publish
    the sensors or confirm the base's estop; asking for it says how to make one."""
    written = {p.name for p in security.init_certs(tmp_path / "v")}
    assert "sim.pem" not in written and "sim.key" not in written
    assert {"drivers.pem", "drivers.key", "user.pem", "planner.key"} <= written
    with pytest.raises(security.SecurityError, match=r"rca certs init .* --sim"):
        security.identity_files(tmp_path / "v", "sim", "wheelchair")
    assert "sim.pem" in {p.name for p in security.init_certs(tmp_path / "s", sim=True)}


def test_certificates_expire_and_an_expired_one_loses_its_link(certs, capsys):
    """Each identity 1 year, the CA 5; both TLS sides close a link whose certificate expires;
    ``rca certs status`` lists the expiry dates, soonest first."""
    from services.cli import main
    rows = {name: days for name, _, days in security.certificate_status(certs)}
    assert 363 <= rows["planner.wheelchair"] <= 365 and 1823 <= rows["ca"] <= 1825
    assert security.client_tls(certs, "user", "wheelchair")["close_link_on_expiration"] is True
    assert security.router_tls(certs)["close_link_on_expiration"] is True
    assert main(["certs", "status", str(certs)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("ca ") and len(lines) == len(rows)


def test_two_vehicles_on_one_router_and_no_command_of_one_reaches_the_other(tmp_path):
    """Vehicles ``a`` and ``b`` on one router: a's user cannot stop, release or send a goal
    to b, nor a's planner drive it, by b's keys or by wildcards; a put on a wildcard is
    refused even where it would reach a's own keys; a's identities cannot listen to b.
    b's own user still reaches b (the control)."""
    certs = tmp_path / "certs"
    security.init_certs(certs, vehicle="a")
    security.issue_certs(certs, "b")
    assert sorted(security.router_names(certs / "router")) == ["a", "b"]
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = Bus(secure_config(certs, endpoint, "router"), "router", mode="router")

    def session(who: str, vehicle: str):
        cfg = secure_config(certs, endpoint).model_copy(update={"vehicle_id": vehicle})
        return zenoh.open(zenoh_config(cfg, "client", who))

    s = {(w, v): session(w, v) for w, v in (("user", "a"), ("planner", "a"), ("drivers", "a"),
                                           ("user", "b"), ("drivers", "b"))}
    heard: dict[str, list[tuple[str, bytes]]] = {"a": [], "b": [], "a listening to b": []}

    def listen(who, vehicle, expr, into):
        return s[(who, vehicle)].declare_subscriber(
            expr, lambda x: heard[into].append((str(x.key_expr), x.payload.to_bytes())))

    subs = [listen("drivers", "a", "rca/a/**", "a"), listen("drivers", "b", "rca/b/**", "b"),
            listen("drivers", "a", "rca/b/**", "a listening to b")]
    try:
        for who, vehicle, key in (("user", "a", "rca/a/estop"), ("planner", "a", "rca/a/cmd_vel"),
                                  ("user", "b", "rca/b/estop")):
            pub = s[(who, vehicle)].declare_publisher(key)
            assert wait_until(lambda p=pub: p.matching_status.matching, 10), key
            pub.undeclare()
        attacks = [("user", "rca/b/estop"), ("user", "rca/b/goal"), ("user", "rca/*/estop"),
                   ("user", "rca/*/goal"), ("user", "rca/b/*"), ("user", "rca/**"),
                   ("planner", "rca/b/cmd_vel"), ("planner", "rca/*/cmd_vel")]
        for who, key in attacks:
            s[(who, "a")].put(key, f"{who} of a".encode())
        s[("user", "b")].put("rca/b/estop", b"b's own user")

        def synced(who: str, key: str, marker: bytes) -> bool:
            """Everything ``who`` of a sent before ``marker`` has been through the router."""
            s[(who, "a")].put(key, marker)
            return wait_until(lambda: (key, marker) in heard["a"], 5)

        assert synced("user", "rca/a/estop", b"sync user") and \
            synced("planner", "rca/a/cmd_vel", b"sync planner")
        assert wait_until(lambda: ("rca/b/estop", b"b's own user") in heard["b"], 5)
        assert synced("user", "rca/a/estop", b"after b's own")
    finally:
        for sub in subs:
            sub.undeclare()
        for sess in s.values():
            sess.close()
        router.close()
    assert heard["b"] == [("rca/b/estop", b"b's own user")]
    assert [p for _, p in heard["a"]] == [b"sync user", b"sync planner", b"after b's own"]
    assert heard["a listening to b"] == []


def test_a_revoked_identity_may_do_nothing_and_one_issued_again_gets_a_new_name(tmp_path):
    """``rca certs revoke``: the identity's name leaves the rules of a router started after;
    a copy of its old key connects but no put of it arrives.  Issued again, it has a new
    common name, which the rules admit, and the old key stays out."""
    import shutil

    from services.cli import main

    certs = tmp_path / "certs"
    security.init_certs(certs)
    old_user = tmp_path / "old-user"
    shutil.copytree(certs / "wheelchair" / "user", old_user)
    assert main(["certs", "revoke", str(certs), "user", "--vehicle", "wheelchair"]) == 0
    assert not (certs / "wheelchair" / "user").exists()
    security.issue_certs(certs, "wheelchair", ("user",))
    endpoint = f"tls/127.0.0.1:{free_port()}"

    def session(folder, who="user"):
        cfg = secure_config(folder, endpoint)
        return zenoh.open(zenoh_config(cfg, "client", who))

    router = Bus(secure_config(certs, endpoint, "router"), "router", mode="router")
    heard: list[bytes] = []
    planner = session(certs, "planner")
    old, new = session(old_user), session(certs)
    sub = planner.declare_subscriber("rca/wheelchair/goal", lambda s: heard.append(
        s.payload.to_bytes()))
    try:
        pub = new.declare_publisher("rca/wheelchair/goal")
        assert wait_until(lambda: pub.matching_status.matching, 10)
        old.put("rca/wheelchair/goal", b"old key")
        old.put("rca/wheelchair/stats/user", b"old key")
        pub.put(b"new key")
        assert wait_until(lambda: b"new key" in heard, 5)
        old.put("rca/wheelchair/goal", b"old key, later")
        pub.put(b"new key, later")                # after the old one's on their links
        assert wait_until(lambda: b"new key, later" in heard, 5)
    finally:
        sub.undeclare()
        for s in (planner, old, new):
            s.close()
        router.close()
    assert heard == [b"new key", b"new key, later"]
    names = security.router_names(certs / "router")["wheelchair"]["user"]
    assert names == ["user.wheelchair.g2.rca"]
