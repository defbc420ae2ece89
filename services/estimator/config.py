"""The ``[estimator]`` config section."""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from shared.comfort import AXES, PmiWeights
from shared.config import Section
from shared.spectra import STRIDE, WINDOW


class Weights(Section):
    w_a: float = Field(default=1.0, ge=0)
    w_j: float = Field(default=0.2, ge=0)
    w_aj: float = Field(default=0.05, ge=0)


class EstimatorSettings(Section):
    window: int = Field(default=WINDOW, ge=16, description="samples per spectrum window")
    stride: int = Field(default=STRIDE, ge=1)
    odom_timeout_s: float = Field(default=0.5, gt=0, description=(
        "how long (sensor time) an IMU sample waits for odometry covering its stamp before "
        "the state falls back to the IMU orientation filter; also the skew between the IMU "
        "and odometry streams that the bus may introduce (Zenoh does not keep the order "
        "across keys under load) without changing the result"))
    comfort_window_s: float = Field(default=1.0, gt=0)
    comfort_smoothing_s: float = Field(default=0.2, gt=0)
    comfort_period_s: float = Field(default=0.5, gt=0, description="publish period of comfort")
    weights: dict[str, Weights] = Field(default_factory=lambda: {a: Weights() for a in AXES})
    stationary_gyro_std: float = Field(default=0.01, gt=0, description="rad/s")
    stationary_accel_std: float = Field(default=0.05, gt=0, description="m/s^2")
    bias_time_constant_s: float = Field(default=2.0, gt=0)
    filter_gain: float = Field(default=1.0, ge=0, description="tilt correction gain, 1/s")
    gravity: float = Field(default=9.80665, gt=0)

    @field_validator("weights")
    @classmethod
    def _axes(cls, v):
        unknown = set(v) - set(AXES)
        if unknown:
            raise ValueError(f"unknown axes {sorted(unknown)}; axes are {', '.join(AXES)}")
        return v

    @model_validator(mode="after")
    def _stride(self):
        if self.stride > self.window:
            raise ValueError("stride must not exceed window")
        return self

    def pmi_weights(self) -> dict[str, PmiWeights]:
        return {a: PmiWeights(**self.weights.get(a, Weights()).model_dump()) for a in AXES}
