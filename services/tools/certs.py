"""``rca certs init DIR``: a CA and one certificate per identity, for the secure bus;
``rca certs router-config DIR``: the zenohd config (TLS, mTLS, access rules) for them.

    rca certs init certs/                       # ca.pem, router.pem/.key, planner.pem/.key, ...
    rca certs init certs/ --sim                 # ...and sim.pem/.key, for a simulation stack
    rca certs status certs/                     # each certificate's expiry, soonest first
    rca certs router-config certs/ --out certs/router.json5
    zenohd -c certs/router.json5                # or: rca router --certs certs/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.keys import IDENTITIES
from shared.security import (
    SECURE_ROUTER,
    SIM_IDENTITY,
    SecurityError,
    certificate_status,
    init_certs,
    router_config_text,
)

EXPIRY_WARNING_DAYS = 30


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="op", required=True)
    init = sub.add_parser("init", help="create the CA and a certificate per identity")
    init.add_argument("dir")
    init.add_argument("--host", action="append", default=[],
                      help="another name or address the router is reached at, repeatable")
    init.add_argument("--force", action="store_true", help="replace an existing CA")
    init.add_argument("--sim", action="store_true", help="also the simulator's identity, for a "
                      "simulation stack (never on a vehicle: it may publish every sensor and "
                      "confirm the base's estop)")
    st = sub.add_parser("status", help="each certificate's expiry date, soonest first")
    st.add_argument("dir")
    rc = sub.add_parser("router-config", help="print or write the router's zenohd config")
    rc.add_argument("dir", help="the certificate directory as the router sees it")
    rc.add_argument("--listen", action="append", help=f"endpoint (default {SECURE_ROUTER})")
    rc.add_argument("--out", help="write here instead of printing")
    rc.add_argument("--unchecked", action="store_true",
                    help="do not check that the files exist (a container's mount)")


def run(args: argparse.Namespace) -> int:
    try:
        if args.op == "init":
            files = init_certs(args.dir, tuple(args.host), force=args.force, sim=args.sim)
            names = [i for i in IDENTITIES if args.sim or i != SIM_IDENTITY]
            print(f"rca certs: wrote {len(files)} files into {args.dir}: ca.pem and "
                  f"NAME.pem + NAME.key for {', '.join(names)}")
            print(f"rca certs: {Path(args.dir) / 'ca.key'} signs certificates: keep it off the "
                  f"vehicle; give each machine only the identities it runs")
            return 0
        if args.op == "status":
            return _status(args.dir)
        text = router_config_text(args.dir, args.listen or [SECURE_ROUTER],
                                  check=not args.unchecked)
    except SecurityError as exc:
        print(f"rca certs: {exc}", file=sys.stderr)
        return 2
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text, end="")
    return 0


def _status(directory: str) -> int:
    """Exit 1 when a certificate has expired (a link with it is closed at expiry)."""
    rows = certificate_status(directory)
    if not rows:
        raise SecurityError(f"no certificates in {directory} (rca certs init {directory})")
    for name, end, days in rows:
        note = "EXPIRED" if days < 0 else "renew soon" if days < EXPIRY_WARNING_DAYS else ""
        print(f"{name:<10} valid until {end:%Y-%m-%d %H:%M} UTC  {days:>5} days  {note}")
    return 1 if rows[0][2] < 0 else 0
