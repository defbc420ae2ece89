"""The ``[terrain]`` config section."""

from __future__ import annotations

from pydantic import Field, field_validator

from shared.config import Section
from shared.inference import check_providers

#: the ``semantic`` baseline's traversal difficulty per urban-scene class, by human assessment:
#: OFFSEG (Viswanath 2021) merges the classes into levels of traversability; here four levels,
#: evenly spaced, one per class (the reasons per class are in config/wheelchair.toml).
#: Written down before any run of the baseline.
HUMAN_ASSESSMENT = {"road": 0.0, "sidewalk": 0.33, "terrain": 0.67, "vegetation": 1.0}


class TerrainSettings(Section):
    backend: str = "rca"
    models: dict[str, str] = Field(default_factory=lambda: {
        "rca": "models/rca.onnx", "semantic": "models/semantic.onnx",
        "semantic-comfort": "models/semantic-comfort.onnx"})
    models_dir: str = Field(default="models", description=(
        "the folder a swap's model is named in (rca backend --model NAME, rca adapt): a "
        "request names a file under it, never a path"))
    patch_size: int = Field(default=256, ge=16, description="px, the paper's")
    stride: int = Field(default=256, ge=8, description="px; smaller overlaps the patches")
    resolution: float = Field(default=0.1, gt=0, description="costmap cell, m")
    range_m: float = Field(default=8.0, gt=0, description="costmap extent ahead, m")
    width_m: float = Field(default=8.0, gt=0, description="costmap extent across, m")
    threads: int = Field(default=2, ge=1, le=64, description="onnxruntime intra-op threads")
    providers: list[str] = Field(default_factory=lambda: ["CPUExecutionProvider"], description=(
        "onnxruntime execution providers, first choice first (a GPU: [\"CUDAExecutionProvider\", "
        "\"CPUExecutionProvider\"]); one this onnxruntime lacks is skipped with a line in the "
        "log, and the log says which the model runs on"))
    full_resolution: bool = Field(default=False, description=(
        "decode and undistort every frame at full size; by default a frame is decoded at the "
        "largest reduction (1/2, 1/4, 1/8) that still gives the model its input size"))
    class_costs: dict[str, float] = Field(default_factory=lambda: dict(HUMAN_ASSESSMENT),
                                          description=(
        "semantic: each urban-scene class's traversal difficulty in [0, 1], by human "
        "assessment (config/wheelchair.toml gives the reasons); over the model's table"))
    obstacle_height: float = Field(default=0.15, gt=0, description=(
        "geometric, roughness: m above the ground, an obstacle (CMU)"))
    ground_height: float = Field(default=0.10, gt=0, description=(
        "geometric, roughness: m, a step below it is ground (CMU)"))
    roughness_scale: float = Field(default=0.02, gt=0, description="roughness: std for cost 1")

    @field_validator("providers")
    @classmethod
    def _known_providers(cls, names: list[str]) -> list[str]:
        return check_providers(names)
