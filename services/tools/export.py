"""``rca export foxglove IN OUT`` (and ``rca export onnx``, trained models): an MCAP the
Foxglove app and rerun open as they are.

Well-known foxglove-sdk schemas where there is one: the camera as
``CompressedImage`` (JPEG) or ``RawImage``, costmaps as ``Grid``, poses
(odometry, state, ground truth) as ``PoseInFrame`` with the odom -> base_link
and base_link -> camera_optical transforms as ``FrameTransform`` on ``/tf``;
every other key as JSON.  Log times are kept.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from shared import messages as m
from shared.codec import decode, jsonable
from shared.keys import topic

MAX_JSON_ARRAY = 20000   # longer arrays are summarised in the JSON channels


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", required=True, metavar="FORMAT")
    p = sub.add_parser("foxglove", help="MCAP with foxglove well-known schemas")
    p.add_argument("input", nargs="+", help="recorded MCAP file(s)")
    p.add_argument("output")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT")
    p = sub.add_parser("onnx", help="trained networks (rca train) to contract ONNX files")
    p.add_argument("--data", required=True, help="the dataset they were trained on")
    p.add_argument("--work", required=True, help="the training work folder")
    p.add_argument("-o", "--out", required=True, help="folder for rca.onnx and semantic.onnx")
    p.add_argument("--profile", default="paper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--holdout", default="")


def _ts(ns: int):
    import foxglove.messages as fm
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pose(p: m.Pose):
    import foxglove.messages as fm
    return fm.Pose(position=fm.Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                   orientation=fm.Quaternion(x=p.orientation.x, y=p.orientation.y,
                                             z=p.orientation.z, w=p.orientation.w))


class FoxgloveExporter:
    def __init__(self, path: str, overwrite: bool = False):
        import foxglove
        self.ctx = foxglove.Context()
        self.writer = foxglove.open_mcap(path, allow_overwrite=overwrite, context=self.ctx)
        self.channels: dict[str, object] = {}
        self.count = 0

    def _channel(self, name: str, kind, model=None):
        """A foxglove channel of a well-known kind, or a JSON channel named after the model."""
        ch = self.channels.get(name)
        if ch is None:
            import json

            import foxglove
            if kind is not None:
                ch = kind(name, context=self.ctx)
            else:
                schema = foxglove.Schema(name=f"rca.{model.__name__}", encoding="jsonschema",
                                         data=json.dumps({"type": "object",
                                                          "title": model.__name__}).encode())
                ch = foxglove.Channel(name, schema=schema, message_encoding="json",
                                      context=self.ctx)
            self.channels[name] = ch
        return ch

    def add(self, key: str, msg: m.Message, log_time: int) -> None:
        import foxglove.channels as fc
        import foxglove.messages as fm
        stamp = _ts(msg.header.stamp)
        if isinstance(msg, m.Image):
            if msg.encoding == "jpeg":
                self._channel(key, fc.CompressedImageChannel).log(fm.CompressedImage(
                    timestamp=stamp, frame_id=msg.header.frame_id, data=msg.data, format="jpeg"),
                    log_time=log_time)
            else:
                step = msg.width * m.IMAGE_CHANNELS[msg.encoding]
                self._channel(key, fc.RawImageChannel).log(fm.RawImage(
                    timestamp=stamp, frame_id=msg.header.frame_id, width=msg.width,
                    height=msg.height, encoding=msg.encoding, step=step, data=msg.data),
                    log_time=log_time)
        elif isinstance(msg, m.Costmap):
            rows, cols = msg.cost.shape
            self._channel(key, fc.GridChannel).log(fm.Grid(
                timestamp=stamp, frame_id=msg.header.frame_id,
                pose=fm.Pose(position=fm.Vector3(x=msg.origin_x, y=msg.origin_y, z=0.0),
                             orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                column_count=cols, cell_size=fm.Vector2(x=msg.resolution, y=msg.resolution),
                row_stride=cols * 4, cell_stride=4,
                fields=[fm.PackedElementField(name="cost", offset=0,
                                              type=fm.PackedElementFieldNumericType.Float32)],
                data=np.ascontiguousarray(msg.cost, dtype="<f4").tobytes()), log_time=log_time)
        elif isinstance(msg, (m.Odometry, m.GroundTruth, m.VehicleState)):
            pose = msg.pose if not isinstance(msg, m.VehicleState) else \
                m.Pose(position=msg.position, orientation=msg.orientation)
            self._channel(key + "/pose", fc.PoseInFrameChannel).log(fm.PoseInFrame(
                timestamp=stamp, frame_id=msg.header.frame_id or "odom", pose=_pose(pose)),
                log_time=log_time)
            if isinstance(msg, m.Odometry):
                self._tf(stamp, msg.header.frame_id or "odom", msg.child_frame_id,
                         pose.position, pose.orientation, log_time)
            self._channel(key, None, type(msg)).log(jsonable(msg.model_dump(), MAX_JSON_ARRAY), log_time=log_time)
        else:
            if isinstance(msg, m.CameraInfo):
                t = msg.camera_in_base
                self._tf(stamp, "base_link", msg.header.frame_id or "camera_optical",
                         t.translation, t.rotation, log_time)
            self._channel(key, None, type(msg)).log(jsonable(msg.model_dump(), MAX_JSON_ARRAY), log_time=log_time)
        self.count += 1

    def _tf(self, stamp, parent: str, child: str, t: m.Vector3, q: m.Quaternion, log_time: int):
        import foxglove.channels as fc
        import foxglove.messages as fm
        self._channel("/tf", fc.FrameTransformChannel).log(fm.FrameTransform(
            timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
            translation=fm.Vector3(x=t.x, y=t.y, z=t.z),
            rotation=fm.Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)), log_time=log_time)

    def close(self) -> None:
        self.writer.close()


def export_foxglove(inputs: list[str], output: str, overwrite: bool = False) -> int:
    from services.recorder.mcapio import read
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
    if args.format == "onnx":
        return _run_onnx(args)
    try:
        n = export_foxglove(args.input, args.output, args.force)
    except (OSError, RuntimeError) as exc:
        print(f"rca export: {exc}")
        return 1
    print(f"{args.output}: {n} messages in foxglove schemas")
    return 0


def _run_onnx(args: argparse.Namespace) -> int:
    from training.commands.train import settings_of
    from training.dataset import load
    from training.export import ExportError
    from training.pipeline import Pipeline
    from training.sessions import DatasetError

    try:
        pipe = Pipeline(load(args.data), args.work, settings_of(args), "cpu", progress=True)
        result = pipe.export(args.out)
    except (DatasetError, ExportError, ValueError) as exc:
        print(f"rca export: {exc}", file=sys.stderr)
        return 2
    for name, r in result.items():
        print(f"{args.out}/{name}.onnx: {r['bytes']} bytes, parity {r['max_abs_diff']}")
    return 0


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["export", *sys.argv[1:]]))
