"""Planner cycle time on one core: fuse an 8 m x 8 m costmap at 0.1 m, score the library,
command; quiet, then with a CPU-bound process running beside it.  The baseline in the same
run is the cycle without fusion (scoring alone); the route search (2 Hz of sensor time) is
timed on its own.

    python -m bench.planner [--cycles 300]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time

import numpy as np

from bench import pin_one_core
from services.planner.core import PlannerCore
from shared import geometry
from shared import messages as m


def measure(cycles: int) -> dict[str, np.ndarray]:
    core = PlannerCore()
    rng = np.random.default_rng(0)
    core.on_goal(m.Goal(header=m.Header(stamp=0, frame_id="odom"), point=m.Point2D(x=50, y=3)))
    px, py = np.meshgrid(np.arange(0.3, 6, 0.1), np.arange(-3, 3.01, 0.1))
    period = 50_000_000
    full: list[float] = []
    scoring: list[float] = []
    route: list[float] = []
    x = 0.0
    for i in range(cycles + 20):
        t = (i + 1) * period
        x += 0.05
        st = m.VehicleState(header=m.Header(stamp=t, frame_id="odom"),
                            position=m.Vector3(x=x, y=0.1 * math.sin(i / 20)),
                            orientation=m.Quaternion.from_array(geometry.rpy_to_quat(0, 0, 0.05)),
                            angular_velocity=m.Vector3(), linear_acceleration=m.Vector3())
        cost = rng.random((80, 80)).astype(np.float32)
        cost[:, :10] = np.nan
        cm = m.Costmap(header=m.Header(stamp=t, frame_id="base_link"), resolution=0.1,
                       origin_x=0, origin_y=-4, cost=cost, backend="bench")
        pts = m.PointCloud(header=m.Header(stamp=t), points=np.column_stack(
            [px.ravel(), py.ravel(), rng.normal(0, 0.005, px.size)]).astype(np.float32))
        core._states.append(st)
        routes = core.counters["routes"] + core.counters["no_route"]
        t0 = time.perf_counter()
        core.on_costmap(cm)
        if i % 2 == 0:
            core.on_points(pts)
        out = core.on_state(st)
        t1 = time.perf_counter()
        searched = core.counters["routes"] + core.counters["no_route"] > routes
        core._next_cycle = t + period        # time a scoring-only cycle on the same state
        st2 = st.model_copy(update={"header": m.Header(stamp=t + period, frame_id="odom")})
        routes = core.counters["routes"] + core.counters["no_route"]
        t2 = time.perf_counter()
        core.on_state(st2)
        t3 = time.perf_counter()
        searched_again = core.counters["routes"] + core.counters["no_route"] > routes
        core._next_cycle = t + period
        if i >= 20:
            assert any(isinstance(o, m.TwistStamped) for o in out)
            (route if searched else full).append((t1 - t0) * 1e3)
            (route if searched_again else scoring).append((t3 - t2) * 1e3)
    return {"full": np.array(full), "scoring": np.array(scoring), "route": np.array(route)}


def _line(v: np.ndarray) -> str:
    return f"p50 {np.percentile(v, 50):5.2f} ms, p99 {np.percentile(v, 99):5.2f} ms"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    args = parser.parse_args()
    pin_one_core()
    quiet = measure(args.cycles)
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        loaded = measure(args.cycles)
    finally:
        busy.kill()
        busy.wait()
    print(f"bench/planner: {args.cycles} cycles, one core, {len(PlannerCore().choice.paths)} paths, "
          f"8 x 8 m costmap at 0.1 m, 16 x 16 m memory, 40 x 40 m route memory at 0.2 m")
    for name, label in (("full", "control cycle (fuse + points + score + command)"),
                        ("scoring", "score + command alone"),
                        ("route", "cycle with a route search (2 Hz)")):
        print(f"  {label:<48} quiet  {_line(quiet[name])} | busy neighbour  "
              f"{_line(loaded[name])}")
    print("  target: control cycle p99 <= 10 ms with a busy neighbour")
    return 0


if __name__ == "__main__":
    sys.exit(main())
