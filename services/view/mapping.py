"""Our messages in Foxglove's well-known schemas: one mapping for the recording export
(``rca export foxglove``) and the live view (``rca view``).

The camera as ``CompressedImage`` (JPEG) or ``RawImage``, the per-patch costs as
``ImageAnnotations`` over it, costmaps as ``Grid``, poses (odometry, state, ground
truth) as ``PoseInFrame`` with the odom -> base_link and base_link -> camera_optical
transforms as ``FrameTransform`` on ``/tf``, the planner's path and the goal as
``SceneUpdate``; every key also (or only) as JSON with its model's name, so every
field can be plotted.
"""

from __future__ import annotations

import numpy as np

from shared import messages as m
from shared.codec import jsonable

MAX_JSON_ARRAY = 20000   # longer arrays are summarised in the JSON channels


def _ts(ns: int):
    import foxglove.messages as fm
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pose(p: m.Pose):
    import foxglove.messages as fm
    return fm.Pose(position=fm.Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                   orientation=fm.Quaternion(x=p.orientation.x, y=p.orientation.y,
                                             z=p.orientation.z, w=p.orientation.w))


def grid_layers(msg: m.Costmap) -> tuple[list[str], bytes]:
    """A costmap's layers as a Grid's float32 fields, interleaved per cell: the cost, and
    the confidence where there is one."""
    names = ["cost"] + (["confidence"] if msg.confidence is not None else [])
    layers = [msg.cost] + ([msg.confidence] if msg.confidence is not None else [])
    return names, np.ascontiguousarray(np.stack(layers, axis=-1), dtype="<f4").tobytes()


class FoxgloveMapping:
    """Our messages on foxglove channels of one ``foxglove.Context``: what the context's
    sinks get (an MCAP file for ``rca export foxglove``, the WebSocket server of
    ``rca view``).  ``live`` sends raw camera frames as JPEG (a WebSocket carries 4 MB
    frames badly) and draws the per-patch costs over the image."""

    def __init__(self, ctx, live: bool = False):
        self.ctx, self.live = ctx, live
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

    def add(self, key: str, msg: m.Stamped, log_time: int) -> None:
        import foxglove.channels as fc
        import foxglove.messages as fm
        stamp = _ts(msg.header.stamp)
        if isinstance(msg, m.Image):
            if self.live:
                msg = msg.to_jpeg()
            if msg.encoding == "jpeg":
                self._channel(key, fc.CompressedImageChannel).log(fm.CompressedImage(
                    timestamp=stamp, frame_id=msg.header.frame_id, data=bytes(msg.data),
                    format="jpeg"), log_time=log_time)
            else:
                step = msg.width * m.IMAGE_CHANNELS[msg.encoding]
                self._channel(key, fc.RawImageChannel).log(fm.RawImage(
                    timestamp=stamp, frame_id=msg.header.frame_id, width=msg.width,
                    height=msg.height, encoding=msg.encoding, step=step, data=bytes(msg.data)),
                    log_time=log_time)
        elif isinstance(msg, m.Costmap):
            names, data = grid_layers(msg)
            cols, cell = msg.cost.shape[1], 4 * len(names)
            self._channel(key, fc.GridChannel).log(fm.Grid(
                timestamp=stamp, frame_id=msg.header.frame_id,
                pose=fm.Pose(position=fm.Vector3(x=msg.origin_x, y=msg.origin_y, z=0.0),
                             orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                column_count=cols, cell_size=fm.Vector2(x=msg.resolution, y=msg.resolution),
                row_stride=cols * cell, cell_stride=cell,
                fields=[fm.PackedElementField(name=name, offset=4 * i,
                                              type=fm.PackedElementFieldNumericType.Float32)
                        for i, name in enumerate(names)],
                data=data), log_time=log_time)
        elif isinstance(msg, m.ImageCost):
            self._annotations(key, msg, stamp, log_time)
            self._json(key, msg, log_time)
        elif isinstance(msg, (m.Path, m.Goal)):
            self._scene(key, msg, stamp, log_time)
            self._json(key, msg, log_time)
        elif isinstance(msg, (m.Odometry, m.GroundTruth, m.VehicleState)):
            pose = msg.pose if not isinstance(msg, m.VehicleState) else \
                m.Pose(position=msg.position, orientation=msg.orientation)
            self._channel(key + "/pose", fc.PoseInFrameChannel).log(fm.PoseInFrame(
                timestamp=stamp, frame_id=msg.header.frame_id or "odom", pose=_pose(pose)),
                log_time=log_time)
            if isinstance(msg, m.Odometry):
                self._tf(stamp, msg.header.frame_id or "odom", msg.child_frame_id,
                         pose.position, pose.orientation, log_time)
            self._json(key, msg, log_time)
        else:
            if isinstance(msg, m.CameraInfo):
                t = msg.camera_in_base
                self._tf(stamp, "base_link", msg.header.frame_id or "camera_optical",
                         t.translation, t.rotation, log_time)
            self._json(key, msg, log_time)
        self.count += 1

    def _json(self, key: str, msg: m.Message, log_time: int) -> None:
        """The whole message as JSON on a channel named after its model."""
        self._channel(key, None, type(msg)).log(jsonable(msg.model_dump(), MAX_JSON_ARRAY),
                                                log_time=log_time)

    def _tf(self, stamp, parent: str, child: str, t: m.Vector3, q: m.Quaternion, log_time: int):
        import foxglove.channels as fc
        import foxglove.messages as fm
        self._channel("/tf", fc.FrameTransformChannel).log(fm.FrameTransform(
            timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
            translation=fm.Vector3(x=t.x, y=t.y, z=t.z),
            rotation=fm.Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)), log_time=log_time)

    def _annotations(self, key: str, msg: m.ImageCost, stamp, log_time: int) -> None:
        """The per-patch costs as boxes over the camera image, green (0) to red (1)."""
        import foxglove.channels as fc
        import foxglove.messages as fm
        points, texts = [], []
        for (x0, y0, x1, y1), c in zip(msg.boxes, np.asarray(msg.cost, float)):
            c = float(np.clip(c, 0.0, 1.0)) if np.isfinite(c) else 0.0
            colour = fm.Color(r=c, g=1.0 - c, b=0.0, a=1.0)
            points.append(fm.PointsAnnotation(
                timestamp=stamp, type=fm.PointsAnnotationType.LineLoop,
                points=[fm.Point2(x=float(x), y=float(y)) for x, y in
                        ((x0, y0), (x1, y0), (x1, y1), (x0, y1))],
                outline_color=colour, thickness=3.0))
            texts.append(fm.TextAnnotation(timestamp=stamp, position=fm.Point2(
                x=float(x0) + 8, y=float(y0) + 24), text=f"{c:.2f}", font_size=20.0,
                text_color=colour))
        self._channel(key + "/annotations", fc.ImageAnnotationsChannel).log(
            fm.ImageAnnotations(points=points, texts=texts), log_time=log_time)

    def _scene(self, key: str, msg: m.Path | m.Goal, stamp, log_time: int) -> None:
        """The planner's path as a line, the goal as a sphere, in their frames."""
        import foxglove.channels as fc
        import foxglove.messages as fm
        frame = msg.header.frame_id or "odom"
        if isinstance(msg, m.Path):
            entity = fm.SceneEntity(
                timestamp=stamp, frame_id=frame, id="path", lines=[fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineStrip, thickness=0.05,
                    color=fm.Color(r=0.1, g=0.4, b=1.0, a=1.0),
                    points=[fm.Point3(x=float(x), y=float(y), z=0.02)
                            for x, y, _ in np.asarray(msg.poses, float)])])
        else:
            if msg.point is None:
                return
            entity = fm.SceneEntity(timestamp=stamp, frame_id=frame, id="goal", spheres=[
                fm.SpherePrimitive(pose=fm.Pose(position=fm.Vector3(
                    x=msg.point.x, y=msg.point.y, z=0.2), orientation=fm.Quaternion(w=1.0)),
                    size=fm.Vector3(x=2 * msg.tolerance, y=2 * msg.tolerance, z=0.4),
                    color=fm.Color(r=1.0, g=0.8, b=0.0, a=0.6))])
        self._channel(key + "/scene", fc.SceneUpdateChannel).log(
            fm.SceneUpdate(entities=[entity]), log_time=log_time)
