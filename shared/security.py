"""Who may be on the bus, and what each may do: certificates, mTLS and the router's access rules.

- **Identities.**  One X.509 certificate per identity of :data:`shared.keys.IDENTITIES`
  (CN ``<name>.rca``), all signed by one CA: :func:`init_certs` (``rca certs init DIR``)
  writes ``DIR/ca.pem`` (and its ``ca.key``) and ``DIR/<name>.pem`` + ``DIR/<name>.key``.
- **Transport.**  The router listens on TLS with mutual authentication
  (``enable_mtls``): a client without a certificate of this CA cannot connect, and
  plain TCP is not listened on at all.  Every process connects with its own
  certificate (:func:`client_tls`).
- **Access.**  The router's ``access_control`` (:func:`acl`) denies by default and is
  generated from the key table's ``writers`` and ``askers``, so it cannot drift from
  it: each identity may put only the keys it writes (and its own ``stats/<name>`` and
  ``health/<name>``), answer only its queryables, ask only the queryables that name it;
  every identity may subscribe (``viewer`` does nothing else).

The rules match ``rca/*/...``: one file serves every vehicle id on a router.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from pathlib import Path
from typing import Any

from shared.config import Limits
from shared.keys import IDENTITIES, OWN, TOPICS

CN_SUFFIX = ".rca"
SECURE_ROUTER = "tls/127.0.0.1:7448"
#: the names a router certificate is valid for, besides ``--host`` ones (zenohd: docker-compose)
ROUTER_HOSTS = ("localhost", "127.0.0.1", "zenohd")
ANY_VEHICLE = "rca/*"

CA_DAYS, CERT_DAYS = 1825, 365      # the CA 5 years, each identity 1 year


class SecurityError(ValueError):
    """A certificate directory that cannot be used (missing files, unknown identity)."""


def common_name(identity: str) -> str:
    return identity + CN_SUFFIX


# --- certificates ---------------------------------------------------------------------------

#: the identity only a simulation stack has: it may publish every sensor and answer the
#: base's estop, so a vehicle's certificates leave it out (``rca certs init --sim``)
SIM_IDENTITY = "sim"


def init_certs(directory: str | Path, hosts: tuple[str, ...] = (), force: bool = False,
               sim: bool = False) -> list[Path]:
    """A CA and one certificate per identity in ``directory``; returns the files written.

    Keys are ECDSA P-256, written 0600; ``ca.key`` signs new certificates and belongs
    off the vehicle.  The simulator's identity only with ``sim`` (a simulation stack): on
    a vehicle no ``sim`` certificate exists, so only the drivers publish the sensors and
    answer the base's estop.  An existing CA is refused unless ``force``: replacing it
    would lock out every vehicle and tool that has the old one.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(directory)
    if (out / "ca.pem").exists() and not force:
        raise SecurityError(f"{out / 'ca.pem'} exists; give --force to replace the CA and every "
                            f"certificate (every holder of the old ones is then locked out)")
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "rca"),
                          x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def write_key(path: Path, key) -> None:
        """Created 0600 (whatever the umask): the key never exists readable by others."""
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key.private_bytes(serialization.Encoding.PEM,
                                      serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption()))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("ca" + CN_SUFFIX)
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=CA_DAYS))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    written = [out / "ca.pem", out / "ca.key"]
    written[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    write_key(written[1], ca_key)
    router_names = list(dict.fromkeys((*ROUTER_HOSTS, *hosts)))
    for identity in IDENTITIES:
        if identity == SIM_IDENTITY and not sim:
            continue
        key = ec.generate_private_key(ec.SECP256R1())
        alt: list[x509.GeneralName] = [x509.DNSName(common_name(identity))]
        if identity == "router":
            for host in router_names:
                try:
                    alt.append(x509.IPAddress(ipaddress.ip_address(host)))
                except ValueError:
                    alt.append(x509.DNSName(host))
        cert = (x509.CertificateBuilder().subject_name(name(common_name(identity)))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        (out / f"{identity}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_key(out / f"{identity}.key", key)
        written += [out / f"{identity}.pem", out / f"{identity}.key"]
    return written


def identity_files(directory: str | Path, identity: str) -> tuple[Path, Path, Path]:
    """(ca.pem, NAME.pem, NAME.key) of an identity; refused with what is missing."""
    if identity not in IDENTITIES:
        raise SecurityError(f"no identity {identity!r}: one of {', '.join(IDENTITIES)}")
    d = Path(directory)
    files = (d / "ca.pem", d / f"{identity}.pem", d / f"{identity}.key")
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        how = f"rca certs init {d} --sim" if identity == SIM_IDENTITY else f"rca certs init {d}"
        raise SecurityError(f"missing {', '.join(missing)} (create them with `{how}`"
                            + ("; a simulation stack's certificates only" if identity ==
                               SIM_IDENTITY else "") + ")")
    return files


# --- zenoh configuration --------------------------------------------------------------------

def certificate_status(directory: str | Path) -> list[tuple[str, datetime.datetime, int]]:
    """(name, not valid after, whole days left) of every certificate in ``directory``,
    soonest first."""
    from cryptography import x509

    now = datetime.datetime.now(datetime.UTC)
    out = []
    for pem in sorted(Path(directory).glob("*.pem")):
        cert = x509.load_pem_x509_certificate(pem.read_bytes())
        end = cert.not_valid_after_utc
        out.append((pem.stem, end, (end - now).days))
    return sorted(out, key=lambda row: row[1])


def client_tls(directory: str | Path, identity: str) -> dict[str, Any]:
    """``transport/link/tls`` for a client connecting as ``identity``."""
    ca, cert, key = identity_files(directory, identity)
    return {"root_ca_certificate": str(ca), "connect_certificate": str(cert),
            "connect_private_key": str(key), "enable_mtls": True,
            "close_link_on_expiration": True}


def router_tls(directory: str | Path, check: bool = True) -> dict[str, Any]:
    """``transport/link/tls`` for the router: its certificate, client certificates required.
    ``check=False`` writes the paths of another machine's directory (a container's mount)."""
    d = Path(directory)
    ca, cert, key = identity_files(d, "router") if check else \
        (d / "ca.pem", d / "router.pem", d / "router.key")
    return {"root_ca_certificate": str(ca), "listen_certificate": str(cert),
            "listen_private_key": str(key), "enable_mtls": True,
            "close_link_on_expiration": True}     # an expired certificate loses its link


def _keys(names) -> list[str]:
    return [f"{ANY_VEHICLE}/{n}" for n in names]


def acl() -> dict[str, Any]:
    """The router's ``access_control``, from the key table (deny unless a rule allows)."""
    read = {"id": "read", "permission": "allow", "flows": ["ingress"],
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": [f"{ANY_VEHICLE}/**"]}
    deliver = {"id": "deliver", "permission": "allow", "flows": ["egress"],
               "messages": ["put", "reply", "declare_subscriber", "declare_queryable",
                            "liveliness_token"],
               "key_exprs": [f"{ANY_VEHICLE}/**"]}
    rules: list[dict[str, Any]] = [read, deliver]
    subjects, policies = [], []
    for identity in IDENTITIES:
        own = [t.name.replace(OWN, identity) for t in TOPICS if OWN in t.writers]
        puts = [t.name for t in TOPICS if t.kind == "pub" and identity in t.writers]
        puts += [n for n in own if n.startswith("stats/")]
        tokens = [n for n in own if n.startswith("health/")]
        answers = [t.name for t in TOPICS if t.kind == "query" and identity in t.writers]
        asks = [t.name for t in TOPICS if t.kind == "query" and identity in t.askers]
        mine = []
        for suffix, flow, messages, names in (
                ("put", "ingress", ["put"], puts),
                ("health", "ingress", ["liveliness_token"], tokens),
                ("answer", "ingress", ["declare_queryable", "reply"], answers),
                ("answer", "egress", ["query"], answers),
                ("ask", "ingress", ["query"], asks)):
            if names:
                rule_id = f"{identity} {suffix} {flow}"
                rules.append({"id": rule_id, "permission": "allow", "flows": [flow],
                              "messages": messages, "key_exprs": _keys(names)})
                mine.append(rule_id)
        subjects.append({"id": identity, "cert_common_names": [common_name(identity)]})
        policies.append({"id": identity, "rules": ["read", "deliver", *mine],
                         "subjects": [identity]})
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


def router_config(directory: str | Path, listen: list[str], check: bool = True) -> dict[str, Any]:
    """A whole zenohd config: TLS with mTLS on ``listen``, the access rules, the message
    limits of the key table, no scouting, shared memory passed on between clients of this
    host."""
    return {"mode": "router", "listen": {"endpoints": listen},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": router_tls(directory, check),
                                   "rx": {"max_message_size": largest_message()}},
                          "shared_memory": {"enabled": True}},
            "access_control": acl(), "low_pass_filter": low_pass_filter()}


def router_config_text(directory: str | Path, listen: list[str], check: bool = True) -> str:
    """:func:`router_config` as the file zenohd reads (``zenohd -c FILE``)."""
    head = ("// Generated by `rca certs router-config` from the key table (shared/keys.py); "
            "do not edit.\n")
    return head + json.dumps(router_config(directory, listen, check), indent=2) + "\n"
