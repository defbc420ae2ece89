"""``rca adapt``: learn the ground the chair crosses, live (docs/adaptation.md);
``rca adapt status | reset | save NAME``: ask the running learner."""

from __future__ import annotations

import argparse
import sys

from shared import messages as m
from shared.service import add_bus_arguments, ask, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", nargs="?", choices=("status", "reset", "save"),
                        help="ask the running learner: what it has learnt; start over from "
                        "the shipped model; keep the model it serves as adapted/NAME.onnx "
                        "(omit to run the learner)")
    parser.add_argument("name", nargs="?", help="save: the model's name")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.action:
        return _control(args)
    try:
        import torch
    except ImportError:
        print("rca adapt learns with torch: pip install '.[train]'", file=sys.stderr)
        return 2

    def make(bus, cfg):
        from services.adapt.config import AdaptSettings
        from services.adapt.core import AdaptCore
        from services.adapt.node import AdaptNode

        s = cfg.section("adapt", AdaptSettings)
        torch.set_num_threads(s.threads)          # one core
        return AdaptNode(bus, AdaptCore.from_config(cfg))   # learning at [adapt] nice

    return run_service("adapt", make, args)


def _control(args: argparse.Namespace) -> int:
    reply = ask(args, "rca adapt", "adapt/control",
                m.AdaptRequest(header=m.Header(stamp=0), op=args.action, name=args.name))
    if reply is None:
        return 1
    print(f"from {reply.base_model}; serving {reply.serving or 'the base model'}; "
          f"{reply.pairs} patches learnt, {reply.pending_frames} frames waiting")
    print(f"  per class: {reply.per_class or 'none'}; {reply.steps} steps, loss "
          f"{'-' if reply.loss is None else f'{reply.loss:.4f}'}; {reply.exports} models")
    if reply.last_swap:
        print(f"  last swap: {reply.last_swap}")
    if reply.saved:
        print(f"  saved: {reply.saved} (rca backend rca --model {reply.saved})")
    return 0


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["adapt", *sys.argv[1:]]))
