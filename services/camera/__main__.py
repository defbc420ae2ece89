"""``rca camera SOURCE --calibration FILE``: a camera without ROS, on the stack's camera keys.

Reads a V4L2 device (``/dev/video0``, or its index) or a video file through OpenCV at
``[camera] rate_hz``, with the intrinsics of a ROS ``camera_calibration`` YAML file and the
config's ``[camera.mount]``, and publishes ``sensors/camera/image`` (rgb8, or JPEG with
``--jpeg``) and ``sensors/camera/info`` as the ``drivers`` identity, stamped with the
system clock when each frame is taken.
"""

from __future__ import annotations

import argparse
import sys

from shared.service import add_bus_arguments, run_service


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help="/dev/videoN, a device index, or a video file")
    parser.add_argument("--calibration", required=True, metavar="YAML",
                        help="the camera's intrinsics: a ROS camera_calibration YAML file")
    parser.add_argument("--jpeg", type=int, default=0, metavar="QUALITY",
                        help="publish JPEG of this quality (0: raw rgb8)")
    parser.add_argument("--loop", action="store_true", help="a video file: start it again at "
                        "its end (else the service ends with it)")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.camera.calibration import CalibrationError, load_calibration
    from services.camera.core import CameraCore
    from services.camera.node import CameraNode
    from shared.service import tool_config

    cfg = tool_config(args, "rca camera")
    try:
        camera = load_calibration(args.calibration, cfg.camera.mount)
    except CalibrationError as exc:
        print(f"rca camera: {exc}", file=sys.stderr)
        return 2

    def make(bus, cfg):
        node = CameraNode(bus, CameraCore(camera, args.jpeg or None), args.source,
                          cfg.camera.rate_hz, args.loop)
        print(f"rca camera: {args.source} at {cfg.camera.rate_hz:g} Hz, "
              f"{camera.width}x{camera.height}", flush=True)
        return node

    return run_service("camera", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["camera", *sys.argv[1:]]))
