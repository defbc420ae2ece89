"""msgpack encoding of the wire models, with validation on decode.

Every way a payload can be bad (not msgpack, not a map, a missing field, a wrong
type, an array whose bytes don't match its shape, NaN in a scalar) raises
:class:`DecodeError`, whose message names the key and the field.  Decoding is
strict: a string is not a number and a float is not an integer on the wire.
"""

from __future__ import annotations

import functools
import json
import os
from typing import TypeVar

import msgpack
from pydantic import ValidationError

from shared.messages import Message

M = TypeVar("M", bound=Message)


def jsonable(value, max_array: int = 0):
    """A message dump as plain JSON values for people and JSON channels: arrays with up to
    ``max_array`` elements as lists (NaN as null), longer ones and bytes summarised."""
    import numpy as np

    if isinstance(value, dict):
        return {k: jsonable(v, max_array) for k, v in value.items()}
    if isinstance(value, list):
        return [jsonable(v, max_array) for v in value]
    if isinstance(value, np.ndarray):
        if value.size and value.size <= max_array:
            if value.dtype.kind == "f":
                return np.where(np.isfinite(value), value, None).tolist()  # type: ignore[call-overload]
            return value.tolist()
        return f"<{value.dtype} array {list(value.shape)}>"
    if isinstance(value, (bytes, memoryview)):
        return f"<{len(value)} bytes>"
    return value


class DecodeError(ValueError):
    """A payload that does not match its key's message model."""

    def __init__(self, key: str, field: str, reason: str):
        self.key, self.field, self.reason = key, field, reason
        super().__init__(f"{key}: {field}: {reason}")


#: bytes values at least this long are spliced into the output instead of packed
SPLICE_BYTES = 64 * 1024


def encode(msg: Message) -> bytes:
    """The msgpack payload of a model (large byte strings copied once, see encode_parts)."""
    return b"".join(encode_parts(msg))   # one part: that bytes object itself, no copy


def encode_parts(msg: Message) -> list[bytes | memoryview]:
    """The payload of a model as pieces to write one after the other.

    Large byte strings (images, arrays) are pieces of their own, not copies: they
    are packed as small placeholders and spliced in between, where ``packb`` would
    copy them into its buffer and again into the result.  The bus writes the pieces
    straight into a shared-memory buffer; ``encode`` joins them.
    """
    tree = msg.model_dump()
    if not _carries_bytes(type(msg)):
        return [msgpack.packb(tree, use_bin_type=True)]
    large: list[bytes | memoryview] = []
    packed = msgpack.packb(_hold_large(tree, large), use_bin_type=True)
    parts: list[bytes | memoryview] = []
    pos = 0
    for i, data in enumerate(large):
        marker = _placeholder(i)
        at = packed.index(marker, pos)
        parts += [packed[pos:at] + b"\xc6" + len(data).to_bytes(4, "big"), data]  # bin 32
        pos = at + len(marker)
    parts.append(packed[pos:])
    return parts


_NONCE = os.urandom(12)


@functools.cache
def _carries_bytes(model: type[Message]) -> bool:
    """Whether a model has a bytes or array field anywhere (binary in its JSON Schema)."""
    return '"binary"' in json.dumps(model.model_json_schema())


def _placeholder(i: int) -> bytes:
    # msgpack bin 8 of 16 bytes: a per-process nonce and the index, never real data in practice
    return b"\xc4\x10" + _NONCE + i.to_bytes(4, "big")


def _hold_large(node, large: list[bytes | memoryview]):
    if isinstance(node, dict):
        return {k: _hold_large(v, large) for k, v in node.items()}
    if isinstance(node, list):
        return [_hold_large(v, large) for v in node]
    if isinstance(node, (bytes, memoryview)) and len(node) >= SPLICE_BYTES:
        large.append(node)
        return _placeholder(len(large) - 1)[2:]
    return node


def _restore_large(node, views: list[memoryview]):
    if isinstance(node, dict):
        return {k: _restore_large(v, views) for k, v in node.items()}
    if isinstance(node, list):
        return [_restore_large(v, views) for v in node]
    if type(node) is bytes and len(node) == 16 and node[:12] == _NONCE:
        return views[int.from_bytes(node[12:], "big")]
    return node


#: the most items a payload is walked over for its large byte strings (beyond: plain unpack)
_WALK_ITEMS = 1024
#: msgpack's first bytes beyond the fixed ranges -> (header bytes, of which the length
#: field, what the length counts: bytes that follow, items that follow, or key/value pairs)
_FORMAT: dict[int, tuple[int, int, str]] = {
    0xc0: (1, 0, "bytes"), 0xc2: (1, 0, "bytes"), 0xc3: (1, 0, "bytes"),
    0xc4: (2, 1, "bin"), 0xc5: (3, 2, "bin"), 0xc6: (5, 4, "bin"),
    0xc7: (3, 1, "bytes"), 0xc8: (4, 2, "bytes"), 0xc9: (6, 4, "bytes"),   # ext: + type byte
    0xca: (5, 0, "bytes"), 0xcb: (9, 0, "bytes"), 0xcc: (2, 0, "bytes"), 0xcd: (3, 0, "bytes"),
    0xce: (5, 0, "bytes"), 0xcf: (9, 0, "bytes"), 0xd0: (2, 0, "bytes"), 0xd1: (3, 0, "bytes"),
    0xd2: (5, 0, "bytes"), 0xd3: (9, 0, "bytes"), 0xd4: (3, 0, "bytes"), 0xd5: (4, 0, "bytes"),
    0xd6: (6, 0, "bytes"), 0xd7: (10, 0, "bytes"), 0xd8: (18, 0, "bytes"),
    0xd9: (2, 1, "bytes"), 0xda: (3, 2, "bytes"), 0xdb: (5, 4, "bytes"),
    0xdc: (3, 2, "items"), 0xdd: (5, 4, "items"), 0xde: (3, 2, "pairs"), 0xdf: (5, 4, "pairs"),
}


def _large_spans(payload: bytes) -> list[tuple[int, int, int]] | None:
    """(item start, data start, data end) of each byte string of at least SPLICE_BYTES in
    one msgpack document, found by stepping over its items without building them.
    ``None`` when the document is not one well-formed item of at most _WALK_ITEMS
    (msgpack itself then decodes it, or says what is wrong)."""
    spans: list[tuple[int, int, int]] = []
    pos, todo, end = 0, 1, len(payload)
    for _ in range(_WALK_ITEMS):
        if not todo:
            return spans if pos == end else None
        if pos >= end:
            return None
        todo -= 1
        b = payload[pos]
        if b <= 0x7f or b >= 0xe0:              # fixint
            pos += 1
        elif b <= 0x8f:                         # fixmap
            todo, pos = todo + 2 * (b & 0x0f), pos + 1
        elif b <= 0x9f:                         # fixarray
            todo, pos = todo + (b & 0x0f), pos + 1
        elif b <= 0xbf:                         # fixstr
            pos += 1 + (b & 0x1f)
        elif b in _FORMAT:
            head, width, counts = _FORMAT[b]
            n = int.from_bytes(payload[pos + 1:pos + 1 + width], "big")
            if counts == "items":
                todo, pos = todo + n, pos + head
            elif counts == "pairs":
                todo, pos = todo + 2 * n, pos + head
            else:
                if counts == "bin" and n >= SPLICE_BYTES:
                    spans.append((pos, pos + head, pos + head + n))
                pos += head + n
        else:
            return None                         # 0xc1: never used
    return None


def unpack(payload: bytes, key: str = "?") -> dict:
    """msgpack bytes to a map, or DecodeError.

    Byte strings of at least SPLICE_BYTES (image pixels, array data) come out as
    read-only ``memoryview`` slices of ``payload``, not copies: a view keeps the
    payload alive as long as it is held, and ``bytes(view)`` copies it out.
    """
    spans = _large_spans(payload) if len(payload) >= SPLICE_BYTES else None
    try:
        if spans:
            view = memoryview(payload).toreadonly()
            head: list[bytes | memoryview] = []
            pos = 0
            for i, (start, _data, stop) in enumerate(spans):
                head += [view[pos:start], _placeholder(i)]
                pos = stop
            head.append(view[pos:])
            obj = _restore_large(msgpack.unpackb(b"".join(head), raw=False, strict_map_key=True),
                                 [view[data:stop] for _, data, stop in spans])
        else:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for bad bytes
        detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise DecodeError(key, "<payload>", f"not msgpack ({detail})") from None
    if not isinstance(obj, dict):
        raise DecodeError(key, "<payload>", f"expected a map, got {type(obj).__name__}")
    return obj


def decode(model: type[M], payload: bytes, key: str = "?") -> M:
    return validate(model, unpack(payload, key), key)


def validate(model: type[M], obj: dict, key: str = "?") -> M:
    try:
        return model.model_validate(obj, strict=True)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        field = ".".join(str(p) for p in err["loc"]) or "<payload>"
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise DecodeError(key, field, err["msg"] + more) from None
