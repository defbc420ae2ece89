"""``rca router``: a Zenoh router (zenoh-python in router mode) that every service connects to.

It listens on tcp/127.0.0.1:7447 by default, the endpoint the services connect
to; ``--listen tcp/0.0.0.0:7447`` opens it to the network.
"""

from __future__ import annotations

import argparse
import sys

from shared.config import DEFAULT_ROUTER
from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return run_service("router", lambda bus, cfg: None, args, mode="router",
                       default_listen=[DEFAULT_ROUTER])


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["router", *sys.argv[1:]]))
