"""The learner's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="adapt", module="services.adapt.__main__", order=35,
    help="learn the ground the chair crosses, hand the model to the terrain service",
    core="services.adapt.core:AdaptCore", main_output="adapt/model",
    asks=("terrain/backend",),        # its node hands each model over there
    section=("adapt", "services.adapt.config:AdaptSettings"),
    launch=lambda a: [] if a.adapt else None,
    up_option=("--adapt", {"action": "store_true",
                           "help": "also learn the ground the chair crosses, live (rca adapt; "
                           "needs torch, pip install '.[train]')"}))
