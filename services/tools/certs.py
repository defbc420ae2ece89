"""``rca certs init DIR``: a CA and the certificates of the router and one vehicle, for the
secure bus; ``rca certs issue DIR --vehicle ID``: another vehicle's (or one identity again);
``rca certs router-config DIR``: the zenohd config (TLS, mTLS, access rules) for them.

    rca certs init certs/                       # certs/ca/ (the CA's key: keep it off the
                                                #   vehicle), certs/router/, certs/wheelchair/NAME/
    rca certs init certs/ --sim                 # ...and the simulator's, for a simulation stack
    rca certs issue certs/ --vehicle chair2     # a second vehicle on the same router
    rca certs revoke certs/ user --vehicle wheelchair   # a lost key: out of the rules
    rca certs status certs/                     # each certificate's expiry, soonest first
    rca certs router-config certs/router --out certs/router.json5
    zenohd -c certs/router.json5                # or: rca router --certs certs/router

Each identity's folder holds its certificate, its key and the CA's certificate, nothing
else: hand each process (each container) its own folder only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.security import (
    SECURE_ROUTER,
    SecurityError,
    certificate_status,
    init_certs,
    issue_certs,
    revoke_certs,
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
    init.add_argument("--vehicle", default="wheelchair", help="the vehicle id the identities "
                      "are for (the config's vehicle_id; default wheelchair)")
    issue = sub.add_parser("issue", help="certificates for another vehicle, or identities again, "
                           "from the CA of DIR")
    issue.add_argument("dir")
    issue.add_argument("names", nargs="*", metavar="NAME",
                       help="identities (default: every one a vehicle has)")
    issue.add_argument("--vehicle", required=True, help="the vehicle id")
    issue.add_argument("--sim", action="store_true", help="with the simulator's identity")
    revoke = sub.add_parser("revoke", help="take identities out of the router's rules (a lost "
                            "or stolen key) and remove their folders")
    revoke.add_argument("dir")
    revoke.add_argument("names", nargs="+", metavar="NAME")
    revoke.add_argument("--vehicle", required=True, help="the vehicle id")
    st = sub.add_parser("status", help="each certificate's expiry date, soonest first")
    st.add_argument("dir")
    rc = sub.add_parser("router-config", help="print or write the router's zenohd config")
    rc.add_argument("dir", help="the certificate directory as the router sees it")
    rc.add_argument("--listen", action="append", help=f"endpoint (default {SECURE_ROUTER})")
    rc.add_argument("--out", help="write here instead of printing")
    rc.add_argument("--unchecked", action="store_true",
                    help="do not check that the files exist (a container's mount)")
    rc.add_argument("--vehicle", action="append", dest="vehicles", metavar="ID",
                    help="a vehicle the rules cover, repeatable (default: those DIR lists)")
    rc.add_argument("--ros-domain", type=int, default=0, help="the ROS 2 domain whose keys the "
                    "ros2 identity alone may use (default 0)")


def run(args: argparse.Namespace) -> int:
    try:
        if args.op in ("init", "issue"):
            if args.op == "init":
                files = init_certs(args.dir, tuple(args.host), force=args.force, sim=args.sim,
                                   vehicle=args.vehicle)
            else:
                files = issue_certs(args.dir, args.vehicle, tuple(args.names), sim=args.sim)
            folders = sorted({str(f.parent) for f in files})
            print(f"rca certs: wrote {len(files)} files, one folder per key: {', '.join(folders)}")
            print(f"rca certs: {Path(args.dir) / 'ca'} holds the CA's key, which signs "
                  f"certificates: keep it off the vehicle; give each process only its own folder")
            if args.op == "issue":
                print(f"rca certs: the router's rules now cover {args.vehicle}: regenerate its "
                      f"config (rca certs router-config) or restart rca router")
            return 0
        if args.op == "revoke":
            gone = revoke_certs(args.dir, args.vehicle, tuple(args.names))
            print(f"rca certs: revoked {', '.join(gone) or 'nothing new'}; a router applies it "
                  f"when it starts: restart rca router (rca up starts one per run), or "
                  f"regenerate zenohd's config (rca certs router-config) and restart zenohd; "
                  f"the services reconnect by themselves")
            return 0
        if args.op == "status":
            return _status(args.dir)
        text = router_config_text(args.dir, args.listen or [SECURE_ROUTER],
                                  check=not args.unchecked, vehicles=args.vehicles,
                                  ros_domain=args.ros_domain)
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
        print(f"{name:<20} valid until {end:%Y-%m-%d %H:%M} UTC  {days:>5} days  {note}")
    return 1 if rows[0][2] < 0 else 0
