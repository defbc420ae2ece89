"""``rca import BAG -o SESSION.mcap``: a robot's rosbag2 (sqlite3 or MCAP storage, read by
``rosbags``) as a session ``rca train``, ``rca dataset`` and ``rca replay`` take.

The bag's topics are read as the drivers bridge reads them live (``rca drivers``: the
mapping table of ``services/ros2/sensors.py`` on ``[ros2.topics]``' names, the same
deserialising, checks and frame rules, ``services.drivers.core``), so a recorded drive and
a live one become the same messages.  ``/tf_static`` is read first, wherever the bag has
it.  A topic of the mapping whose type is another, or whose every sample is refused (a
bag without the TF that puts its frames in base_link, an image encoding the stack cannot
read) is refused by name with the first reason, and no session is left; samples refused
here and there are counted and the rest imported.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path


class BagError(ValueError):
    """The bag cannot be imported; the message names the topic and why."""


@dataclass
class Imported:
    path: Path
    messages: dict[str, int] = field(default_factory=dict)       # topic -> imported
    refused: dict[str, int] = field(default_factory=dict)        # topic -> refused
    reasons: dict[str, str] = field(default_factory=dict)        # topic -> the first reason


def import_bag(bag: str | Path, out: str | Path, cfg) -> Imported:
    """Read ``bag`` into a new session file ``out`` (raises ``BagError``, leaving none)."""
    from rosbags.rosbag2 import Reader

    from services.drivers.core import DriversCore
    from services.recorder.core import session_metadata
    from services.ros2.sensors import SENSORS
    from shared.codec import encode
    from shared.mcapio import SessionWriter

    out = Path(out)
    core = DriversCore.from_config(cfg)
    rows = {topic: sensor for sensor, topic in core.subscriptions()}
    result = Imported(out)
    try:
        reader = Reader(Path(bag))
        reader.open()
    except Exception as exc:           # rosbags' own errors: not a bag, unknown storage
        raise BagError(f"{bag}: not a rosbag2 rosbags can read: {exc}") from None
    writer = SessionWriter(out, cfg.vehicle_id)
    try:
        writer.metadata("rca.session", {**session_metadata(cfg.vehicle_id,
                                                           cfg.model_dump(mode="json")),
                                        "imported_from": str(bag)})
        ours = [c for c in reader.connections if c.topic in rows]
        for c in ours:
            if c.msgtype != rows[c.topic].rostype:
                raise BagError(f"{c.topic}: is {c.msgtype}, the mapping reads "
                                   f"{rows[c.topic].rostype} there ([ros2.topics])")
        latched = [c for c in ours if rows[c.topic].latched]
        rest = [c for c in ours if not rows[c.topic].latched]
        for group in (latched, rest):
            if not group:
                continue
            for conn, _, raw in reader.messages(connections=group):
                sensor = rows[conn.topic]
                try:
                    msg = core.on_sample(sensor.name, bytes(raw))
                except ValueError as exc:
                    result.refused[conn.topic] = result.refused.get(conn.topic, 0) + 1
                    result.reasons.setdefault(conn.topic, str(exc))
                    continue
                result.messages[conn.topic] = result.messages.get(conn.topic, 0) + 1
                if msg is not None:            # TF feeds the frames only
                    assert sensor.key is not None
                    writer.add(writer.keys[sensor.key], encode(msg), msg.header.stamp)
        for topic, n in result.refused.items():
            if topic not in result.messages:
                raise BagError(f"{topic}: every sample refused ({n}): "
                                   f"{result.reasons[topic]}")
        cameras = {s.rostype: s.name for s in SENSORS if s.key == "sensors/camera/image"}
        if not any(rows[t].key == "sensors/camera/image" for t in result.messages):
            for c in reader.connections:
                if c.msgtype in cameras and c.topic not in rows:
                    raise BagError(f"{c.topic} ({c.msgtype}) is not read: [ros2.topics] "
                                   f"{cameras[c.msgtype]} = \"{c.topic}\" reads it")
        if not any(rows[t].key for t in result.messages):
            raise BagError(f"{bag}: none of the mapping's topics "
                               f"({', '.join(sorted(rows))}) is in it")
    except BaseException:
        writer.close()
        out.unlink(missing_ok=True)
        raise
    finally:
        reader.close()
    writer.close()
    return result


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="a rosbag2 folder (its metadata.yaml beside the .db3 or "
                        ".mcap files), or an MCAP bag's file")
    parser.add_argument("-o", "--out", required=True, help="the session file to write (.mcap)")
    parser.add_argument("--config", help="vehicle config TOML: [ros2] topics, frames and "
                        "mounts, as rca drivers reads them (default: $RCA_CONFIG, else built-in)")


def run(args: argparse.Namespace) -> int:
    from shared.config import ConfigError, load_config

    try:
        cfg = load_config(args.config)
    except (ConfigError, ValueError) as exc:
        print(f"rca import: {exc}", file=sys.stderr)
        return 2
    if Path(args.out).exists():
        print(f"rca import: {args.out} exists; give a new file", file=sys.stderr)
        return 2
    try:
        got = import_bag(args.bag, args.out, cfg)
    except BagError as exc:
        print(f"rca import: {exc}", file=sys.stderr)
        return 2
    for topic in sorted(set(got.messages) | set(got.refused)):
        refused = got.refused.get(topic, 0)
        print(f"  {topic:<32} {got.messages.get(topic, 0):>7} imported"
              + (f", {refused} refused (first: {got.reasons[topic]})" if refused else ""))
    print(f"rca import: {got.path}")
    return 0
