"""``rca planner``: the shared-autonomy local planner."""

from __future__ import annotations

import argparse
import sys

from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.planner.core import PlannerCore
    from services.planner.node import PlannerNode
    return run_service("planner", lambda bus, cfg: PlannerNode(bus, PlannerCore.from_config(cfg)),
                       args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["planner", *sys.argv[1:]]))
