"""Who may be on the bus, and what each may do: certificates, mTLS and the router's access rules.

- **Identities.**  One X.509 certificate per identity of :data:`shared.keys.IDENTITIES`
  and vehicle (CN ``<name>.<vehicle>.rca``; the router's ``router.rca``), all signed by
  one CA.  Each key lives in a folder of its own with just its certificate and the CA's
  (:func:`init_certs`, ``rca certs init DIR``): ``DIR/ca/`` holds the CA's key and is
  never handed to a service, ``DIR/router/``, ``DIR/<vehicle>/<name>/``; a process is given
  its own folder only.  More vehicles, or one identity again: :func:`issue_certs`.
- **Transport.**  The router listens on TLS with mutual authentication
  (``enable_mtls``): a client without a certificate of this CA cannot connect, and
  plain TCP is not listened on at all.  Every process connects with its own
  certificate (:func:`client_tls`).
- **Access.**  The router's ``access_control`` (:func:`acl`) denies by default and is
  generated from what each service's core declares (its outputs, answers and asked
  inputs: :func:`shared.keys.writers`, :func:`shared.keys.askers`) and the tools' rights
  in the key table, so it cannot drift from the code: each identity may put only the keys
  it writes (and its own ``stats/<name>`` and ``health/<name>``), answer only its
  queryables, ask only the queryables it asks, and subscribe to its own vehicle's keys
  (``viewer`` does nothing else).  Every rule
  names one vehicle's keys exactly, so no identity reaches another vehicle, and a put on
  a wildcard key is refused.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from pathlib import Path
from typing import Any

from shared.config import Limits
from shared.keys import IDENTITIES, OWN, TOPICS, askers, writers
from shared.transport import TX_QUEUES

CN_SUFFIX = ".rca"
SECURE_ROUTER = "tls/127.0.0.1:7448"
#: the names a router certificate is valid for, besides ``--host`` ones (zenohd: docker-compose)
ROUTER_HOSTS = ("localhost", "127.0.0.1", "zenohd")
ANY_VEHICLE = "rca/*"    # the size filter covers every vehicle; the access rules name one

CA_DAYS, CERT_DAYS = 1825, 365      # the CA 5 years, each identity 1 year


class SecurityError(ValueError):
    """A certificate directory that cannot be used (missing files, unknown identity)."""


def common_name(identity: str, vehicle: str | None = None, generation: int = 1) -> str:
    """``<identity>.<vehicle>.rca`` (``<identity>.<vehicle>.g<N>.rca`` when issued again after
    a revocation); the router, which serves every vehicle, ``router.rca``."""
    if not vehicle:
        return identity + CN_SUFFIX
    return f"{identity}.{vehicle}" + (f".g{generation}" if generation > 1 else "") + CN_SUFFIX


# --- certificates ---------------------------------------------------------------------------

#: the identity only a simulation stack has: it may publish every sensor and answer the
#: base's estop, so a vehicle's certificates leave it out (``rca certs init --sim``)
SIM_IDENTITY = "sim"


CA_FOLDER, ROUTER = "ca", "router"
#: in the router's folder: every common name issued per vehicle and identity, and the revoked
#: ones; the router's access rules cover the issued names that are not revoked
REGISTRY_FILE = "certificates.json"


def _private_folder(path: Path) -> Path:
    """``path``, created 0700 (a folder that was there is closed before a key goes in)."""
    if not path.is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir(mode=0o700)
    if path.stat().st_mode & 0o077:
        os.chmod(path, 0o700)
    return path


def _write_key(path: Path, key) -> None:
    """Created 0600 (whatever the umask): the key never exists readable by others."""
    from cryptography.hazmat.primitives import serialization

    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "rca"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _issue(ca: Path, folder: Path, identity: str, cn: str, alt_hosts: tuple[str, ...] = ()
           ) -> list[Path]:
    """One identity's folder: the CA's certificate, its own certificate and its key."""
    import shutil

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca_cert = x509.load_pem_x509_certificate((ca / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((ca / "ca.key").read_bytes(), password=None)
    now = datetime.datetime.now(datetime.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    alt: list[x509.GeneralName] = [x509.DNSName(cn)]
    for host in alt_hosts:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt.append(x509.DNSName(host))
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))  # type: ignore[arg-type]
    _private_folder(folder)
    shutil.copyfile(ca / "ca.pem", folder / "ca.pem")
    (folder / f"{identity}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(folder / f"{identity}.key", key)
    return [folder / "ca.pem", folder / f"{identity}.pem", folder / f"{identity}.key"]


def init_certs(directory: str | Path, hosts: tuple[str, ...] = (), force: bool = False,
               sim: bool = False, vehicle: str = "wheelchair") -> list[Path]:
    """A CA and the router's and one vehicle's identities in ``directory``; returns the
    files written.

    Each key has a folder of its own, with just its certificate, its key and the CA's
    certificate, so a process is handed only its own: ``DIR/ca/`` (the CA's key: it signs
    certificates and belongs off the vehicle; never handed to a service), ``DIR/router/``,
    ``DIR/<vehicle>/<identity>/``.  Keys are ECDSA P-256, created 0600, folders 0700.  The
    simulator's identity only with ``sim`` (a simulation stack).  An existing CA is refused
    unless ``force``: replacing it would lock out every vehicle and tool that has the old
    one.  More vehicles under the same CA: :func:`issue_certs`.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    out = Path(directory)
    ca = out / CA_FOLDER
    if (ca / "ca.pem").exists() and not force:
        raise SecurityError(f"{ca / 'ca.pem'} exists; give --force to replace the CA and every "
                            f"certificate (every holder of the old ones is then locked out)")
    _private_folder(out)
    _private_folder(ca)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("ca" + CN_SUFFIX)
    cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
            .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .sign(ca_key, hashes.SHA256()))
    (ca / "ca.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(ca / "ca.key", ca_key)
    written = [ca / "ca.pem", ca / "ca.key"]
    router = out / ROUTER
    written += _issue(ca, router, ROUTER, common_name(ROUTER),
                      tuple(dict.fromkeys((*ROUTER_HOSTS, *hosts))))
    _save_registry(router, {"issued": {}, "revoked": []})
    return written + issue_certs(out, vehicle, sim=sim)


def issue_certs(directory: str | Path, vehicle: str, names: tuple[str, ...] = (),
                sim: bool = False) -> list[Path]:
    """Certificates for ``vehicle`` (``names``, default every identity but the router's and,
    without ``sim``, the simulator's) from the CA of ``directory``, each in its own folder
    ``DIR/<vehicle>/<identity>/``; the router's rules then cover the vehicle (regenerate its
    config, or restart ``rca router``, to apply them)."""
    from shared.config import VehicleConfig

    VehicleConfig.model_validate({"vehicle_id": vehicle})   # the id's own rule, said once
    out = Path(directory)
    ca = out / CA_FOLDER
    if not (ca / "ca.key").is_file():
        raise SecurityError(f"no CA in {out} ({ca / 'ca.key'}): rca certs init {out}")
    wanted = names or tuple(i for i in IDENTITIES
                            if i != ROUTER and (sim or i != SIM_IDENTITY))
    unknown = [n for n in wanted if n not in IDENTITIES or n == ROUTER]
    if unknown:
        raise SecurityError(f"no vehicle identity {', '.join(unknown)}: one of "
                            f"{', '.join(i for i in IDENTITIES if i != ROUTER)}")
    registry = _registry(out / ROUTER)
    written: list[Path] = []
    for identity in wanted:
        issued = registry["issued"].setdefault(vehicle, {}).setdefault(identity, [])
        live = [n for n in issued if n not in registry["revoked"]]
        cn = live[-1] if live else common_name(identity, vehicle, len(issued) + 1)
        if cn not in issued:
            issued.append(cn)
        written += _issue(ca, _private_folder(out / vehicle) / identity, identity, cn)
    _save_registry(out / ROUTER, registry)
    return written


def revoke_certs(directory: str | Path, vehicle: str, names: tuple[str, ...]) -> list[str]:
    """Revoke identities of ``vehicle``: their common names leave the router's rules (a
    router applies them when it starts) and their folders, keys included, are removed.
    Issued again, an identity gets a new common name (``.g2``), so the old key stays out.
    Returns the revoked common names."""
    import shutil

    out = Path(directory)
    registry = _registry(out / ROUTER)
    issued = registry["issued"].get(vehicle, {})
    unknown = [n for n in names if n not in issued]
    if unknown:
        raise SecurityError(f"no certificate of {', '.join(unknown)} was issued for {vehicle} "
                            f"in {out}")
    revoked = [cn for n in names for cn in issued[n] if cn not in registry["revoked"]]
    registry["revoked"] += revoked
    _save_registry(out / ROUTER, registry)
    for n in names:
        shutil.rmtree(out / vehicle / n, ignore_errors=True)
    return revoked


def _registry(router: Path) -> dict:
    path = router / REGISTRY_FILE
    return json.loads(path.read_text()) if path.is_file() else {"issued": {}, "revoked": []}


def _save_registry(router: Path, registry: dict) -> None:
    (router / REGISTRY_FILE).write_text(json.dumps(registry, indent=1, sort_keys=True) + "\n")


def router_names(directory: str | Path) -> dict[str, dict[str, list[str]]]:
    """vehicle -> identity -> the common names the router's rules admit (issued, not
    revoked), from the registry in the router's folder (empty: none there)."""
    _, cert, _ = identity_files(directory, ROUTER)
    registry = _registry(cert.parent)
    return {v: {i: [n for n in cns if n not in registry["revoked"]] for i, cns in ids.items()}
            for v, ids in registry["issued"].items()}


def identity_files(directory: str | Path, identity: str, vehicle: str | None = None
                   ) -> tuple[Path, Path, Path]:
    """(ca.pem, NAME.pem, NAME.key) of an identity: in ``directory/<vehicle>/<identity>/``
    (a whole certificate directory), ``directory/<identity>/``, or ``directory`` itself (the
    one folder a process is handed); refused with what is missing."""
    if identity not in IDENTITIES:
        raise SecurityError(f"no identity {identity!r}: one of {', '.join(IDENTITIES)}")
    d = Path(directory)
    places = ([d / vehicle / identity] if vehicle else []) + [d / identity, d]
    for place in places:
        files = (place / "ca.pem", place / f"{identity}.pem", place / f"{identity}.key")
        if all(f.is_file() for f in files):
            return files
    how = f"rca certs issue {d} --vehicle {vehicle or 'ID'} {identity}" \
        if identity != ROUTER else f"rca certs init {d}"
    if identity == SIM_IDENTITY:
        how = f"rca certs init {d} --sim, or rca certs issue {d} --vehicle {vehicle or 'ID'} sim"
    raise SecurityError(f"no certificate and key of {identity!r}"
                        + (f" for vehicle {vehicle!r}" if vehicle and identity != ROUTER else "")
                        + f" in {places[0]} (create them with `{how}`"
                        + ("; a simulation stack's certificates only" if identity ==
                           SIM_IDENTITY else "") + ")")


# --- zenoh configuration --------------------------------------------------------------------

def certificate_status(directory: str | Path) -> list[tuple[str, datetime.datetime, int]]:
    """(name, not valid after, whole days left) of every certificate under ``directory``
    (``planner.wheelchair``, ``router``, ``ca``), soonest first."""
    from cryptography import x509

    now = datetime.datetime.now(datetime.UTC)
    out = {}
    for pem in sorted(Path(directory).rglob("*.pem")):
        cert = x509.load_pem_x509_certificate(pem.read_bytes())
        name = str(cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value)
        end = cert.not_valid_after_utc
        out[name.removesuffix(CN_SUFFIX)] = (end, (end - now).days)   # each copy of ca.pem once
    return sorted(((n, end, days) for n, (end, days) in out.items()), key=lambda row: row[1])


def client_tls(directory: str | Path, identity: str, vehicle: str | None = None
               ) -> dict[str, Any]:
    """``transport/link/tls`` for a client connecting as ``identity`` of ``vehicle``."""
    ca, cert, key = identity_files(directory, identity, vehicle)
    return {"root_ca_certificate": str(ca), "connect_certificate": str(cert),
            "connect_private_key": str(key), "enable_mtls": True,
            "close_link_on_expiration": True}


def router_tls(directory: str | Path, check: bool = True) -> dict[str, Any]:
    """``transport/link/tls`` for the router: its certificate, client certificates required.
    ``check=False`` writes the paths of another machine's folder (a container's mount of the
    router's own folder)."""
    d = Path(directory)
    ca, cert, key = identity_files(d, ROUTER) if check else \
        (d / "ca.pem", d / "router.pem", d / "router.key")
    return {"root_ca_certificate": str(ca), "listen_certificate": str(cert),
            "listen_private_key": str(key), "enable_mtls": True,
            "close_link_on_expiration": True}     # an expired certificate loses its link


#: the identity of ``rca ros2`` and of the ROS 2 peers it serves (an rviz machine's zenoh
#: router connects with it)
ROS2_IDENTITY = "ros2"
#: the identities with rules on a ROS domain's keys: the bridge out, the vehicle boundary
#: (``rca drivers`` reads the robot's sensors, ``rca base`` commands its base controller; a
#: ROS 2 robot's own zenoh router connects as ``drivers``) and the simulator as a ROS 2 robot
ROS2_IDENTITIES = (ROS2_IDENTITY, "drivers", "base", SIM_IDENTITY)


def ros_domain() -> int:
    """The ROS domain the rules cover: ``ROS_DOMAIN_ID``, else 0 (as ``rca ros2``'s default)."""
    return int(os.environ.get("ROS_DOMAIN_ID", "0"))


def acl(vehicles: list[str], ros_domain: int = 0,
        names: dict[str, dict[str, list[str]]] | None = None) -> dict[str, Any]:
    """The router's ``access_control``, from the key table (deny unless a rule allows).

    Every rule names one vehicle's keys exactly (``rca/<vehicle>/estop``), and each
    identity's certificate carries its vehicle (``user.<vehicle>.rca``): one vehicle's user
    cannot command another, and a put on a wildcard (``rca/*/estop``, ``rca/<vehicle>/*``) is
    refused, as zenoh allows a put only where its key is included in a rule's.  Each
    identity reads and is delivered its own vehicle's keys only; the router, every one.
    ROS 2's keys (rmw_zenoh: ``<domain>/<topic>/<type>/<hash>`` and the graph's
    ``@ros2_lv/<domain>/...`` tokens) belong to :data:`ROS2_IDENTITIES` alone: they may put,
    subscribe, declare tokens there and be delivered them; nobody else has a rule there, so
    no service but the boundary's sees ``/rca/costmap`` or can put ``/goal_pose``.  ``names``: the common
    names each vehicle's identities are admitted by (default each one's first, as issued;
    a revoked identity has none, so it may do nothing)."""
    rules: list[dict[str, Any]] = []
    subjects, policies = [], []

    def rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> str:
        rules.append({"id": rule_id, "permission": "allow", "flows": [flow],
                      "messages": messages, "key_exprs": keys})
        return rule_id

    def scoped(vehicle: str) -> list[str]:
        return [rule(f"read {vehicle}", "ingress", ["declare_subscriber",
                     "declare_liveliness_subscriber", "liveliness_query"], [f"rca/{vehicle}/**"]),
                rule(f"deliver {vehicle}", "egress", ["put", "reply", "declare_subscriber",
                     "declare_queryable", "liveliness_token"], [f"rca/{vehicle}/**"])]

    reads = {v: scoped(v) for v in vehicles}
    ros = [f"{ros_domain}/**", f"@ros2_lv/{ros_domain}/**"]
    # queries and queryables too: a transient-local topic's history (``/tf_static``) is
    # asked of its publisher's cache (zenoh-ext's advanced publisher and subscriber)
    ros_rules = [rule("ros2 put ingress", "ingress", ["put", "query", "reply"], ros[:1]),
                 rule("ros2 graph ingress", "ingress", ["liveliness_token", "declare_subscriber",
                      "declare_queryable", "declare_liveliness_subscriber",
                      "liveliness_query"], ros),
                 rule("ros2 deliver egress", "egress", ["put", "query", "reply",
                      "declare_subscriber", "declare_queryable", "liveliness_token"], ros)]
    subjects.append({"id": ROUTER, "cert_common_names": [common_name(ROUTER)]})
    policies.append({"id": ROUTER, "rules": [r for v in vehicles for r in reads[v]],
                     "subjects": [ROUTER]})
    writing = {t.name: writers(t) for t in TOPICS}
    asking = {t.name: askers(t) for t in TOPICS}
    for vehicle in vehicles:
        for identity in IDENTITIES:
            if identity == ROUTER:
                continue
            own = [t.name.replace(OWN, identity) for t in TOPICS if OWN in writing[t.name]]
            puts = [t.name for t in TOPICS if t.kind == "pub" and identity in writing[t.name]]
            puts += [n for n in own if n.startswith("stats/")]
            tokens = [n for n in own if n.startswith("health/")]
            answers = [t.name for t in TOPICS
                       if t.kind == "query" and identity in writing[t.name]]
            asks = [t.name for t in TOPICS if t.kind == "query" and identity in asking[t.name]]
            who = f"{identity}@{vehicle}"
            mine = [rule(f"{who} {suffix} {flow}", flow, messages,
                         [f"rca/{vehicle}/{n}" for n in names])
                    for suffix, flow, messages, names in (
                        ("put", "ingress", ["put"], puts),
                        ("health", "ingress", ["liveliness_token"], tokens),
                        ("answer", "ingress", ["declare_queryable", "reply"], answers),
                        ("answer", "egress", ["query"], answers),
                        ("ask", "ingress", ["query"], asks)) if names]
            if identity in ROS2_IDENTITIES:
                mine += ros_rules
            cns = [common_name(identity, vehicle)] if names is None else \
                names.get(vehicle, {}).get(identity, [])
            if not cns:
                continue                     # never issued, or revoked: no rule admits it
            subjects.append({"id": who, "cert_common_names": cns})
            policies.append({"id": who, "rules": [*reads[vehicle], *mine], "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


#: bytes a message may carry beyond its key's payload limit (the zenoh and msgpack framing)
ENVELOPE_BYTES = 64 * 1024


def largest_message(limits: Limits | None = None) -> int:
    """The largest message the key table allows anywhere (a bulk key's), framing included:
    zenoh's ``transport/link/rx/max_message_size``, so nobody reassembles more."""
    return (limits or Limits()).max_bulk_bytes + ENVELOPE_BYTES


def low_pass_filter(limits: Limits | None = None) -> list[dict[str, Any]]:
    """zenoh's ``low_pass_filter``: every key that is not a bulk one (the estop, stats,
    goals...) is dropped above ``max_message_bytes`` where it enters and where it leaves,
    so the router forwards no large message on them."""
    small = sorted({f"{ANY_VEHICLE}/{t.name.replace(OWN, '*')}" for t in TOPICS if not t.bulk})
    return [{"id": "small keys", "flows": ["ingress", "egress"],
             "messages": ["put", "delete", "query", "reply"], "key_exprs": small,
             "size_limit": (limits or Limits()).max_message_bytes + ENVELOPE_BYTES}]


def router_config(directory: str | Path, listen: list[str], check: bool = True,
                  vehicles: list[str] | None = None, ros_domain: int = 0) -> dict[str, Any]:
    """A whole zenohd config: TLS with mTLS on ``listen``, the access rules for ``vehicles``
    (default: those the router's folder lists), the message limits of the key table, the
    send queues of every session, no scouting, shared memory passed on between clients of
    this host."""
    names = router_names(directory) if check else None
    if vehicles is None:
        vehicles = sorted(names or {})
    if not vehicles:
        raise SecurityError(f"no vehicle for the router's rules: none issued in {directory} "
                            f"(rca certs issue DIR --vehicle ID), and none given")
    return {"mode": "router", "listen": {"endpoints": listen},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": router_tls(directory, check),
                                   "rx": {"max_message_size": largest_message()},
                                   "tx": {"queue": {"size": TX_QUEUES}}},
                          "shared_memory": {"enabled": True}},
            "access_control": acl(vehicles, ros_domain, names or None),
            "low_pass_filter": low_pass_filter()}


def router_config_text(directory: str | Path, listen: list[str], check: bool = True,
                       vehicles: list[str] | None = None, ros_domain: int = 0) -> str:
    """:func:`router_config` as the file zenohd reads (``zenohd -c FILE``)."""
    head = ("// Generated by `rca certs router-config` from the services' cores and the key table; "
            "do not edit.\n")
    return head + json.dumps(router_config(directory, listen, check, vehicles, ros_domain),
                             indent=2) + "\n"
