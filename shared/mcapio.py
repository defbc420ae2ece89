"""MCAP files of the stack: writing sessions, reading them back (also crashed ones), recovery.

Each key is one channel (topic = the full key, message encoding ``msgpack``)
with the JSON Schema of its message model.  Each file's ``rca.models`` metadata names the
models that made its costmaps (model id -> backend), as the costmaps say, and
``rca.missing`` counts per key the messages its publisher numbered that the file lacks.
A payload that fails to decode is still recorded, byte for byte, on a flagged channel of
the same topic (channel metadata ``rca.invalid = true``, no schema).  ``log_time`` is the
receive time (wall clock, ns), ``publish_time`` the header stamp (sensor time).
"""

from __future__ import annotations

import builtins
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from shared import messages as m
from shared.codec import DecodeError, decode
from shared.keys import Keys, topic

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}
LIBRARY = "rca-recorder"
MAGIC = b"\x89MCAP0\r\n"      # how every MCAP file starts


@dataclass
class Recorded:
    topic: str
    log_time: int
    publish_time: int
    data: bytes
    schema: str          # schema name, "" for flagged data
    valid: bool
    channel_metadata: dict


class SessionWriter:
    """One MCAP file being written; ``add`` checks the payload against its key's model."""

    def __init__(self, path: Path, vehicle: str, compression: str = "zstd",
                 chunk_size: int = 8 << 20):
        self.path = Path(path)
        self.keys = Keys(vehicle)
        self._file = open(self.path, "xb")
        self.writer = Writer(self._file, chunk_size=chunk_size,
                             compression=COMPRESSION[compression])
        self.writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, bool], int] = {}
        self.messages = 0
        self.invalid = 0
        self.first_log_time: int | None = None
        self.counts: dict[str, int] = {}
        self.models: dict[str, str] = {}     # model id -> backend, in the order first served
        self.missing: dict[str, int] = {}    # key name -> messages its publisher sent, not here
        self._seq: dict[str, int] = {}       # key name -> the last header.seq recorded
        self.missing_total = 0               # their sum: an int the stats thread can read

    @property
    def bytes(self) -> int:
        return self._file.tell()

    def _channel(self, key: str, valid: bool, model) -> int:
        cid = self._channels.get((key, valid))
        if cid is None:
            if valid:
                name = f"rca.{model.__name__}"
                sid = self._schemas.get(name)
                if sid is None:
                    sid = self._schemas[name] = self.writer.register_schema(
                        name, "jsonschema", json.dumps(model.model_json_schema()).encode())
                cid = self.writer.register_channel(key, "msgpack", sid)
            else:
                cid = self.writer.register_channel(key, "msgpack", 0,
                                                   metadata={"rca.invalid": "true"})
            self._channels[(key, valid)] = cid
        return cid

    def add(self, key: str, payload: builtins.bytes, log_time: int) -> bool:
        """Record one payload; returns whether it decoded (it is written either way)."""
        model, stamp, valid = None, log_time, False
        try:
            name = self.keys.name_of(key)
            entry = topic(name)
            model = entry.model
            if model is not None:
                msg = decode(model, payload, key)
                stamp, valid = msg.header.stamp, True
                if entry.rate_hz is not None:
                    self._count_missing(name, msg.header.seq)
                if isinstance(msg, m.Costmap) and msg.model_id:
                    self.models.setdefault(msg.model_id, msg.backend)
        except (KeyError, DecodeError):
            pass
        self.writer.add_message(self._channel(key, valid, model), log_time=log_time,
                                data=payload, publish_time=stamp)
        self.messages += 1
        self.invalid += not valid
        self.counts[key] = self.counts.get(key, 0) + 1
        if self.first_log_time is None:
            self.first_log_time = log_time
        return valid

    def _count_missing(self, name: str, seq: int) -> None:
        """A periodic key's publisher numbers what it sends (``header.seq``): a jump forward
        is messages that never reached this file, whatever lost them (the bus, or a
        recorder's full queue); a step back is a new publisher (a restart).  Keys without a
        rate (the goal, the estop) have a publisher per tool, so their numbers mean nothing."""
        last = self._seq.get(name)
        self._seq[name] = seq
        if last is not None and seq > last + 1:
            self.missing[name] = self.missing.get(name, 0) + seq - last - 1
            self.missing_total += seq - last - 1

    def metadata(self, name: str, data: Mapping[str, object]) -> None:
        self.writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS: a crash keeps it."""
        self.writer.flush()

    def close(self) -> None:
        try:
            self.metadata("rca.models", self.models)
            self.metadata("rca.missing", self.missing)
            self.writer.finish()
        finally:
            self._file.close()


class NotMcapError(ValueError):
    """A file that is not an MCAP recording."""


def check_mcap(path: str | os.PathLike) -> None:
    """``FileNotFoundError`` where ``path`` is missing, :class:`NotMcapError` where it does
    not begin as an MCAP file does.  An empty file, or one cut short inside the magic, is a
    recording that crashed as it opened: it passes (and holds no messages)."""
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC[:len(head)]:
        raise NotMcapError(f"{path}: not an MCAP file")


def read(paths: Iterable[str | os.PathLike]) -> Iterator[Recorded]:
    """Messages of one or more files in file order; a crashed file ends at its damage, a
    file that is not MCAP at all is refused (:func:`check_mcap`)."""
    for path in paths:
        check_mcap(path)
        with open(path, "rb") as f:
            reader = NonSeekingReader(f, validate_crcs=True)
            try:
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    yield Recorded(channel.topic, message.log_time, message.publish_time,
                                   message.data, schema.name if schema else "",
                                   channel.metadata.get("rca.invalid") != "true",
                                   dict(channel.metadata))
            except Exception:  # truncated or damaged tail: what came before stands
                return


def read_metadata(path) -> tuple[dict[str, dict[str, str]], bool]:
    """The metadata records of a file, and whether the file ended cleanly (has a footer)."""
    from mcap.records import Footer, Metadata
    from mcap.stream_reader import StreamReader

    check_mcap(path)
    out: dict[str, dict[str, str]] = {}
    complete = False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Metadata):
                    out[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    complete = True
        except Exception:
            pass
    return out, complete


def recover(src, dst, vehicle: str) -> tuple[int, bool]:
    """Rewrite a (crashed) file with a summary and an index; returns (messages, was complete)."""
    metadata, complete = read_metadata(src)
    out = SessionWriter(Path(dst), vehicle)
    try:
        for msg in read([src]):
            out.add(msg.topic, msg.data, msg.log_time)
        for name, data in metadata.items():
            out.metadata(name, data)
        out.metadata("rca.recovered", {"from": str(src), "was_complete": str(complete).lower()})
    finally:
        out.close()
    return out.messages, complete


@dataclass
class ChannelInfo:
    count: int = 0
    invalid: int = 0
    first: int | None = None
    last: int | None = None
    schema: str = ""
    bytes: int = 0

    def rate(self) -> float:
        """From the header stamps of the valid messages."""
        valid = self.count - self.invalid
        if valid < 2 or self.first is None or self.last is None or self.last == self.first:
            return 0.0
        return (valid - 1) / ((self.last - self.first) * 1e-9)


@dataclass
class FileInfo:
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = True
    start: int | None = None
    end: int | None = None


def info(paths) -> FileInfo:
    out = FileInfo()
    for path in paths:
        meta, complete = read_metadata(path)
        out.metadata.update(meta)
        out.complete &= complete
    for msg in read(paths):
        c = out.channels.setdefault(msg.topic, ChannelInfo())
        c.count += 1
        c.bytes += len(msg.data)
        if msg.valid:
            c.schema = msg.schema
            c.first = msg.publish_time if c.first is None else min(c.first, msg.publish_time)
            c.last = msg.publish_time if c.last is None else max(c.last, msg.publish_time)
        else:
            c.invalid += 1
        out.start = msg.log_time if out.start is None else min(out.start, msg.log_time)
        out.end = msg.log_time if out.end is None else max(out.end, msg.log_time)
    return out
