"""The ``[adapt]`` config section: learning on the vehicle."""

from __future__ import annotations

from pydantic import Field, field_validator

from shared.config import Section
from shared.inference import check_providers


class AdaptSettings(Section):
    backend: str = Field(default="rca", description="the terrain backend that serves the model")
    model: str = Field(default="rca.onnx", description=(
        "the model it starts from (and a reset goes back to), by its name in [terrain] "
        "models_dir"))
    labels: str = Field(default="rca-labels.onnx", description=(
        "training's labels as a model (spectrum in, class and cost out), in models_dir"))
    folder: str = Field(default="adapted", pattern=r"^[A-Za-z0-9_\-]+$", description=(
        "where in models_dir it writes the models it learns (rca adapt save NAME too)"))
    export_every_s: float = Field(default=30.0, gt=0, description=(
        "s of sensor time between two models handed to the terrain service"))
    keep_models: int = Field(default=50, ge=1, description=(
        "models this process exported kept in the folder (about 2.3 MB each; the oldest go "
        "first, the one served never; saved ones and earlier runs' are not touched)"))
    min_pairs: int = Field(default=20, ge=1, description="patches learnt before the first model")
    steps_per_s: float = Field(default=20.0, gt=0, description=(
        "gradient steps per s of sensor time while it has patches to learn: the bounded rate"))
    batch: int = Field(default=64, ge=1, description="patches per step, new and replayed each")
    lr: float = Field(default=3e-3, gt=0)
    max_pairs: int = Field(default=4096, ge=1, description=(
        "new patches kept (the oldest go first); the replay memory is the model's own bank"))
    threads: int = Field(default=1, ge=1, le=4, description="torch and onnxruntime threads")
    providers: list[str] = Field(default_factory=lambda: ["CPUExecutionProvider"], description=(
        "onnxruntime execution providers of its feature and label models, first choice "
        "first, as [terrain] providers (its learning runs on torch's CPU)"))
    nice: int = Field(default=10, ge=0, le=19, description=(
        "the niceness of the threads that learn (its bus's handlers): learning yields the "
        "CPU to the services that drive"))
    seed: int = 0

    @field_validator("providers")
    @classmethod
    def _known_providers(cls, names: list[str]) -> list[str]:
        return check_providers(names)
