"""The ``[recorder]`` config section."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from shared.config import Section


class RecorderSettings(Section):
    include: list[str] = Field(default_factory=lambda: ["**"],
                               description="key expressions under rca/<v>/ to record")
    exclude: list[str] = Field(default_factory=list, description="...and to leave out")
    out_dir: str = "sessions"
    autostart: bool = False
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    flush_interval_s: float = Field(default=0.5, gt=0, le=10, description=(
        "a chunk is closed and flushed at least this often: what a crash can lose"))
    queue_mb: float = Field(default=256, gt=0, description="bytes waiting for the disk")
    split_size_mb: float = Field(default=2048, gt=0)
    split_duration_s: float = Field(default=0, ge=0, description="0: no split by duration")
    jpeg_quality: int | None = Field(default=None, ge=1, le=100, description=(
        "record raw camera frames as JPEG of this quality, as a camera driver's compressed "
        "topic gives them (q90: 75 MB a minute on scene 5, raw 270); unset: as they come"))
    min_free_gb: float = Field(default=1.0, ge=0, description=(
        "the disk's free-space floor: recording stops there, the file closed whole, and "
        "does not start below it (0: none; raw frames fill about 230 MB a minute)"))
