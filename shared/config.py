"""The vehicle config: one TOML file, validated by pydantic, with ``RCA_*`` environment overrides.

Precedence, lowest first: the defaults here, the file (``--config`` or
``RCA_CONFIG``), the environment, then command-line flags.  An environment
variable names a field by its path, upper-cased and joined by ``_``:
``RCA_VEHICLE_ID``, ``RCA_ZENOH_CONNECT`` (comma-separated list),
``RCA_CAMERA_MOUNT_PITCH``, ``RCA_TERRAIN_THREADS``.

Each service owns a section (``[terrain]``, ``[planner]``, ...) with its own
model; :data:`SECTIONS` names each model by import path (imported only when a
config is loaded), and :func:`load_config` validates every section, the file's
and the environment's, so a typo anywhere is refused by every command with the
field's path.  A service reads its section with :meth:`VehicleConfig.section`.
"""

from __future__ import annotations

import json
import os
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from shared.keys import VEHICLE_ID
from shared.manifest import services

S = TypeVar("S", bound=BaseModel)

#: the tables a config file may hold besides the shared ones: name -> "module:Model",
#: each service's from its manifest
SECTIONS = dict(s.section for s in services() if s.section)
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class ConfigError(ValueError):
    pass


class Section(BaseModel):
    """Base for config sections: unknown keys are refused, so typos don't pass silently."""

    model_config = ConfigDict(extra="forbid")


class ZenohSettings(Section):
    """How a process joins the bus (``RCA_ZENOH_CERTS=DIR`` for the secure bus).

    ``client`` (the default) talks only to the router: every process of the
    stack connects to one ``rca router`` or zenohd, and keeps reconnecting if
    the router restarts.  ``peer`` is for direct links (one side listens).
    """

    mode: Literal["peer", "client"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    #: large payloads (64 kB and up: camera frames) to a process on the same host go through
    #: shared memory instead of the socket (elsewhere the network, transparently)
    shared_memory: bool = True
    #: the most bytes of the pool a process writes its large messages into: it is made at
    #: its first one, for 8 of that size (a 3.9 MB frame: 32 MB); a message that finds it
    #: full (subscribers still hold them) goes through the socket
    shared_memory_pool: int = Field(default=64 << 20, ge=1 << 20)
    #: the certificate directory of ``rca certs init``: set, every link is TLS with this
    #: process's certificate (mTLS), and a router applies the access rules
    certs: str | None = None
    #: the certificate to connect with (default: the command's own, e.g. ``planner``)
    identity: str | None = None


class CameraMount(Section):
    """Pose of the camera body (x forward) in base_link; pitch > 0 looks down (REP-103)."""

    x: float = 0.3
    y: float = 0.0
    z: float = Field(default=1.0, gt=0)
    roll: float = 0.0
    pitch: float = 0.14
    yaw: float = 0.0


class CameraSettings(Section):
    width: int = Field(default=1280, gt=0)
    height: int = Field(default=1024, gt=0)
    fx: float = Field(default=800.0, gt=0)
    fy: float = Field(default=800.0, gt=0)
    cx: float = 639.5
    cy: float = 511.5
    distortion: list[float] = Field(default_factory=lambda: [0.0] * 5,
                                    description="plumb_bob k1, k2, p1, p2, k3")
    rate_hz: float = Field(default=5.0, gt=0)
    mount: CameraMount = Field(default_factory=CameraMount)

    @field_validator("distortion")
    @classmethod
    def _dist_len(cls, v):
        if len(v) not in (4, 5, 8):
            raise ValueError("plumb_bob distortion has 4, 5 or 8 coefficients")
        return v


class Rates(Section):
    imu_hz: float = Field(default=200.0, gt=0)
    odom_hz: float = Field(default=50.0, gt=0)
    points_hz: float = Field(default=10.0, gt=0)


class Limits(Section):
    """What every service accepts from the bus, so that no message and no flood on one key
    can exhaust a service or starve its other inputs (``docs/reliability.md``)."""

    max_message_bytes: int = Field(default=256 * 1024, gt=0,
                                   description="any key but the bulk ones (Topic.bulk)")
    max_bulk_bytes: int = Field(default=32 * 1024 * 1024, gt=0,
                                description="images, points, costmaps, inference requests")
    max_image_pixels: int = Field(default=4096 * 4096, gt=0,
                                  description="camera info and images larger are refused")
    max_points: int = Field(default=500_000, gt=0)
    inbox_messages: int = Field(default=1000, gt=0,
                                description="waiting messages per key, the oldest dropped")
    inbox_bytes: int = Field(default=64 * 1024 * 1024, gt=0,
                             description="waiting bytes per key, the oldest dropped")
    max_stamp_offset: float = Field(default=1.0, gt=0, description=(
        "s: a stamp further ahead of its key's clock (the newest stamp accepted on that key), "
        "or behind it, is refused, unless such stamps keep coming for clock_jump_confirm"))
    estop_release_window: float = Field(default=1.0, gt=0, description=(
        "s: an estop release stamped further than this from the receiver's sensor clock, or "
        "older than the engage it would release, is refused and counted (shared/estop.py)"))
    clock_jump_confirm: float = Field(default=1.0, gt=0, description=(
        "s of their own stamps that messages off the sensor clock must span, with none on it, "
        "to become the new clock (a replay or a restarted sim)"))

    def check_image(self, width: int, height: int) -> None:
        """Refuse (``ValueError``) a camera or image larger than ``max_image_pixels``."""
        if width * height > self.max_image_pixels:
            raise ValueError(f"a {width}x{height} image is over the limit of "
                             f"{self.max_image_pixels} pixels ([limits] max_image_pixels)")

    def check_points(self, n: int) -> None:
        if n > self.max_points:
            raise ValueError(f"{n} points are over the limit of {self.max_points} "
                             f"([limits] max_points)")


class VehicleConfig(Section):
    vehicle_id: str = "wheelchair"
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    camera: CameraSettings = Field(default_factory=CameraSettings)
    rates: Rates = Field(default_factory=Rates)
    limits: Limits = Field(default_factory=Limits)
    sections: dict[str, dict[str, Any]] = Field(default_factory=dict, exclude=True)
    source: str = Field(default="defaults", exclude=True)

    @field_validator("vehicle_id")
    @classmethod
    def _vehicle(cls, v):
        if not VEHICLE_ID.match(v):
            raise ValueError("vehicle id may use only letters, digits, '_' and '-'")
        return v

    def section(self, name: str, model: type[S], env: Mapping[str, str] | None = None) -> S:
        """The service's own section, validated by its model (with RCA_<NAME>_* overrides)."""
        raw = dict(self.sections.get(name, {}))
        env = os.environ if env is None else env
        from_env = _apply_env(raw, model, env, prefix=f"RCA_{name.upper()}")
        return _validate(model, raw, self.source, from_env, prefix=name)

    def updated(self, **sections: Mapping[str, Any]) -> VehicleConfig:
        """A copy with these sections' values over this config's (a composition's own
        settings: the learner's models folder, a drive's export interval)."""
        merged = {name: dict(values) for name, values in self.sections.items()}
        for name, values in sections.items():
            merged[name] = {**merged.get(name, {}), **values}
        return self.model_copy(update={"sections": merged}, deep=True)


def _leaves(model: type[BaseModel], path: tuple[str, ...] = ()):
    for name, field in model.model_fields.items():
        if field.exclude:
            continue
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _leaves(ann, path + (name,))
        else:
            yield path + (name,), ann


def _parse_env(text: str, ann) -> Any:
    if typing.get_origin(ann) is list:
        text = text.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return text


def _apply_env(raw: dict, model: type[BaseModel], env: Mapping[str, str], prefix: str):
    """Write RCA_* values into ``raw``; returns {field path: variable name} of those applied."""
    applied = {}
    for path, ann in _leaves(model):
        var = prefix + "_" + "_".join(path).upper()
        if var not in env:
            continue
        node = raw
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{var}: {'.'.join(path[:-1])} is not a table")
        try:
            node[path[-1]] = _parse_env(env[var], ann)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{var} (environment): not a JSON list: {exc}") from None
        applied[".".join(path)] = var
    return applied


def _validate(model: type[S], raw: dict, source: str, from_env: dict[str, str], prefix="") -> S:
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        field = ".".join(str(p) for p in err["loc"])
        where = f"{from_env[field]} (environment)" if field in from_env else source
        path = f"{prefix}.{field}" if prefix else field
        raise ConfigError(f"{where}: {path}: {err['msg']}") from None


def load_config(path: str | os.PathLike | None = None,
                env: Mapping[str, str] | None = None) -> VehicleConfig:
    """Read the vehicle config (``path``, else ``$RCA_CONFIG``, else the defaults)."""
    env = os.environ if env is None else env
    path = path or env.get("RCA_CONFIG")
    raw: dict[str, Any] = {}
    source = "defaults"
    if path:
        source = str(path)
        try:
            raw = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"{source}: no such config file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{source}: cannot read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    shared = set(VehicleConfig.model_fields) - {"sections", "source"}
    sections = {}
    for name in list(raw):
        if name in shared:
            continue
        if name not in SECTIONS:
            raise ConfigError(f"{source}: {name}: unknown section (known: "
                              f"{', '.join(sorted(shared | set(SECTIONS)))})")
        if not isinstance(raw[name], dict):
            raise ConfigError(f"{source}: {name}: must be a table")
        sections[name] = raw.pop(name)
    from_env = _apply_env(raw, VehicleConfig, env, prefix="RCA")
    cfg = _validate(VehicleConfig, raw, source, from_env)
    cfg.sections = sections
    cfg.source = source
    for name, model in section_models().items():
        cfg.section(name, model, env)       # refuse a bad section now, in every command
    return cfg


def section_models() -> dict[str, type[BaseModel]]:
    """The model of every section in :data:`SECTIONS`."""
    import importlib

    out = {}
    for name, ref in SECTIONS.items():
        module, _, attr = ref.partition(":")
        out[name] = getattr(importlib.import_module(module), attr)
    return out
