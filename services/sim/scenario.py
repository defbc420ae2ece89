"""Scenario files: a map of terrain regions, a start pose, goals, and an optional scripted route.

A scenario is TOML (``scenarios/<name>.toml``)::

    name = "grass_shortcut"
    size = [30.0, 16.0]            # world x, y extent in metres, from the origin
    start = [2.0, 8.0, 0.0]        # x, y, yaw
    goals = [[27.0, 8.0]]
    background = "asphalt"         # the class of ground no region covers

    [[regions]]
    id = "lawn"
    terrain = "grass"
    rect = [8.0, 4.0, 20.0, 12.0]  # x0, y0, x1, y1  (or polygon = [[x, y], ...])
    grass_height = 0.12            # class parameters, see services/sim/terrain.py

Later regions lie on top of earlier ones.  A bad file is refused with the
field's path.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from services.sim.terrain import CLASSES, TerrainParams
from shared.config import ConfigError, Section

SCENARIO_DIRS = (Path.cwd() / "scenarios", Path(__file__).resolve().parents[2] / "scenarios")


class Region(TerrainParams):
    id: str
    rect: tuple[float, float, float, float] | None = None
    polygon: list[tuple[float, float]] | None = None

    @model_validator(mode="after")
    def _shape(self):
        if (self.rect is None) == (self.polygon is None):
            raise ValueError("a region has either rect = [x0, y0, x1, y1] or polygon = [[x, y], ...]")
        if self.rect is not None:
            x0, y0, x1, y1 = self.rect
            if not (x1 > x0 and y1 > y0):
                raise ValueError("rect needs x1 > x0 and y1 > y0")
        elif self.polygon is not None and len(self.polygon) < 3:
            raise ValueError("a polygon needs at least 3 points")
        return self

    def vertices(self) -> list[tuple[float, float]]:
        if self.rect is not None:
            x0, y0, x1, y1 = self.rect
            return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        return list(self.polygon or [])


class Scenario(Section):
    name: str
    description: str = ""
    size: tuple[float, float] = Field(description="world x, y extent, m")
    start: tuple[float, float, float] = Field(description="x, y, yaw")
    goals: list[tuple[float, float]] = Field(default_factory=list)
    background: Literal[tuple(CLASSES)] = "asphalt"  # type: ignore[valid-type]
    regions: list[Region] = Field(default_factory=list)
    route: list[tuple[float, float]] = Field(
        default_factory=list, description="scripted drive: waypoints the sim follows by itself")
    route_speed: float = Field(default=1.0, gt=0, le=2.0)
    route_loops: int = Field(default=1, ge=1)

    @model_validator(mode="after")
    def _inside(self):
        w, h = self.size
        if w <= 0 or h <= 0 or w * h > 4000:
            raise ValueError("size must be positive and at most 4000 m^2")
        for label, (x, y) in [("start", self.start[:2])] + [(f"goals.{i}", g)
                                                              for i, g in enumerate(self.goals)]:
            if not (0 <= x <= w and 0 <= y <= h):
                raise ValueError(f"{label} ({x}, {y}) is outside the world")
        ids = [r.id for r in self.regions]
        if len(ids) != len(set(ids)):
            raise ValueError("region ids must be unique")
        return self


def find(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    for d in SCENARIO_DIRS:
        if (d / f"{name_or_path}.toml").exists():
            return d / f"{name_or_path}.toml"
    known = sorted({q.stem for d in SCENARIO_DIRS if d.exists() for q in d.glob("*.toml")})
    raise ConfigError(f"no scenario {name_or_path!r} (known: {', '.join(known)})")


def load(name_or_path: str) -> Scenario:
    path = find(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return parse(raw, str(path))


def parse(raw: dict, source: str = "<scenario>") -> Scenario:
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        field = ".".join(str(p) for p in err["loc"]) or "<scenario>"
        raise ConfigError(f"{source}: {field}: {err['msg']}") from None
