"""A camera frame with its per-patch cost overlay beside the bird's-eye costmap.

Renders a simulator frame, runs it through ``TerrainCore`` with a backend, and
draws both views side by side (cost: green 0 .. red 1; unknown cells grey).

    python scripts/terrain_overlay.py OUT.png [--backend geometric|rca] [--model FILE]
        [--scenario scene1_curb_ramp] [--x 9 --y 4.5 --yaw 0.6]
"""

from __future__ import annotations

import argparse
import tempfile

import cv2
import numpy as np

from fixtures import onnx_models as onnx_builder
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.stack.compose import make_core
from shared import messages as m
from shared.config import load_config


def colour(cost: np.ndarray) -> np.ndarray:
    """BGR: green (0) to red (1), grey where unknown."""
    c = np.nan_to_num(cost, nan=-1.0)
    out = np.stack([np.zeros_like(c), 255 * (1 - c), 255 * c], axis=-1)
    out[c < 0] = (90, 90, 90)
    return out.astype(np.uint8)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--backend", default="geometric")
    p.add_argument("--model", help="ONNX model (default for rca: a brightness stand-in)")
    p.add_argument("--scenario", default="scene1_curb_ramp")
    p.add_argument("--x", type=float, default=11.0)
    p.add_argument("--y", type=float, default=3.5)
    p.add_argument("--yaw", type=float, default=0.5)
    args = p.parse_args()
    cfg = load_config(env={})
    scene = scenarios.load(args.scenario).model_copy(update={"start": (args.x, args.y, args.yaw)})
    sim = SimCore(scene, cfg, seed=0)
    points = None
    for _ in range(40):
        points = next((x for x in sim.step() if isinstance(x, m.PointCloud)), points)
    model = args.model
    if args.backend == "rca" and model is None:
        model = onnx_builder.brightness_model(tempfile.mktemp(suffix=".onnx"), gain=4.0)
    core = make_core("terrain", cfg, backend=args.backend, model_path=model)
    assert points is not None, "the sim gave no point cloud in 40 steps"
    core.on_points(points)
    pixels = sim.render_now()
    image_cost, costmap = core.on_image(m.Image.from_array(m.Header(stamp=sim.t_ns), pixels))
    frame = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    overlay = frame.copy()
    for (x0, y0, x1, y1), c in zip(image_cost.boxes, image_cost.cost):
        cv2.rectangle(overlay, (int(x0), int(y0)), (int(x1), int(y1)),
                      tuple(int(v) for v in colour(np.array([c]))[0]), -1)
    frame = cv2.addWeighted(frame, 0.55, overlay, 0.45, 0)
    for (x0, y0, x1, y1), c in zip(image_cost.boxes, image_cost.cost):
        cv2.rectangle(frame, (int(x0), int(y0)), (int(x1), int(y1)), (255, 255, 255), 1)
        cv2.putText(frame, f"{c:.2f}" if np.isfinite(c) else "?", (int(x0) + 8, int(y0) + 30),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2, cv2.LINE_AA)
    # bird's-eye: x forward is up, y left is left: display[i, j] = cost[ny-1-j, nx-1-i]
    grid = np.ascontiguousarray(colour(costmap.cost)[::-1, ::-1].transpose(1, 0, 2))
    grid = cv2.resize(grid, (1024, 1024), interpolation=cv2.INTER_NEAREST)
    cv2.putText(grid, f"{costmap.backend}: 8 m ahead (up) x 8 m across, 0.1 m cells",
                (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.imwrite(args.out, np.hstack([frame, grid]))
    print(args.out)


if __name__ == "__main__":
    main()
