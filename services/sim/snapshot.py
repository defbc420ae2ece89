"""``rca sim --snapshot``: a camera frame and a top-down map with regions and the trajectory."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from services.sim.core import SimCore

MAP_PX = 1200   # width of the map picture


def drive_towards_goal(core: SimCore, seconds: float) -> list[tuple[float, float]]:
    """Follow the scenario's route, else head straight for its first goal, for ``seconds``;
    the trajectory it drove (by the run watcher's rule)."""
    import math

    from services.stack.watch import extend_trajectory
    from shared import messages as m

    trail = [(core.x, core.y)]
    for _ in range(int(seconds * 1e9 / core.dt_ns)):
        if not core.scenario.route and core.scenario.goals:
            gx, gy = core.scenario.goals[0]
            err = math.atan2(gy - core.y, gx - core.x) - core.yaw
            err = math.atan2(math.sin(err), math.cos(err))
            far = math.hypot(gx - core.x, gy - core.y) > 0.3
            core.command(m.TwistStamped(header=m.Header(stamp=core.t_ns), twist=m.Twist(
                linear=m.Vector3(x=0.8 * far * max(0.0, math.cos(err))),
                angular=m.Vector3(z=max(-1.0, min(1.0, 1.5 * err))))))
        core.step()
        extend_trajectory(trail, core.x, core.y)
    return trail


def top_down(core: SimCore, trajectories: dict[str, list],
             colours: list | None = None) -> np.ndarray:
    """The map as a BGR picture, x to the right and y up, with region outlines and paths."""
    world = core.world
    scale = MAP_PX / world.size_x
    h = int(world.size_y * scale)
    img = cv2.resize(cv2.cvtColor(world.albedo, cv2.COLOR_RGB2BGR), (MAP_PX, h),
                     interpolation=cv2.INTER_AREA)
    img = np.ascontiguousarray(img[::-1])

    def px(x, y):
        return int(round(x * scale)), int(round(h - y * scale))

    for region in core.scenario.regions:
        pts = np.array([px(x, y) for x, y in region.vertices()], np.int32)
        cv2.polylines(img, [pts], True, (255, 255, 255), 1, cv2.LINE_AA)
        label = f"{region.id} ({region.terrain})"
        cv2.putText(img, label, tuple(pts.min(axis=0) + [4, 14]), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1, cv2.LINE_AA)
    colours = colours or [(0, 0, 255), (255, 160, 0), (0, 200, 255), (255, 0, 255)]
    for (_name, path), colour in zip(trajectories.items(), colours):
        if len(path) > 1:
            cv2.polylines(img, [np.array([px(x, y) for x, y in path], np.int32)], False, colour,
                          2, cv2.LINE_AA)
    sx, sy, _ = core.scenario.start
    cv2.circle(img, px(sx, sy), 6, (255, 80, 0), -1)
    for gx, gy in core.scenario.goals:
        cv2.drawMarker(img, px(gx, gy), (0, 220, 0), cv2.MARKER_STAR, 16, 2)
    return img


def write_snapshot(core: SimCore, out_dir: str, seconds: float = 0.0) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trail = drive_towards_goal(core, seconds)
    name = core.scenario.name
    camera = out / f"{name}_camera.png"
    cv2.imwrite(str(camera), cv2.cvtColor(core.render_now(), cv2.COLOR_RGB2BGR))
    top = out / f"{name}_map.png"
    cv2.imwrite(str(top), top_down(core, {"run": trail}))
    return [camera, top]
