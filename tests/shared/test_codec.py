"""The wire contract: every model round-trips, every bad payload raises DecodeError."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import messages as m
from shared.codec import SPLICE_BYTES, DecodeError, decode, encode, encode_parts, unpack, validate
from shared.keys import TOPICS
from tests.strategies import for_type

MODELS = sorted({model for t in TOPICS for model in (t.model, t.request) if model is not None}
                | {m.ErrorReply}, key=lambda c: c.__name__)
KEY = "rca/wheelchair/test"


def same(a, b) -> bool:
    """Deep equality of model dumps; arrays by dtype, shape and bytes (NaN-safe)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(same, a, b))
    if isinstance(a, memoryview) or isinstance(b, memoryview):   # a received Blob
        return bytes(a) == bytes(b)
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("model", MODELS, ids=lambda c: c.__name__)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_round_trip(model, data):
    msg = data.draw(for_type(model))
    payload = encode(msg)
    assert isinstance(unpack(payload), dict)
    back = decode(model, payload, KEY)
    assert same(back.model_dump(), msg.model_dump())
    assert encode(back) == payload


def test_every_model_has_header_and_schema():
    for model in MODELS:
        schema = model.model_json_schema()
        assert schema["type"] == "object"
        if model is not m.ErrorReply:
            assert "header" in schema["required"], model


def test_large_bytes_are_spliced_into_standard_msgpack():
    pixels = np.random.default_rng(1).integers(0, 255, (512, 640, 3), np.uint8)
    img = m.Image.from_array(m.Header(stamp=5), pixels)
    payload = encode(img)
    plain = msgpack.unpackb(payload)  # any msgpack reader gets the same map
    assert plain["data"] == pixels.tobytes() and plain["width"] == 640
    assert np.array_equal(decode(m.Image, payload).to_rgb(), pixels)


def as_plain(obj):
    """A decoded tree with its views copied out, as msgpack itself decodes it."""
    if isinstance(obj, dict):
        return {k: as_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [as_plain(v) for v in obj]
    return bytes(obj) if isinstance(obj, memoryview) else obj


def views_of(obj) -> list[memoryview]:
    if isinstance(obj, dict):
        return [v for x in obj.values() for v in views_of(x)]
    if isinstance(obj, list):
        return [v for x in obj for v in views_of(x)]
    return [obj] if isinstance(obj, memoryview) else []


def test_large_bytes_decode_as_views_of_the_payload():
    """The pixels of a received image are the payload's own bytes, read-only: no copy."""
    pixels = np.random.default_rng(2).integers(0, 255, (480, 640, 3), np.uint8)
    payload = encode(m.Image.from_array(m.Header(stamp=5), pixels))
    img = decode(m.Image, payload, KEY)
    assert isinstance(img.data, memoryview) and img.data.readonly
    assert img.data.obj is payload and img.data == pixels.tobytes()
    assert np.array_equal(img.to_rgb(), pixels)
    with pytest.raises(TypeError):
        img.data[0] = 1
    # arrays too: a large cost grid is a read-only numpy view of the payload
    cost = np.random.default_rng(3).random((200, 200), dtype=np.float32)
    grid = decode(m.Costmap, encode(m.Costmap(header=m.Header(stamp=1), resolution=0.1,
                                              origin_x=0, origin_y=0, cost=cost, backend="rca")))
    assert np.array_equal(grid.cost, cost) and not grid.cost.flags.writeable
    assert grid.cost.base is not None and not grid.cost.flags.owndata
    # parts joined are the payload, the large data a part of its own (not copied)
    parts = encode_parts(m.Image.from_array(m.Header(stamp=5), pixels))
    assert b"".join(parts) == payload and any(len(p) == pixels.size for p in parts)


LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(-(2 ** 63), 2 ** 64 - 1),
    st.floats(allow_nan=False, width=32),
    st.text(max_size=40), st.binary(max_size=300),
    st.sampled_from([b"x" * SPLICE_BYTES, b"y" * 70_000, "z" * 70_000, b"w" * (SPLICE_BYTES - 1),
                     "q" * 300, list(range(20)), {str(i): i for i in range(17)},
                     msgpack.ExtType(5, b"e" * 300), msgpack.ExtType(1, b"1234"),
                     msgpack.ExtType(2, b"e" * 20), msgpack.ExtType(3, b"E" * 70_000)]))
TREES = st.recursive(LEAVES, lambda kids: st.lists(kids, max_size=5)
                     | st.dictionaries(st.text(max_size=8), kids, max_size=5), max_leaves=25)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=TREES, single_float=st.booleans())
def test_large_byte_strings_anywhere_decode_as_msgpack_does(tree, single_float):
    """Wherever they sit among every other msgpack type, byte strings from SPLICE_BYTES up
    are views of the payload and everything decodes exactly as msgpack decodes it."""
    payload = msgpack.packb({"doc": tree, "pad": b"p" * SPLICE_BYTES}, use_bin_type=True,
                            use_single_float=single_float)
    got = unpack(payload, KEY)
    assert as_plain(got) == msgpack.unpackb(payload, raw=False)
    views = views_of(got)
    assert views and all(v.obj is payload and v.readonly and len(v) >= SPLICE_BYTES
                         for v in views)
    for bad in (payload[:-1], payload + b"\x00", payload[:SPLICE_BYTES]):
        with pytest.raises(DecodeError):
            unpack(bad, KEY)


def test_many_items_decode_plainly():
    """Past the walk's item budget the payload is decoded by msgpack as it is (copies)."""
    payload = msgpack.packb({"a": list(range(5000)), "data": b"d" * SPLICE_BYTES})
    got = unpack(payload, KEY)
    assert got["a"] == list(range(5000)) and got["data"] == b"d" * SPLICE_BYTES


def test_arrays_travel_as_dtype_shape_data():
    pc = m.PointCloud(header=m.Header(stamp=1), points=np.arange(6, dtype=np.float32).reshape(2, 3))
    obj = msgpack.unpackb(encode(pc))
    assert obj["points"] == {"dtype": "float32", "shape": [2, 3],
                             "data": np.arange(6, dtype="<f4").tobytes()}
    assert obj["header"] == {"stamp": 1, "seq": 0, "frame_id": ""}


def imu_map() -> dict:
    return unpack(encode(m.Imu(header=m.Header(stamp=10, frame_id="base_link"),
                               angular_velocity=m.Vector3(x=1.0),
                               linear_acceleration=m.Vector3(z=9.81))))


def mutate(obj: dict, path: str, value) -> dict:
    node = obj
    *parents, last = path.split(".")
    for p in parents:
        node = node[p]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return obj


@pytest.mark.parametrize("path,value,field", [
    ("angular_velocity.x", "1.0", "angular_velocity.x"),          # wrong type
    ("angular_velocity.x", math.nan, "angular_velocity.x"),       # NaN
    ("linear_acceleration.z", math.inf, "linear_acceleration.z"),
    ("header.stamp", 1.5, "header.stamp"),                        # float for int
    ("header.stamp", -1, "header.stamp"),                         # negative time
    ("header", KeyError, "header"),                               # missing field
    ("angular_velocity", KeyError, "angular_velocity"),
    ("angular_velocity", [1, 2, 3], "angular_velocity"),
])
def test_bad_field_names_key_and_field(path, value, field):
    with pytest.raises(DecodeError) as err:
        decode(m.Imu, msgpack.packb(mutate(imu_map(), path, value)), KEY)
    assert err.value.key == KEY and err.value.field == field
    assert str(err.value).startswith(f"{KEY}: {field}: ")


def points_map(n=4) -> dict:
    return unpack(encode(m.PointCloud(header=m.Header(stamp=1),
                                      points=np.zeros((n, 3), np.float32))))


@pytest.mark.parametrize("change,reason", [
    (lambda a: a.update(data=a["data"][:-1]), "bytes"),           # bytes don't match the shape
    (lambda a: a.update(shape=[4, 4]), "bytes"),
    (lambda a: a.update(dtype="float64", data=a["data"] * 2), "dtype must be float32"),
    (lambda a: a.update(dtype="complex128"), "unsupported"),
    (lambda a: a.update(shape=[-1, 3]), "shape"),
    (lambda a: a.update(shape=[12], data=a["data"]), "shape must be (N, 3)"),
    (lambda a: a.pop("data"), "missing data"),
    (lambda a: a.update(data="not bytes"), "bytes"),
])
def test_bad_arrays(change, reason):
    obj = points_map()
    change(obj["points"])
    with pytest.raises(DecodeError) as err:
        validate(m.PointCloud, obj, KEY)
    assert err.value.field == "points" and reason in err.value.reason


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"garbage bytes", b"\x93\x01\x02\x03",
                                     msgpack.packb(7), msgpack.packb({1: 2}),
                                     msgpack.packb({"header": {"stamp": 1}})[:-2]])
def test_garbage_payloads(payload):
    with pytest.raises(DecodeError) as err:
        decode(m.Imu, payload, KEY)
    assert err.value.key == KEY


def test_bad_images():
    good = unpack(encode(m.Image(header=m.Header(stamp=1), height=2, width=2, encoding="mono8",
                                 data=bytes(4))))
    for change in ({"data": bytes(3)}, {"encoding": "rgb8"}, {"encoding": "yuv422"},
                   {"encoding": "jpeg"}, {"height": 0}):
        with pytest.raises(DecodeError):
            validate(m.Image, {**good, **change}, KEY)


def test_non_unit_quaternion_refused():
    obj = unpack(encode(m.Odometry(header=m.Header(stamp=1), pose=m.Pose())))
    obj["pose"]["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}
    with pytest.raises(DecodeError) as err:
        validate(m.Odometry, obj, KEY)
    assert err.value.field == "pose.orientation"


def test_unknown_fields_are_ignored_for_forward_compatibility():
    obj = imu_map()
    obj["temperature"] = 21.5
    assert decode(m.Imu, msgpack.packb(obj), KEY).angular_velocity.x == 1.0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash(payload):
    for model in (m.Imu, m.Image, m.Costmap, m.Goal):
        try:
            decode(model, payload, KEY)
        except DecodeError:
            pass


@pytest.mark.parametrize("shape", [(3, 4), (200, 100)], ids=["small", "large array"])
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_corrupted_valid_payloads_never_crash(shape, data):
    """DecodeError or a valid model, never more; a large array's payload is corrupted in
    the map around the array (what the walk over its items reads)."""
    payload = bytearray(encode(m.Costmap(header=m.Header(stamp=3), resolution=0.1, origin_x=0,
                                         origin_y=-4, cost=np.zeros(shape, np.float32),
                                         backend="rca")))
    end = payload.index(b"\xc6") + 5 if len(payload) >= SPLICE_BYTES else len(payload) - 1
    for _ in range(data.draw(st.integers(1, 5))):
        payload[data.draw(st.integers(0, end))] = data.draw(st.integers(0, 255))
    try:
        decode(m.Costmap, bytes(payload), KEY)
    except DecodeError:
        pass
