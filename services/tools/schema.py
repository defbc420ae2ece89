"""``rca schema KEY``: the JSON Schema of the message on a key (what the recorder stores)."""

from __future__ import annotations

import argparse
import json

from shared.keys import topic


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key", help="key name without the rca/<v>/ prefix, e.g. sensors/imu")
    parser.add_argument("--request", action="store_true", help="a queryable's request instead")


def run(args: argparse.Namespace) -> int:
    try:
        t = topic(args.key)
    except KeyError as exc:
        print(f"rca schema: {exc.args[0]}")
        return 2
    model = t.request if args.request else t.model
    if model is None:
        print(f"rca schema: {args.key} carries no payload ({t.kind})")
        return 2
    print(json.dumps(model.model_json_schema(), indent=2))
    return 0
