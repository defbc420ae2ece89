"""Learning on the vehicle: how soon the learner serves a useful model, what it costs the
CPU, and what it costs the terrain service beside it.

A drive over cobbles (a ground no training drive had) is simulated once, its messages kept.

1. **Time to a useful model**: the learner (``AdaptCore``, one thread, as ``rca adapt``
   runs) takes the drive in sensor order; at each model it exports, the served cost of the
   patches paired after it (held out) against what the wheels felt there.  Printed: the
   sensor time of the first model within 0.1 of the felt cost, and the learner's CPU
   seconds per sensor second (its share of one core at real time).
2. **The terrain service beside it**: ``TerrainCore.on_image`` on the drive's JPEG frames,
   p50/p99, first alone, then with the learner running the drive in a process of its own
   at real time (one thread, at ``[adapt] nice``, as ``rca adapt`` runs), same run.

    python -m bench.adapt [--frames 300]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from shared import messages as m

MODELS = Path(__file__).resolve().parents[1] / "models"


def drive(seconds: float = 60.0) -> list:
    """(key, message) of a drive over cobbles, in publication order."""
    from services.estimator.core import EstimatorCore
    from services.sim.core import SimCore
    from shared.config import load_config
    from shared.wiring import LockStep
    from training.confidence import field

    cfg = load_config(env={})
    sc = field({"terrain": "cobbles"})
    sim = SimCore(sc, cfg, seed=0, jpeg_quality=90)
    out: list = []
    loop = LockStep([sim, EstimatorCore.from_config(cfg)], sink=lambda k, msg: out.append((k, msg)))
    while not sim.route_done and sim.t_ns < seconds * 1e9:
        loop.step(sim)
    return out


def learner(models: Path):
    import torch

    from services.adapt.config import AdaptSettings
    from services.adapt.core import AdaptCore
    from shared.camera import PinholeCamera
    from shared.config import load_config

    torch.set_num_threads(1)
    return AdaptCore(AdaptSettings(export_every_s=5.0, min_pairs=5), models,
                     PinholeCamera.from_settings(load_config(env={}).camera))


def feed(core, key: str, msg) -> m.AdaptedModel | None:
    handler = {"sensors/camera/info": core.on_camera_info, "sensors/camera/image": core.on_image,
               "state": core.on_state, "state/spectrum": core.on_spectrum}.get(key)
    return handler(msg) if handler else None


def time_to_useful(messages: list, models: Path) -> None:
    import torch

    from learning.adapt import HeadAdapter
    from services.terrain.contract import CostHead, load
    from shared.comfort import RIDE_FULL_SCALE

    core = learner(models)
    exported, cpu0 = [], time.process_time()
    for key, msg in messages:
        out = feed(core, key, msg)
        if out is not None:
            exported.append(out)
    cpu = time.process_time() - cpu0
    sensor_s = messages[-1][1].header.stamp / 1e9
    head = load(str(models / "rca.onnx")).head
    assert isinstance(head, CostHead) and head.ride is not None, "rca.onnx has no ride map"
    ride = head.ride

    def served(model: Path, x: np.ndarray) -> float:
        with torch.no_grad():
            raw = HeadAdapter(model).head(torch.from_numpy(x)).numpy()
        return float(np.mean(np.clip(np.interp(raw, *ride) / RIDE_FULL_SCALE, 0, 1)))

    x, y = np.stack(core.adapter.new_x), np.array(core.adapter.new_y)
    print(f"drive: {sensor_s:.0f} s over cobbles, {core.learnt} patches paired, "
          f"{len(exported)} models")
    useful = None
    for am in exported:
        held = slice(am.pairs, None)
        if len(y[held]) < 5:
            continue
        felt = float(np.clip(np.interp(y[held].mean(), *ride) / RIDE_FULL_SCALE, 0, 1))
        cold, warm = served(models / "rca.onnx", x[held]), served(models / am.name, x[held])
        print(f"  model at {am.header.stamp / 1e9:5.1f} s ({am.pairs:3d} patches): held-out "
              f"{len(y[held]):3d}, felt {felt:.3f}, shipped model {cold:.3f}, learnt {warm:.3f}")
        if useful is None and abs(warm - felt) <= 0.1:
            useful = am.header.stamp / 1e9
    print(f"time to a useful model (within 0.1 of the felt cost): "
          f"{'not reached' if useful is None else f'{useful:.1f} s of sensor time'}")
    print(f"learner CPU: {cpu:.1f} s for {sensor_s:.0f} s of sensor time = "
          f"{cpu / sensor_s:.2f} of one core at real time")


def _learn_at_real_time(messages: list, models: str, ready, stop) -> None:
    from services.adapt.config import AdaptSettings
    os.nice(AdaptSettings().nice)                  # as rca adapt runs
    core = learner(Path(models))
    ready.set()
    start = time.monotonic()
    t0 = messages[0][1].header.stamp
    while not stop.is_set():
        for key, msg in messages:
            wait = (msg.header.stamp - t0) / 1e9 - (time.monotonic() - start)
            if wait > 0 and stop.wait(wait):
                return
            feed(core, key, msg)
        start, core = time.monotonic(), learner(Path(models))    # again, from the start


def terrain_beside(messages: list, models: Path, frames: int) -> None:
    from services.stack.compose import make_core
    from shared.config import load_config

    core = make_core("terrain", load_config(env={}), backend="rca",
                     model_path=str(models / "rca.onnx"))
    images = [msg for key, msg in messages if key == "sensors/camera/image"]

    def measure() -> np.ndarray:
        times = []
        for i in range(frames):
            t0 = time.perf_counter()
            core.on_image(images[i % len(images)])
            times.append(time.perf_counter() - t0)
            time.sleep(0.05)      # 5 Hz-ish: the learner gets its turn, as on the vehicle
        return np.array(times) * 1e3

    measure()                    # warm
    alone = measure()
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_learn_at_real_time, args=(messages, str(models), ready, stop))
    proc.start()
    ready.wait(120)
    time.sleep(20.0)             # into the drive: pairs come 15 s after their frame
    beside = measure()
    stop.set()
    proc.join(30)
    for name, t in (("alone", alone), ("with rca adapt", beside)):
        print(f"terrain on_image, {name:15s}: p50 {np.percentile(t, 50):6.1f} ms  "
              f"p99 {np.percentile(t, 99):6.1f} ms")
    print(f"ratio p99 with/alone: {np.percentile(beside, 99) / np.percentile(alone, 99):.2f} "
          f"(target <= 1.2)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    messages = drive()
    with tempfile.TemporaryDirectory() as tmp:
        models = Path(tmp)
        for name in ("rca.onnx", "rca-labels.onnx"):
            shutil.copyfile(MODELS / name, models / name)
        time_to_useful(messages, models)
        terrain_beside(messages, models, args.frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
