"""The recorder's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="recorder", watched=True, module="services.recorder.__main__", order=10,
    help="record the vehicle's keys to MCAP sessions",
    reads=("**",),            # what [recorder] include and exclude let through
    answers=("recorder/control",),
    section=("recorder", "services.recorder.config:RecorderSettings"),
    # started first and stopped last, so a recording holds the whole run
    launch=lambda a: ["--out", a.record, "--autostart"] if a.record else None,
    up_option=("--record", {"metavar": "DIR", "help": "record the session into DIR"}))
