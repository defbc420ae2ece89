"""Learning on the vehicle in one process: the learner's models handed to the terrain core
through its checked, warmed swap, as ``services/adapt/node.py`` hands them over the bus."""

from __future__ import annotations

from services.adapt.core import AdaptCore
from services.terrain.core import TerrainCore
from shared import messages as m


def hand_over(adapt: AdaptCore, terrain: TerrainCore) -> None:
    """Each model ``adapt`` lists goes to ``terrain`` (while it serves the learner's
    backend); the answer goes back to ``adapt``."""
    while adapt.to_serve:
        name = adapt.to_serve.pop(0)
        backend = adapt.s.backend
        if terrain.serving.name != backend:
            adapt.on_swapped(name, f"not handed over: the terrain service serves "
                             f"{terrain.serving.name}")
            continue
        req = m.BackendRequest(header=m.Header(stamp=adapt.clock), op="set", backend=backend,
                               model=name)
        try:
            terrain.on_backend(req, terrain.load_backend(req))
        except ValueError as exc:
            adapt.on_swapped(name, f"refused: {exc}")
        else:
            adapt.on_swapped(name, "")
