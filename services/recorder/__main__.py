"""``rca recorder``: record the vehicle's keys to MCAP sessions (``rca record start|stop``)."""

from __future__ import annotations

import argparse
import sys

from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="session directory (default: [recorder] out_dir, sessions/)")
    parser.add_argument("--autostart", action="store_true", help="start recording at once")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.recorder.node import RecorderNode

    def make(bus, cfg):
        if args.autostart:
            cfg.sections.setdefault("recorder", {})["autostart"] = True
        return RecorderNode(bus, cfg, args.out)

    return run_service("recorder", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["recorder", *sys.argv[1:]]))
