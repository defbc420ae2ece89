"""``rca dataset build SESSIONS... -o DIR``: patches paired with vibration spectra."""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = sub.add_parser("build", help="build a dataset from recorded sessions")
    p.add_argument("sessions", nargs="+", help="MCAP files (rca recorder / rca sim --record)")
    p.add_argument("-o", "--out", required=True, help="dataset folder")
    p.add_argument("--profile", default="paper", help="settings profile: paper or quick")
    p.add_argument("--jobs", type=int, default=1,
                   help="sessions built at once, one process each (the same bytes as serial); "
                   "with --cluster local, the local cluster's workers")
    p.add_argument("--cluster", metavar="ADDRESS", help="build the sessions on a Dask cluster: "
                   "its scheduler (tcp://HOST:8786), or 'local' (pip install '.[cluster]')")
    p = sub.add_parser("info", help="what a dataset holds")
    p.add_argument("dataset")


def run(args: argparse.Namespace) -> int:
    from shared.parallel import ClusterError
    from training.dataset import build, load
    from training.sessions import DatasetError
    from training.settings import profile

    try:
        if args.action == "build":
            if args.jobs < 1:
                raise ValueError("--jobs must be at least 1")
            ds = build(args.sessions, args.out, profile(args.profile).dataset, jobs=args.jobs,
                       cluster=args.cluster)
        else:
            ds = load(args.dataset)
    except (DatasetError, ValueError, ClusterError) as exc:
        print(f"rca dataset: {exc}", file=sys.stderr)
        return 2
    info = ds.info
    print(f"{ds.root}: {info['samples']} samples, classes {info['classes']}, "
          f"digest {info['digest'][:12]}")
    for s in info["sessions"]:
        print(f"  {s['name']}: {s['frames_used']}/{s['frames']} frames, {s['windows']} windows, "
              f"{s['samples']} samples")
    print("  dropped: " + ", ".join(f"{k} {v}" for k, v in info["dropped"].items()))
    return 0
