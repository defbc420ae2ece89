"""Drive scenes in lock-step with each backend and draw the runs top-down; print how straight
and how comfortable each one was.

    python scripts/planner_runs.py walkway planter --backends rca geometric --out docs/images
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.figures import colour  # noqa: E402
from services.sim import scenario as scenarios  # noqa: E402
from services.sim.core import SimCore  # noqa: E402
from services.sim.snapshot import top_down  # noqa: E402
from services.stack.closed_loop import drive  # noqa: E402
from shared.comfort import session_pmi  # noqa: E402
from shared.config import load_config  # noqa: E402


def lateral_std(scene, trajectory) -> float:
    """Std of the distance from the start-goal line, once 2 m out from the start."""
    p = np.asarray(trajectory, float)
    a, b = np.array(scene.start[:2]), np.array(scene.goals[-1])
    d = (b - a) / np.linalg.norm(b - a)
    along = (p - a) @ d
    off = (p - a) @ np.array([-d[1], d[0]])
    return float(off[along > 2.0].std())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="+")
    parser.add_argument("--backends", nargs="+", default=["rca", "semantic", "geometric"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/planner")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_config(env={})
    for name in args.scenes:
        scene = scenarios.load(name)
        paths = {}
        for backend in args.backends:
            run = drive(scene, backend, seed=args.seed, cfg=cfg)
            imu = np.asarray(run.imu, float)
            pmi = session_pmi(imu[:, 0].astype(np.int64), imu[:, 1], imu[:, 2:5])
            paths[backend] = run.trajectory
            print(f"{scene.name:<12} {backend:<9} reached {run.reached} curb contacts "
                  f"{run.curb_contacts} time {run.seconds:5.1f} s lateral std "
                  f"{lateral_std(scene, run.trajectory):.3f} m  yaw PMI {pmi['yaw']:.2f}")
        img = top_down(SimCore(scene, cfg, render=False), paths, [colour(b) for b in paths])
        y = 20
        for b in paths:
            cv2.putText(img, b, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour(b), 2, cv2.LINE_AA)
            y += 22
        cv2.imwrite(str(out / f"planner_{scene.name}.png"), img)
        print(f"  {out / f'planner_{scene.name}.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
