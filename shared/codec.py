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
    if isinstance(value, bytes):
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
    """The msgpack payload of a model.

    Large byte strings (images, arrays) are copied once: they are packed as
    small placeholders and spliced into the output, where ``packb`` would copy
    them into its buffer and again into the result.
    """
    tree = msg.model_dump()
    if not _carries_bytes(type(msg)):
        return msgpack.packb(tree, use_bin_type=True)
    large: list[bytes] = []
    packed = msgpack.packb(_hold_large(tree, large), use_bin_type=True)
    if not large:
        return packed
    parts, pos = [], 0
    for i, data in enumerate(large):
        marker = _placeholder(i)
        at = packed.index(marker, pos)
        parts += [packed[pos:at], b"\xc6", len(data).to_bytes(4, "big"), data]  # bin 32
        pos = at + len(marker)
    parts.append(packed[pos:])
    return b"".join(parts)


_NONCE = os.urandom(12)


@functools.cache
def _carries_bytes(model: type[Message]) -> bool:
    """Whether a model has a bytes or array field anywhere (binary in its JSON Schema)."""
    return '"binary"' in json.dumps(model.model_json_schema())


def _placeholder(i: int) -> bytes:
    # msgpack bin 8 of 16 bytes: a per-process nonce and the index, never real data in practice
    return b"\xc4\x10" + _NONCE + i.to_bytes(4, "big")


def _hold_large(node, large: list[bytes]):
    if isinstance(node, dict):
        return {k: _hold_large(v, large) for k, v in node.items()}
    if isinstance(node, list):
        return [_hold_large(v, large) for v in node]
    if isinstance(node, bytes) and len(node) >= SPLICE_BYTES:
        large.append(node)
        return _placeholder(len(large) - 1)[2:]
    return node


def unpack(payload: bytes, key: str = "?") -> dict:
    """msgpack bytes to a map, or DecodeError."""
    try:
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
