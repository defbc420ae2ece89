"""``rca terrain``: camera frames to costmaps, with live-swappable backends."""

from __future__ import annotations

import argparse
import logging
import sys

from shared.service import add_bus_arguments, run_service

log = logging.getLogger("rca.terrain")


def configure(parser: argparse.ArgumentParser) -> None:
    from services.terrain.backends import backend_names

    parser.add_argument("--backend", choices=backend_names(),
                        help="the backend to start with (default: [terrain] backend)")
    parser.add_argument("--model", help="model file for the starting backend")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.terrain.core import TerrainCore
    from shared.wiring import CoreNode

    def make(bus, cfg):
        core = TerrainCore.from_config(cfg, args.backend, args.model)  # a bad model: no start
        log.info("terrain: serving %s (%s)", core.backend.name, core.backend.model_id)
        return CoreNode(bus, core)

    return run_service("terrain", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["terrain", *sys.argv[1:]]))
