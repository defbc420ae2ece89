"""The Foxglove view's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="viewer", command="view", module="services.view.__main__", order=50,
    help="the stack live in Foxglove (a WebSocket server)",
    core="services.view.core:ViewCore",
    launch=lambda a: ["--port", str(a.view)] if a.view else None,
    up_option=("--view", {"nargs": "?", "const": 8765, "type": int, "metavar": "PORT",
                          "help": "also serve the stack live to Foxglove (rca view, default "
                          "port 8765)"}))
