"""The estimator's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="estimator", watched=True, module="services.estimator.__main__", order=20,
    help="vehicle state, vibration spectra and live PMI",
    core="services.estimator.core:EstimatorCore", main_output="state",
    section=("estimator", "services.estimator.config:EstimatorSettings"))
