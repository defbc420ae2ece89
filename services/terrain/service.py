"""The terrain service's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="terrain", watched=True, module="services.terrain.__main__", order=30,
    help="camera frames to costmaps, live-swappable backends",
    core="services.terrain.core:TerrainCore", main_output="terrain/costmap",
    section=("terrain", "services.terrain.config:TerrainSettings"),
    launch=lambda a: ["--backend", a.backend] + (["--model", a.model] if a.model else []))
