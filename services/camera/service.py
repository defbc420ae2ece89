"""The camera driver's manifest entry (``shared/manifest.py``)."""

from shared.manifest import ServiceSpec

SERVICE = ServiceSpec(
    name="camera", identity="drivers", module="services.camera.__main__", source=True, order=66,
    help="a camera without ROS: a V4L2 device or a video file, on the camera keys",
    core="services.camera.core:CameraCore", main_output="sensors/camera/image", launch=None)
