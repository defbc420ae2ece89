"""``rca``: one command line for every service and tool of the stack.

Each command is a module with ``configure(parser)`` and ``run(args) -> int``,
imported only when it runs, so ``rca --help`` stays fast and the vehicle-side
commands never import training code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from shared.manifest import services

#: the tools: command -> (module, one-line help).  The services' commands come from
#: their manifests (``services/<name>/service.py``, ``shared/manifest.py``).
TOOLS: dict[str, tuple[str, str]] = {
    "backend": ("services.tools.backend", "show or switch the terrain backend, live"),
    "goal": ("services.tools.goal", "send a goal point or heading to the planner"),
    "estop": ("services.tools.estop", "engage the emergency stop (latched), or --release it"),
    "certs": ("services.tools.certs", "certificates and access rules for the secure bus"),
    "record": ("services.tools.record", "start, stop, status of the recorder; info, recover FILE"),
    "replay": ("services.tools.replay", "publish a recording again with its original timing"),
    "calibrate": ("services.tools.calibrate",
                  "camera intrinsics from checkerboard views; its height and pitch from the floor"),
    "import": ("services.tools.bag", "a robot's rosbag2 (sqlite3 or MCAP) as a session to train on"),
    "export": ("services.tools.export", "a recording to Foxglove schemas; trained networks to ONNX"),
    "dataset": ("training.commands.dataset", "build a training dataset from recorded sessions"),
    "train": ("training.commands.train", "train the RCA and semantic models from recordings"),
    "eval": ("evaluation.command", "closed-loop evaluation: scenes x backends x runs, PMI"),
    "up": ("services.up.__main__", "the whole stack on this machine, supervised, live status"),
    "status": ("services.tools.status", "liveliness, rates and backend of a running stack"),
    "keys": ("services.tools.keys", "print the key table for a vehicle"),
    "schema": ("services.tools.schema", "print the JSON Schema of a key's message"),
    "echo": ("services.tools.echo", "print the messages on a key, decoded"),
}
COMMANDS: dict[str, tuple[str, str]] = {
    **{s.cli: (s.module, s.help) for s in services()}, **TOOLS}
#: actions of a command that another module runs: (command, action) -> (module, help).
#: ``rca record check`` judges a session by training's own rules, so training runs it.
ACTIONS: dict[tuple[str, str], tuple[str, str]] = {
    ("record", "check"): ("training.commands.check",
                          "what training needs of each session, measured and judged"),
}


TRAIN_EXTRA = ("torch", "sklearn", "scipy", "matplotlib")


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rca", description="Ride comfort-aware navigation for robotic wheelchairs.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for name, (_, text) in COMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    return parser


def command_parser(name: str, action: str | None = None) -> argparse.ArgumentParser:
    """The full parser of one command, or of one of its :data:`ACTIONS` (imports its
    module)."""
    module_name, text = ACTIONS[(name, action)] if action else COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=" ".join(["rca", name] + ([action] if action else [])),
                                     description=text)
    module.configure(parser)
    parser.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        args = _top_parser().parse_args(argv)  # prints help or an error for unknown commands
        if args.version:
            from importlib.metadata import version
            print(f"rca {version('rca-nav')}")
            return 0
        _top_parser().print_help()
        return 0 if argv == [] or argv[0] in ("-h", "--help") else 2
    name, rest = argv[0], argv[1:]
    action = rest[0] if rest and (name, rest[0]) in ACTIONS else None
    try:
        args = command_parser(name, action).parse_args(rest[1:] if action else rest)
        return int(args._run(args) or 0)
    except ModuleNotFoundError as exc:
        if exc.name not in TRAIN_EXTRA:
            raise
        print(f"rca {argv[0]}: needs {exc.name}, from the train extra: "
              f"pip install 'rca-nav[train]'", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
