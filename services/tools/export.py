"""``rca export foxglove IN OUT``: an MCAP the Foxglove app and rerun open as they are
(trained networks go to ONNX with ``rca train export``).

Well-known foxglove-sdk schemas where there is one: the camera as
``CompressedImage`` (JPEG) or ``RawImage``, costmaps as ``Grid``, poses
(odometry, state, ground truth) as ``PoseInFrame`` with the odom -> base_link
and base_link -> camera_optical transforms as ``FrameTransform`` on ``/tf``;
every other key as JSON.  Log times are kept.
"""

from __future__ import annotations

import argparse
import sys

from shared import messages as m
from shared.codec import decode
from shared.keys import topic


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", required=True, metavar="FORMAT")
    p = sub.add_parser("foxglove", help="MCAP with foxglove well-known schemas")
    p.add_argument("input", nargs="+", help="recorded MCAP file(s)")
    p.add_argument("output")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT")


class FoxgloveExporter:
    """A recording's messages, mapped as ``rca view`` maps them, into an MCAP file."""

    def __init__(self, path: str, overwrite: bool = False):
        import foxglove

        from services.view.mapping import FoxgloveMapping
        self.ctx = foxglove.Context()
        self.writer = foxglove.open_mcap(path, allow_overwrite=overwrite, context=self.ctx)
        self.mapping = FoxgloveMapping(self.ctx)

    @property
    def count(self) -> int:
        return self.mapping.count

    def add(self, key: str, msg: m.Stamped, log_time: int) -> None:
        self.mapping.add(key, msg, log_time)

    def close(self) -> None:
        self.writer.close()


def export_foxglove(inputs: list[str], output: str, overwrite: bool = False) -> int:
    from shared.mcapio import check_mcap, read
    for path in inputs:                  # before the output exists: a bad input leaves none
        check_mcap(path)
    out = FoxgloveExporter(output, overwrite)
    try:
        for rec in read(inputs):
            if not rec.valid:
                continue
            parts = rec.topic.split("/", 2)
            try:
                model = topic(parts[2]).model if len(parts) == 3 else None
            except KeyError:
                continue
            if model is None:
                continue
            out.add(rec.topic, decode(model, rec.data, rec.topic), rec.log_time)
    finally:
        out.close()
    return out.count


def run(args: argparse.Namespace) -> int:
    try:
        n = export_foxglove(args.input, args.output, args.force)
    except (OSError, RuntimeError, ValueError) as exc:
        print(f"rca export: {exc}")
        return 1
    print(f"{args.output}: {n} messages in foxglove schemas")
    return 0


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["export", *sys.argv[1:]]))
