"""Estimator core throughput on one core: real-time factor and per-message latency.

Feeds a synthetic 60 s ride (IMU 200 Hz, odometry 50 Hz, noise) through
``EstimatorCore`` in one process pinned to one core.  The baseline in the same
run is the IMU rate itself (real time); the target is 50x real time.

    python -m bench.estimator [--seconds 60]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from bench import pin_one_core
from fixtures.ride import Ride
from services.estimator.core import EstimatorCore
from shared import messages as m


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    pin_one_core()
    ride = Ride(seconds=args.seconds, accel_noise=0.05, gyro_noise=0.005)
    messages = ride.messages()
    core = EstimatorCore()
    latency = np.zeros(len(messages))
    outputs = 0
    t_start = time.perf_counter()
    for i, msg in enumerate(messages):
        t0 = time.perf_counter()
        out = core.on_imu(msg) if isinstance(msg, m.Imu) else \
            core.on_odom(msg)  # type: ignore[arg-type]   # a Ride gives Imu and Odometry only
        latency[i] = time.perf_counter() - t0
        outputs += len(out)
    wall = time.perf_counter() - t_start
    imu = [latency[i] for i, msg in enumerate(messages) if isinstance(msg, m.Imu)]
    rtf = args.seconds / wall
    print(f"bench/estimator: {args.seconds:g} s ride, {len(messages)} messages in, "
          f"{outputs} out, one core")
    print(f"  wall {wall:.2f} s -> {rtf:.1f}x real time (target >= 50x)")
    print(f"  per IMU message: p50 {np.percentile(imu, 50) * 1e6:.0f} us, "
          f"p99 {np.percentile(imu, 99) * 1e6:.0f} us, max {np.max(imu) * 1e6:.0f} us")
    print(f"  per message, all: p99 {np.percentile(latency, 99) * 1e6:.0f} us "
          f"(an odometry message releases the IMU samples waiting for it)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
