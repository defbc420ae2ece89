"""The planner's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="planner", watched=True, module="services.planner.__main__", order=40,
    help="the local planner: comfortable paths, smooth cmd_vel",
    core="services.planner.core:PlannerCore", main_output="cmd_vel",
    section=("planner", "services.planner.config:PlannerSettings"))
