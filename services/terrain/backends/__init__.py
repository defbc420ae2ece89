"""The registry of terrain backends: one module per backend in this package.

A backend module defines a :class:`Backend` and registers a factory for it::

    @register_backend("geometric", colour=(60, 170, 40), role="baseline")
    def make(settings: TerrainSettings, model_path: str | None) -> Backend:
        return GeometricBackend(settings)

``role`` says what the evaluation compares it as: ``method`` (RCA), ``baseline`` (the
paper's: RCA must beat these) or ``ablation`` (reported beside them, to show what part of
RCA does the work).

Every module of this package is imported the first time the registry is read
(LeRobot's lazy factory), so a new backend is one file here plus its test: the
terrain service, ``rca terrain --backend``, ``rca backend``, ``rca eval
--backends``, the evaluation's colours and its PMI figure all read this table.
"""

from __future__ import annotations

import importlib
import pkgutil
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.terrain.config import TerrainSettings
from services.terrain.projection import GroundProjection, PatchGrid
from shared import messages as m


class Backend(ABC):
    """Costs for one camera frame: per patch from the image, or per ground cell from geometry."""

    name: str = ""
    model_id: str = ""
    #: the pixels across a patch the backend needs (the model's input size): the frame is
    #: decoded only as large as that; 0: full resolution; None: no pixels at all
    pixels: int | None = 0

    @abstractmethod
    def patch_costs(self, image: np.ndarray | None, grid: PatchGrid) -> np.ndarray | None:
        """Costs of the patches of an undistorted RGB frame, decoded at the scale ``pixels``
        asks for (``grid`` is at that scale); None: see ``grid_costs``."""

    def patch_scores(self, image: np.ndarray | None, grid: PatchGrid
                     ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The patches' costs and, where the backend knows it, their confidence (in
        [0, 1], None: none): what the service asks for."""
        return self.patch_costs(image, grid), None

    def grid_costs(self, projection: GroundProjection) -> np.ndarray | None:
        """A costmap made without the image (geometry); None for image backends."""
        return None

    def on_points(self, msg: m.PointCloud) -> None:  # noqa: B027 (optional for image backends)
        """The newest ``sensors/points`` (geometric backends use them)."""


class PointsBackend(Backend):
    """A backend of geometry alone: costs from the newest ``sensors/points``, no pixels."""

    pixels = None          # the frame is not decoded at all

    def __init__(self, s: TerrainSettings):
        self.s = s
        self.points: np.ndarray | None = None

    def on_points(self, msg: m.PointCloud) -> None:
        self.points = np.asarray(msg.points, np.float64)

    def patch_costs(self, image, grid):
        return None

    def grid_costs(self, projection: GroundProjection) -> np.ndarray:
        """The costmap of the newest points (NaN where no point fell)."""
        cost = np.full(projection.shape, np.nan, np.float32)
        if self.points is not None and len(self.points):
            self.fill(cost, self.points, projection)
        return cost

    @abstractmethod
    def fill(self, cost: np.ndarray, points: np.ndarray, projection: GroundProjection) -> None:
        """Write the known cells' costs into ``cost`` (rows x cols, NaN)."""


Factory = Callable[[TerrainSettings, "str | None"], Backend]


@dataclass(frozen=True)
class Registration:
    name: str
    make: Factory
    colour: tuple[int, int, int]     # BGR, for pictures and figures
    doc: str
    role: str = "baseline"
    rank: int = 0


_REGISTRY: dict[str, Registration] = {}
_discovered = False


ROLES = ("method", "baseline", "ablation")


def register_backend(name: str, *, colour: tuple[int, int, int], role: str = "baseline",
                     rank: int = 0) -> Callable[[Factory], Factory]:
    """Register ``make(settings, model_path) -> Backend`` under ``name``.  Tables and
    figures list the backends by role (the method, the baselines, the ablations), then by
    ``rank`` within it (the paper's order), then by name."""
    if role not in ROLES:
        raise ValueError(f"terrain backend {name!r}: role must be one of {ROLES}, not {role!r}")

    def add(make: Factory) -> Factory:
        if name in _REGISTRY and _REGISTRY[name].make is not make:
            raise ValueError(f"terrain backend {name!r} is registered twice")
        _REGISTRY[name] = Registration(name, make, colour, (make.__doc__ or "").strip(), role,
                                       rank)
        return make

    return add


def registry() -> dict[str, Registration]:
    """Every backend, by name, in the order its module registered it."""
    global _discovered
    if not _discovered:
        for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
            importlib.import_module(f"{__name__}.{info.name}")
        _discovered = True
    return dict(sorted(_REGISTRY.items(),
                       key=lambda kv: (ROLES.index(kv[1].role), kv[1].rank, kv[0])))


def backend_names() -> tuple[str, ...]:
    return tuple(registry())


def role(name: str) -> str:
    """``method``, ``baseline`` or ``ablation``; a backend not registered here is a baseline."""
    reg = registry().get(name)
    return reg.role if reg else "baseline"


def make_backend(name: str, settings: TerrainSettings, model_path: str | None = None) -> Backend:
    """Build the backend ``name`` (a model backend raises ``ContractError`` for a bad model)."""
    reg = registry().get(name)
    if reg is None:
        raise ValueError(f"unknown backend {name!r}; backends: {', '.join(registry())}")
    return reg.make(settings, model_path)
