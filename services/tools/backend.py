"""``rca backend [NAME] [--model FILE]``: show or switch the terrain backend, live."""

from __future__ import annotations

import argparse

from shared import messages as m
from shared.service import add_bus_arguments, ask


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", help="a backend the service offers, e.g. rca, "
                        "semantic, geometric (omit to show them)")
    parser.add_argument("--model", help="an ONNX file for the backend, by its name under the "
                        "terrain service's models folder ([terrain] models_dir): rca.onnx, "
                        "adapted/NAME.onnx")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    req = m.BackendRequest(header=m.Header(stamp=0), op="set" if args.name else "get",
                           backend=args.name, model=args.model)
    reply = ask(args, "rca backend", "terrain/backend", req, timeout=30.0)
    if reply is None:
        return 1
    print(f"current: {reply.current}; available: {', '.join(reply.available)}")
    for name, model_id in reply.model_ids.items():
        print(f"  {name}: {model_id}")
    return 0
