"""``rca record start|stop|status`` (the recorder's control) and ``info|recover FILE``.

``rca record check SESSION...`` is training's (``training/commands/check.py``, through
``services.cli.ACTIONS``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shared import messages as m
from shared.service import add_bus_arguments, ask


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    for action, text in [("start", "start a session"), ("stop", "stop the session"),
                         ("status", "is it recording, where, how much, drops")]:
        p = sub.add_parser(action, help=text)
        add_bus_arguments(p)
    p = sub.add_parser("info", help="channels, counts, rates, duration, drops, metadata")
    p.add_argument("files", nargs="+")
    sub.add_parser("check", help="what training needs of each session, measured and judged "
                   "(rca record check -h; needs the train extra)", add_help=False)
    p = sub.add_parser("recover", help="rewrite a crashed file with a summary and an index")
    p.add_argument("file")
    p.add_argument("-o", "--output", help="default: FILE with .recovered.mcap")
    p.add_argument("--vehicle", default=None, help="vehicle id (default: from the file)")


def run(args: argparse.Namespace) -> int:
    if args.action == "info":
        return _info(args.files)
    if args.action == "recover":
        return _recover(args)
    reply = ask(args, f"rca record {args.action}", "recorder/control",
                m.RecorderRequest(header=m.Header(stamp=0), op=args.action))
    if reply is None:
        return 1
    state = "recording" if reply.recording else f"not recording ({reply.stopped})" \
        if reply.stopped else "not recording"
    disk = "" if reply.disk_free_bytes is None else \
        f"; disk {reply.disk_free_bytes / 1e9:.1f} GB free" + (
            f", {reply.hours_left:.1f} h left at this rate" if reply.hours_left is not None
            else "")
    print(f"{state}; {reply.path or 'no file yet'}; {reply.messages} messages, "
          f"{reply.bytes / 1e6:.1f} MB; drops {reply.drops or 'none'}{disk}")
    return 0


def _vehicle_of(path: str) -> str:
    from shared.mcapio import read_metadata
    meta, _ = read_metadata(path)
    return meta.get("rca.session", {}).get("vehicle", "wheelchair")


def _recover(args) -> int:
    from shared.mcapio import recover
    out = args.output or str(Path(args.file).with_suffix("")) + ".recovered.mcap"
    try:
        n, complete = recover(args.file, out, args.vehicle or _vehicle_of(args.file))
    except (OSError, ValueError) as exc:          # FileExistsError is an OSError
        print(f"rca record recover: {exc}")
        return 1
    print(f"{out}: {n} messages recovered"
          f"{' (the file was complete already)' if complete else ' from a crashed file'}")
    return 0


def _info(files) -> int:
    from shared.mcapio import info
    for f in files:
        if not Path(f).exists():
            print(f"rca record info: no such file {f}")
            return 1
    try:
        i = info(files)
    except (OSError, ValueError) as exc:
        print(f"rca record info: {exc}")
        return 1
    duration = (i.end - i.start) * 1e-9 if i.start is not None and i.end is not None \
        else 0.0
    print(f"files: {', '.join(files)}{'' if i.complete else '  (INCOMPLETE: crashed, see recover)'}")
    print(f"duration: {duration:.1f} s; messages: {sum(c.count for c in i.channels.values())}")
    print(f"{'key':<42} {'messages':>9} {'rate Hz':>8} {'MB':>8} {'invalid':>8}  schema")
    for key, c in sorted(i.channels.items()):
        print(f"{key:<42} {c.count:>9} {c.rate():>8.2f} {c.bytes / 1e6:>8.2f} {c.invalid:>8}  "
              f"{c.schema}")
    for name, data in i.metadata.items():
        shown = {k: (v if len(v) < 80 else v[:77] + "...") for k, v in data.items()}
        print(f"metadata {name}: {json.dumps(shown)}")
    return 0


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["record", *sys.argv[1:]]))
