"""``rca calibrate camera|mount``: the camera's intrinsics, and where it sits above the ground.

    rca calibrate camera IMAGES... --board 9x6 --square 0.025 -o camera.yaml
    rca calibrate mount IMAGE --calibration camera.yaml --board 9x6 --square 0.08 \\
        [--config config/wheelchair.toml --write]

``camera``: a checkerboard held at different angles and distances, 10 to 20 views (OpenCV's
``calibrateCamera``); writes a ROS ``camera_calibration`` YAML file, which ``rca camera
--calibration`` reads (and a ROS camera driver's ``camera_info_manager``).
``mount``: one view of a checkerboard lying flat on the floor in front of the chair
(``solvePnP``); prints the camera's height, pitch and roll for ``[camera.mount]``, and with
``--write`` puts them into the config file, its comments kept.  The board's inner corners
are counted (9x6 for a board of 10 x 7 squares).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: inner corners as COLSxROWS, e.g. 9x6") \
            from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError("a board has 2x2 inner corners at least")
    return cols, rows


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True, metavar="WHAT")
    camera = sub.add_parser("camera", help="intrinsics and distortion from checkerboard views")
    camera.add_argument("images", nargs="+", help="views of the board (PNG, JPEG)")
    camera.add_argument("-o", "--output", required=True,
                        help="the camera_calibration YAML to write")
    camera.add_argument("--name", default="camera", help="camera_name in the file")
    mount = sub.add_parser("mount", help="height, pitch and roll from a board on the floor")
    mount.add_argument("image", help="a view of the board lying flat on the floor")
    mount.add_argument("--calibration", required=True,
                       help="the camera's camera_calibration YAML")
    mount.add_argument("--thickness", type=float, default=0.0, help="the board's thickness, m")
    mount.add_argument("--config", help="the vehicle config to read (and --write)")
    mount.add_argument("--write", action="store_true", help="put the mount into --config")
    for p in (camera, mount):
        p.add_argument("--board", type=_board, required=True, help="inner corners, COLSxROWS")
        p.add_argument("--square", type=float, required=True, help="a square's side, m")


def run(args: argparse.Namespace) -> int:
    from services.camera.calibration import CalibrationError
    from shared.config import ConfigError

    try:
        return _camera(args) if args.what == "camera" else _mount(args)
    except (CalibrationError, ConfigError, OSError) as exc:
        print(f"rca calibrate {args.what}: {exc}", file=sys.stderr)
        return 2


def _gray(path: str):
    import cv2

    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise OSError(f"{path}: not an image OpenCV reads")
    return image


def _camera(args) -> int:
    import numpy as np

    from services.camera.calibration import calibrate_intrinsics, calibration_yaml
    from shared.camera import PinholeCamera

    out = Path(args.output)
    if out.exists():
        raise OSError(f"{out} exists: remove it or give another -o")
    images = [_gray(p) for p in args.images]
    k, d, rms, used = calibrate_intrinsics(images, args.board, args.square)
    h, w = images[0].shape
    out.write_text(calibration_yaml(PinholeCamera(k, d, w, h, np.eye(4)), args.name))
    print(f"{out}: {w}x{h}, fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} "
          f"cy {k[1, 2]:.2f}, distortion {', '.join(f'{v:.5f}' for v in d)}; "
          f"RMS reprojection {rms:.3f} px over {len(used)} of {len(images)} views")
    return 0


def _mount(args) -> int:
    from services.camera.calibration import load_calibration, mount_from_board
    from shared.config import load_config

    cfg = load_config(args.config)
    camera = load_calibration(args.calibration, cfg.camera.mount)
    image = _gray(args.image)
    if image.shape[::-1] != (camera.width, camera.height):
        raise OSError(f"{args.image} is {image.shape[1]}x{image.shape[0]}, the calibration "
                      f"{camera.width}x{camera.height}")
    z, pitch, roll = mount_from_board(image, camera, args.board, args.square, args.thickness)
    print(f"[camera.mount] z = {z:.4f}  pitch = {pitch:.5f}  roll = {roll:.5f}  "
          f"(height {z:.3f} m, pitch {math.degrees(pitch):.2f} deg down, roll "
          f"{math.degrees(roll):.2f} deg)")
    if args.write:
        if not args.config:
            raise OSError("--write needs --config FILE")
        write_mount(Path(args.config), z=z, pitch=pitch, roll=roll)
        print(f"{args.config}: [camera.mount] z, pitch and roll written")
    return 0


def write_mount(path: Path, **values: float) -> None:
    """Set ``[camera.mount]`` keys in a config file, keeping its comments and layout
    (tomlkit), and check the result still loads as a config."""
    import tomlkit

    from shared.config import load_config

    doc = tomlkit.parse(path.read_text())
    camera = doc.setdefault("camera", tomlkit.table())
    mount = camera.setdefault("mount", tomlkit.table())
    for key, value in values.items():
        mount[key] = round(value, 5)
    text = tomlkit.dumps(doc)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    try:
        load_config(tmp)
    except Exception:
        tmp.unlink()
        raise
    tmp.replace(path)
