"""Simulator core speed: real-time factor at the paper's rates (IMU 200 Hz, camera 5 Hz
1280x1024, odometry 50 Hz, points 10 Hz), with and without rendering and JPEG.

    python -m bench.sim [--seconds 20] [--scenario scene5_gravel]
"""

from __future__ import annotations

import argparse
import sys
import time

from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.sim.snapshot import drive_towards_goal
from shared.config import load_config


def rtf(core: SimCore, seconds: float) -> float:
    t0 = time.perf_counter()
    drive_towards_goal(core, seconds)
    return seconds / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--scenario", default="scene5_gravel")
    args = parser.parse_args()
    scene, cfg = scenarios.load(args.scenario), load_config(env={})
    print(f"bench/sim: {args.scenario}, {args.seconds:g} s of sim time per case")
    cases = [("dynamics and sensors, no camera", dict(render=False)),
             ("with the camera, raw rgb8", dict()),
             ("with the camera, JPEG q90", dict(jpeg_quality=90))]
    for label, kw in cases:
        t0 = time.perf_counter()
        core = SimCore(scene, cfg, seed=0, **kw)
        build = time.perf_counter() - t0
        print(f"  {label:<34} {rtf(core, args.seconds):6.1f}x real time "
              f"(world built in {build:.2f} s)")
    print("  target: >= 4x real time with the camera")
    return 0


if __name__ == "__main__":
    sys.exit(main())
