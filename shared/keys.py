"""The key table: every Zenoh key of the stack, its message model, rate and who may write it.

Keys are ``rca/<vehicle>/<name>``.  ``docs/architecture.md`` shows this table
(``rca keys --markdown``, its producers from the writers and its consumers from the
services' manifests and cores); a test keeps the two equal.  ``{service}`` in a name is filled per service.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from shared import messages as m
from shared.manifest import services

VEHICLE_ID = re.compile(r"^[A-Za-z0-9_\-]+$")

#: who is on the bus besides the services: the vehicle's own sensor drivers (or ``rca
#: drivers``, their ROS 2 bridge), the user (goals, estop), the operator (backend, recorder,
#: status)
PEOPLE_AND_DRIVERS = ("drivers", "user", "operator")
#: who may be on the bus: one certificate per identity (``rca certs init``), each service's
#: from its manifest
IDENTITIES = tuple(dict.fromkeys(
    [s.certificate for s in services() if s.certificate] + list(PEOPLE_AND_DRIVERS)))
OWN = "{service}"


@dataclass(frozen=True)
class Topic:
    name: str
    model: type[m.Stamped] | None  # the payload (the reply, for a queryable)
    kind: Literal["pub", "query", "liveliness"]
    rate_hz: float | None
    #: who reads it besides the services (whose reads the manifest gives): tools, drivers
    tools: tuple[str, ...] = ()
    request: type[m.Stamped] | None = None  # queryables only
    doc: str = ""
    #: the identities besides the services that may put the key or answer the queryable
    #: (the user's goal): a service's rights come from what its core declares (see
    #: :func:`writers`); ``OWN``: each identity its own ``{service}`` key
    tool_writers: tuple[str, ...] = ()
    #: queryables: the identities besides the services that may ask (see :func:`askers`)
    tool_askers: tuple[str, ...] = ()
    #: large arrays: bounded by ``limits.max_bulk_bytes`` (else ``max_message_bytes``)
    bulk: bool = False
    #: the transport priority its publishers use: "real_time" (the estop and the commands
    #: ahead of everything on every link), "data_high" (the sensors), "data"
    priority: Literal["real_time", "data_high", "data"] = "data"
    #: stamped in the sensors' time (checked against the service's sensor clock); the
    #: user's goal and estop carry the user's own clock, stats come once a wall second
    sensor_time: bool = True


TOPICS: tuple[Topic, ...] = (
    Topic("sensors/imu", m.Imu, "pub", 200,
          doc="raw gyro and accelerometer",
          priority="data_high"),
    Topic("sensors/camera/image", m.Image, "pub", 5,
          doc="1280x1024, raw or JPEG",
          bulk=True, priority="data_high"),
    Topic("sensors/camera/info", m.CameraInfo, "pub", 1, doc="K, distortion, camera-in-base extrinsics",
          priority="data_high"),
    Topic("sensors/points", m.PointCloud, "pub", 10, doc="3-D points for geometry",
          bulk=True, priority="data_high"),
    Topic("odom", m.Odometry, "pub", 50,
          doc="pose of base_link in odom",
          priority="data_high"),
    Topic("clock", m.Clock, "pub", 10, doc="simulation time"),
    Topic("sim/ground_truth", m.GroundTruth, "pub", 50,
          doc="debug: true pose and terrain under the vehicle"),
    Topic("state", m.VehicleState, "pub", 200,
          doc="s_t = [p, q, q_dot, p_ddot]",
          priority="data_high"),
    Topic("state/spectrum", m.Spectrum, "pub", 200 / 128,
          doc="amplitude spectra, 256-sample windows, stride 128"),
    Topic("comfort", m.Comfort, "pub", 2,
          doc="PMI per axis, window and session"),
    Topic("terrain/costmap", m.Costmap, "pub", 5,
          doc="bird's-eye cost grid in base_link",
          bulk=True),
    Topic("terrain/image_cost", m.ImageCost, "pub", 5,
          doc="per-patch costs in image space",
          bulk=True),
    Topic("terrain/backend", m.BackendReply, "query", None, tools=('rca backend',),
          request=m.BackendRequest, doc="get / set the backend, live", tool_askers=("operator",)),
    Topic("terrain/infer", m.Costmap, "query", None, tools=('tools',),
          request=m.InferRequest, doc="image in, costmap out",
          bulk=True, tool_askers=("operator",)),
    Topic("goal", m.Goal, "pub", None,
          doc="goal point or heading",
          sensor_time=False, tool_writers=("user",)),
    Topic("estop", m.EStop, "pub", None,
          doc="emergency stop",
          sensor_time=False, priority="real_time", tool_writers=("user",)),
    Topic("cmd_vel", m.TwistStamped, "pub", 20,
          doc="velocity command",
          priority="real_time"),
    Topic("planner/path", m.Path, "pub", 20, doc="chosen path"),
    Topic("planner/status", m.PlannerStatus, "pub", 20,
          doc="driving, stopped (with the reason), goal reached"),
    Topic("base/estop", m.EStop, "query", None, tools=('rca estop',),
          request=m.EStopQuery, doc="the base's latched estop: engaged until the user releases it",
          tool_askers=("user", "operator")),
    Topic("recorder/control", m.RecorderReply, "query", None, tools=('rca record',),
          request=m.RecorderRequest, doc="start, stop, status", tool_askers=("operator",)),
    Topic("adapt/model", m.AdaptedModel, "pub", None,
          doc="a model learnt on the vehicle, handed to the terrain service"),
    Topic("adapt/control", m.AdaptReply, "query", None, tools=('rca adapt',),
          request=m.AdaptRequest, doc="status, reset, save", tool_askers=("operator",)),
    Topic("health/{service}", None, "liveliness", None, tools=('rca status', 'rca up'),
          doc="liveliness token",
          tool_writers=(OWN,)),
    Topic("stats/{service}", m.Stats, "pub", 1, tools=('rca status', 'rca up'),
          doc="counters, drops, decode errors, latency",
          sensor_time=False, tool_writers=(OWN,)),
)

def writers(t: Topic) -> tuple[str, ...]:
    """The identities that may put the key (or answer the queryable): each service whose
    core declares it among its outputs (answers), and the table's ``tool_writers``.  The
    router's access rules are generated from this (``shared/security.py``)."""
    from shared.manifest import answers, outputs
    return _identities(t, answers if t.kind == "query" else outputs, t.tool_writers)


def askers(t: Topic) -> tuple[str, ...]:
    """The identities that may ask a queryable: each service that asks it (its core's asked
    inputs, its node's declared asks), and the table's ``tool_askers``."""
    from shared.manifest import asks
    return _identities(t, asks, t.tool_askers)


def _identities(t: Topic, declared, tools: tuple[str, ...]) -> tuple[str, ...]:
    from shared.manifest import services
    return tuple(dict.fromkeys([s.certificate for s in services()
                                if s.certificate and t.name in declared(s)] + list(tools)))


BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}


def topic(name: str) -> Topic:
    """The table entry for a key name (``stats/terrain`` finds ``stats/{service}``)."""
    if name in BY_NAME:
        return BY_NAME[name]
    head, _, tail = name.rpartition("/")
    templ = BY_NAME.get(f"{head}/{{service}}")
    if templ is not None and tail:
        return templ
    raise KeyError(f"no key {name!r} in the key table")


def model_of(name: str) -> type[m.Stamped]:
    """The message model of a published key or a queryable's reply (``KeyError`` for a
    liveliness key, which carries none)."""
    model = topic(name).model
    if model is None:
        raise KeyError(f"{name} carries no message")
    return model


def request_of(name: str) -> type[m.Stamped]:
    """The request model of a queryable key."""
    request = topic(name).request
    if request is None:
        raise KeyError(f"{name} is not a queryable")
    return request


class Keys:
    """Full key expressions for one vehicle: ``Keys("wheelchair")["sensors/imu"]``."""

    def __init__(self, vehicle: str):
        if not VEHICLE_ID.match(vehicle):
            raise ValueError(f"vehicle id {vehicle!r} may use only letters, digits, '_' and '-'")
        self.vehicle = vehicle
        self.prefix = f"rca/{vehicle}"

    def __getitem__(self, name: str) -> str:
        topic(name)  # refuse names that are not in the table
        return f"{self.prefix}/{name}"

    @property
    def all(self) -> str:
        """Wildcard over every key of this vehicle (what the recorder subscribes to)."""
        return f"{self.prefix}/**"

    def health(self, service: str) -> str:
        return self[f"health/{service}"]

    def stats(self, service: str) -> str:
        return self[f"stats/{service}"]

    def name_of(self, key: str) -> str:
        """The table name of a full key of this vehicle."""
        if not key.startswith(self.prefix + "/"):
            raise KeyError(f"{key!r} is not a key of vehicle {self.vehicle!r}")
        return key[len(self.prefix) + 1:]


def matches(pattern: str, name: str) -> bool:
    """Zenoh key-expression matching of a name: ``*`` is one chunk, ``**`` any number."""
    pat, parts = pattern.split("/"), name.split("/")

    def go(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(parts)
        if pat[i] == "**":
            return any(go(i + 1, k) for k in range(j, len(parts) + 1))
        return j < len(parts) and (pat[i] == "*" or pat[i] == parts[j]) and go(i + 1, j + 1)

    return go(0, 0)
