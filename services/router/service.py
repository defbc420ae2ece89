"""The router's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

#: rca up starts a router itself when none listens (it is the bus, not a client of it)
SERVICE = ServiceSpec(
    name="router", module="services.router.__main__", order=0, launch=None,
    help="run a Zenoh router for the stack (tcp/127.0.0.1:7447)")
