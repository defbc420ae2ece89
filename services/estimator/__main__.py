"""``rca estimator``: vehicle state, vibration spectra and live PMI."""

from __future__ import annotations

import argparse
import sys

from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.estimator.core import EstimatorCore
    from shared.wiring import CoreNode
    return run_service("estimator", lambda bus, cfg: CoreNode(bus, EstimatorCore.from_config(cfg)), args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["estimator", *sys.argv[1:]]))
