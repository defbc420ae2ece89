"""Binary pydantic fields: numpy arrays carried on the wire as ``{dtype, shape, data}``,
and byte strings (:data:`Blob`).

``data`` is the array's C-order bytes, little-endian.  Decoding is zero-copy
(``np.frombuffer`` on the received payload, see ``shared.codec.unpack``), so a decoded
array is read-only; copy it to modify it.  A field can pin the dtype and the shape
(``None`` for a free dimension)::

    k: Annotated[np.ndarray, NDArraySpec("float64", (3, 3))]
    points: Annotated[np.ndarray, NDArraySpec("float32", (None, 3))]
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic_core import PydanticCustomError, core_schema

#: dtypes allowed on the wire, by numpy name
DTYPES = ("bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64",
          "float16", "float32", "float64")


def _wire_dtype(name: str) -> np.dtype:
    return np.dtype(name).newbyteorder("<")


class NDArraySpec:
    """``Annotated[np.ndarray, NDArraySpec(dtype, shape)]``: a numpy array field; see the
    module docstring."""

    def __init__(self, dtype: str | None, shape: tuple[int | None, ...] | None):
        if dtype is not None and dtype not in DTYPES:
            raise ValueError(f"unsupported dtype {dtype!r}")
        self.dtype = dtype
        self.shape = shape

    def _check(self, arr: np.ndarray) -> np.ndarray:
        if self.dtype is not None and arr.dtype.name != self.dtype:
            raise PydanticCustomError("ndarray_dtype", "array dtype must be {expected}, got {got}",
                                      {"expected": self.dtype, "got": arr.dtype.name})
        if arr.dtype.name not in DTYPES:
            raise PydanticCustomError("ndarray_dtype", "unsupported array dtype {got}",
                                      {"got": arr.dtype.name})
        if self.shape is not None:
            ok = arr.ndim == len(self.shape) and all(
                want is None or want == got for want, got in zip(self.shape, arr.shape))
            if not ok:
                raise PydanticCustomError(
                    "ndarray_shape", "array shape must be {expected}, got {got}",
                    {"expected": _shape_text(self.shape), "got": _shape_text(arr.shape)})
        return arr

    def validate(self, value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):
            return self._check(value)
        if not isinstance(value, dict):
            raise PydanticCustomError("ndarray_type", "expected an array map {{dtype, shape, data}}")
        missing = [k for k in ("dtype", "shape", "data") if k not in value]
        if missing:
            raise PydanticCustomError("ndarray_type", "array map is missing {missing}",
                                      {"missing": ", ".join(missing)})
        dtype, shape, data = value["dtype"], value["shape"], value["data"]
        if not isinstance(dtype, str) or dtype not in DTYPES:
            raise PydanticCustomError("ndarray_dtype", "unsupported array dtype {got!r}",
                                      {"got": dtype})
        if (not isinstance(shape, (list, tuple))
                or not all(type(n) is int and n >= 0 for n in shape)):
            raise PydanticCustomError("ndarray_shape", "array shape must be a list of counts")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise PydanticCustomError("ndarray_data", "array data must be bytes")
        wire = _wire_dtype(dtype)
        expected = int(np.prod(shape, dtype=np.int64)) * wire.itemsize
        if len(data) != expected:
            raise PydanticCustomError(
                "ndarray_data", "array data has {got} bytes, shape {shape} of {dtype} needs {expected}",
                {"got": len(data), "shape": _shape_text(shape), "dtype": dtype, "expected": expected})
        arr = np.frombuffer(data, dtype=wire).reshape(shape)
        if not wire.isnative:
            arr = arr.astype(wire.newbyteorder("="))
        return self._check(arr)

    @staticmethod
    def serialize(arr: np.ndarray) -> dict[str, Any]:
        wire = _wire_dtype(arr.dtype.name)
        return {"dtype": arr.dtype.name, "shape": list(arr.shape),
                "data": np.ascontiguousarray(arr, dtype=wire).tobytes()}

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler):
        return core_schema.no_info_plain_validator_function(
            self.validate,
            serialization=core_schema.plain_serializer_function_ser_schema(self.serialize),
        )

    def __get_pydantic_json_schema__(self, schema: Any, handler: GetJsonSchemaHandler):
        dtype = {"type": "string", "enum": [self.dtype] if self.dtype else list(DTYPES)}
        shape: dict[str, Any] = {"type": "array", "items": {"type": "integer", "minimum": 0}}
        if self.shape is not None:
            shape["minItems"] = shape["maxItems"] = len(self.shape)
        return {
            "type": "object",
            "description": "numpy array: C-order little-endian bytes"
                           + (f", shape {_shape_text(self.shape)}" if self.shape else ""),
            "properties": {"dtype": dtype, "shape": shape,
                           "data": {"type": "string", "format": "binary"}},
            "required": ["dtype", "shape", "data"],
        }


def _shape_text(shape) -> str:
    return "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"


class _BlobSpec:
    @staticmethod
    def validate(value: Any) -> bytes | memoryview:
        if isinstance(value, bytes):
            return value
        if isinstance(value, memoryview) and value.readonly and value.c_contiguous \
                and value.itemsize == 1:
            return value
        raise PydanticCustomError("blob_type", "expected bytes, got {got}",
                                  {"got": type(value).__name__})

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler):
        return core_schema.no_info_plain_validator_function(self.validate)

    def __get_pydantic_json_schema__(self, schema: Any, handler: GetJsonSchemaHandler):
        return {"type": "string", "format": "binary"}


#: A byte string field: ``bytes``, or after decoding a large payload a read-only
#: ``memoryview`` of it (no copy; it keeps the payload alive while held).  Use it as a
#: buffer (``np.frombuffer``, ``cv2.imdecode``, ``len``, slicing); ``bytes(x)`` copies.
Blob = Annotated[bytes | memoryview, _BlobSpec()]
