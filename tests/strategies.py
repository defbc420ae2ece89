"""Hypothesis strategies for every wire model, built from the models' own field annotations."""

from __future__ import annotations

import types
import typing
from typing import Literal

import numpy as np
from annotated_types import Ge, Gt
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from shared import geometry
from shared import messages as m
from shared.ndarray import DTYPES, NDArraySpec

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/0123456789", max_size=12)


@st.composite
def arrays(draw, spec: NDArraySpec):
    dtype = spec.dtype or draw(st.sampled_from(DTYPES))
    shape = spec.shape or tuple(None for _ in range(draw(st.integers(0, 3))))
    shape = tuple(draw(st.integers(0, 6)) if n is None else n for n in shape)
    n = int(np.prod(shape))
    if dtype == "bool":
        return np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool).reshape(shape)
    size = n * np.dtype(dtype).itemsize
    raw = draw(st.binary(min_size=size, max_size=size))
    return np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape).astype(dtype)


@st.composite
def quaternions(draw):
    rpy = [draw(st.floats(-3.1, 3.1)) for _ in range(3)]
    return m.Quaternion.from_array(geometry.rpy_to_quat(*rpy))


@st.composite
def images(draw, header=None):
    header = header or draw(for_type(m.Header))
    encoding = draw(st.sampled_from(["rgb8", "bgr8", "mono8", "jpeg"]))
    h, w = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    if encoding == "jpeg":
        pixels = np.full((h, w, 3), draw(st.integers(0, 255)), np.uint8)
        return m.Image.from_array(header, pixels, "rgb8", jpeg_quality=90)
    size = h * w * m.IMAGE_CHANNELS[encoding]
    data = draw(st.binary(min_size=size, max_size=size))
    return m.Image(header=header, height=h, width=w, encoding=encoding, data=data)


@st.composite
def goals(draw):
    header = draw(for_type(m.Header))
    which = draw(st.sampled_from(["point", "heading", "none"]))
    return m.Goal(header=header,
                  point=draw(for_type(m.Point2D)) if which == "point" else None,
                  heading=draw(finite) if which == "heading" else None)


SPECIAL = {m.Quaternion: quaternions, m.Image: images, m.Goal: goals}


def _bounds(metadata):
    lo, strict = None, False
    for item in metadata:
        if isinstance(item, Ge):
            lo = item.ge
        elif isinstance(item, Gt):
            lo, strict = item.gt, True
    return lo, strict


def for_annotation(ann, metadata=()):
    origin = typing.get_origin(ann)
    if origin is typing.Annotated:
        base, *extra = typing.get_args(ann)
        for item in extra:
            if isinstance(item, NDArraySpec):
                return arrays(item)
        return for_annotation(base, tuple(metadata) + tuple(extra))
    if origin in (typing.Union, types.UnionType):
        return st.one_of([for_annotation(a, metadata) for a in typing.get_args(ann)])
    if origin is Literal:
        return st.sampled_from(typing.get_args(ann))
    if origin is list:
        return st.lists(for_annotation(typing.get_args(ann)[0]), max_size=4)
    if origin is dict:
        _, value = typing.get_args(ann)
        return st.dictionaries(names, for_annotation(value), max_size=3)
    if ann is type(None):
        return st.none()
    lo, strict = _bounds(metadata)
    if ann is int:
        lo = 0 if lo is None else int(lo) + int(strict)
        return st.integers(lo, 2 ** 63 - 1)
    if ann is float:
        if lo is None:
            return finite
        return st.floats(min_value=float(lo), max_value=1e6, exclude_min=strict,
                         allow_nan=False, allow_infinity=False)
    if ann is str:
        return names
    if ann is bool:
        return st.booleans()
    if ann is bytes:
        return st.binary(max_size=32)
    if isinstance(ann, type) and issubclass(ann, m.Message):
        return for_type(ann)
    raise NotImplementedError(f"no strategy for {ann!r}")


def _fields(model: type[m.Message], skip=()) -> dict:
    fields = {}
    for name, field in model.model_fields.items():
        if name in skip:
            continue
        ann = field.annotation
        if field.metadata:
            ann = typing.Annotated[ann, *field.metadata]
        fields[name] = for_annotation(ann)
    return fields


def layered(model: type[m.Message]):
    """A message with a ``cost`` array and, or not, a ``confidence`` layer of its shape."""
    def add(d):
        layer = hnp.arrays(np.float32, d["cost"].shape, elements=st.floats(0, 1, width=32))
        return st.one_of(st.none(), layer).map(lambda c: model(**d, confidence=c))
    return st.fixed_dictionaries(_fields(model, skip=("confidence",))).flatmap(add)


def for_type(model: type[m.Message]):
    if model in SPECIAL:
        return SPECIAL[model]()
    if model in (m.Costmap, m.ImageCost):
        return layered(model)
    return st.builds(model, **_fields(model))
