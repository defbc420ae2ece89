"""The Foxglove view's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

#: the keys shown, and the most messages a second of each (a [rates] field; None: all)
VIEWED = {"sensors/camera/image": "camera_hz", "sensors/camera/info": None,
          "terrain/image_cost": "camera_hz", "terrain/costmap": None, "odom": None,
          "state": "state_hz", "comfort": None, "state/spectrum": None, "planner/path": None,
          "planner/status": None, "goal": None, "estop": None, "stats/*": None,
          "sim/ground_truth": "state_hz"}

SERVICE = ServiceSpec(
    name="viewer", command="view", module="services.view.__main__", order=50,
    help="the stack live in Foxglove (a WebSocket server)", reads=tuple(VIEWED),
    launch=lambda a: ["--port", str(a.view)] if a.view else None)
