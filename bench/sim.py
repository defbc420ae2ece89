"""Simulator core speed: real-time factor at the paper's rates (IMU 200 Hz, camera 5 Hz
1280x1024, odometry 50 Hz, points 10 Hz), with and without rendering and JPEG.

    python -m bench.sim [--seconds 20] [--scenario scene5_gravel] [--repeat 3] [--baseline DIR]

Each case is the best of ``--repeat`` drives (a shared machine's speed wanders from run
to run); then the time to build the world of ``--scenario`` and of ``collect`` (the
largest: the training drive), the best of ``--repeat`` builds.  ``--baseline DIR``
runs the same cases with the simulator of another checkout (for example ``git worktree add
/tmp/base main``) in the same run, and prints the ratios.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from typing import Any

from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.sim.snapshot import drive_towards_goal
from shared.config import load_config

CASES: list[tuple[str, dict[str, Any]]] = [("dynamics and sensors, no camera", dict(render=False)),
         ("with the camera, raw rgb8", dict()),
         ("with the camera, JPEG q90", dict(jpeg_quality=90))]
TARGETS = {"with the camera, raw rgb8": 15.0, "with the camera, JPEG q90": 10.0}
LINE = re.compile(r"^\s+(.+?)\s+([\d.]+)x real time")
BUILD = re.compile(r"^\s+world of (\S+) built in ([\d.]+) s")
WORLDS = ("collect",)             # besides --scenario


def rtf(core: SimCore, seconds: float) -> float:
    t0 = time.perf_counter()
    drive_towards_goal(core, seconds)
    return seconds / (time.perf_counter() - t0)


def baseline(folder: str, seconds: float, scenario: str, repeat: int) -> dict[str, float]:
    """The best real-time factors the checkout in ``folder`` gives over ``repeat`` runs of
    its bench, by case."""
    best: dict[str, float] = {}
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-m", "bench.sim", "--seconds", str(seconds),
                              "--scenario", scenario], cwd=folder, capture_output=True,
                             text=True, env={"PYTHONPATH": folder, "PATH": ""}, check=True).stdout
        for m in map(LINE.match, out.splitlines()):
            if m:
                best[m.group(1)] = max(best.get(m.group(1), 0.0), float(m.group(2)))
        for m in map(BUILD.match, out.splitlines()):
            if m:
                best[m.group(1)] = min(best.get(m.group(1), float("inf")), float(m.group(2)))
    return best


def build_s(scene, repeat: int) -> float:
    """The best time of ``repeat`` builds of ``scene``'s world, all that the simulator
    reads of it (a world builds its terrains and the camera's map when first asked)."""
    from services.sim.world import World

    def once() -> float:
        t0 = time.perf_counter()
        world = World(scene, seed=0)
        world.ground, world.albedo       # noqa: B018 (built when first read)
        return time.perf_counter() - t0
    return min(once() for _ in range(repeat))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--scenario", default="scene5_gravel")
    parser.add_argument("--repeat", type=int, default=3, help="drives per case (the best counts)")
    parser.add_argument("--baseline", metavar="DIR", help="another checkout to compare with")
    args = parser.parse_args()
    scene, cfg = scenarios.load(args.scenario), load_config(env={})
    base = baseline(args.baseline, args.seconds, args.scenario, args.repeat) \
        if args.baseline else {}
    print(f"bench/sim: {args.scenario}, {args.seconds:g} s of sim time per case, "
          f"best of {args.repeat}")
    for label, kw in CASES:
        t0 = time.perf_counter()
        core = SimCore(scene, cfg, seed=0, **kw)
        build = time.perf_counter() - t0
        factor = max(rtf(SimCore(scene, cfg, seed=0, **kw) if i else core, args.seconds)
                     for i in range(args.repeat))
        against = f"  baseline {base[label]:5.1f}x, ratio {factor / base[label]:.2f}" \
            if label in base else ""
        print(f"  {label:<34} {factor:6.1f}x real time (world built in {build:.2f} s){against}")
    print("  targets: " + ", ".join(f"{k.split(', ')[1]} >= {v:g}x" for k, v in TARGETS.items()))
    for name in (args.scenario, *WORLDS):
        seconds = build_s(scenarios.load(name), args.repeat)
        against = f"  baseline {base[name]:.2f} s, ratio {seconds / base[name]:.2f}" \
            if name in base else ""
        print(f"  world of {name} built in {seconds:.2f} s{against}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
