"""Recorder throughput at the vehicle's rates, 1x and 10x, against the bare mcap writer.

The stream: IMU 200 Hz, camera 5 Hz 1280x1024 (a rendered sim frame, raw and
JPEG), odometry 50 Hz, points 10 Hz, costmaps 5 Hz, for ``--seconds`` of sensor
time, fed to ``RecorderNode`` the way its dispatcher thread does (the bus itself
is measured by bench/bus.py).  The baseline writes the same bytes with a bare
``mcap`` writer (same compression) in the same process.

    python -m bench.recorder [--seconds 20]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from services.recorder.node import RecorderNode
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from shared import messages as m
from shared.bus import Bus
from shared.codec import encode
from shared.config import load_config


def stream(seconds: float, image: np.ndarray):
    """(sensor time ns, key name, payload) in time order."""
    h = lambda t, f="base_link": m.Header(stamp=t, frame_id=f)  # noqa: E731
    raw = m.Image.from_array(h(0, "camera_optical"), image)
    jpeg = m.Image.from_array(h(0, "camera_optical"), image, jpeg_quality=90)
    pts = m.PointCloud(header=h(0), points=np.random.default_rng(0).normal(
        size=(3500, 3)).astype(np.float32))
    grid = m.Costmap(header=h(0), resolution=0.1, origin_x=0, origin_y=-4,
                     cost=np.random.default_rng(1).random((80, 80), np.float32), backend="rca")
    rates = [("sensors/imu", 200, m.Imu(header=h(0), angular_velocity=m.Vector3(x=0.01),
                                        linear_acceleration=m.Vector3(z=9.8))),
             ("odom", 50, m.Odometry(header=h(0, "odom"), pose=m.Pose())),
             ("sensors/camera/image", 5, raw), ("sensors/camera/image_jpeg", 5, jpeg),
             ("sensors/points", 10, pts), ("terrain/costmap", 5, grid)]
    out = []
    for name, hz, msg in rates:
        for i in range(int(seconds * hz)):
            t = int(i * 1e9 / hz)
            msg.header.stamp = t
            key = "sensors/camera/image" if name.endswith("_jpeg") else name
            out.append((t, key, encode(msg)))
    out.sort(key=lambda x: x[0])
    return out


def bare(items, path: Path) -> float:
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8 << 20, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        chans = {}
        for t, key, payload in items:
            if key not in chans:
                chans[key] = w.register_channel(key, "msgpack", sid)
            w.add_message(chans[key], log_time=t, data=payload, publish_time=t)
        w.finish()
    return time.perf_counter() - t0


def recorded(items, out_dir: Path, speed: float | None, queue_mb: float = 256):
    cfg = load_config(env={})
    cfg.zenoh.mode, cfg.zenoh.connect, cfg.zenoh.listen = "peer", [], []
    cfg.sections["recorder"] = {"queue_mb": queue_mb}
    with Bus(cfg, "bench-recorder", stats=False) as bus:
        node = RecorderNode(bus, cfg, str(out_dir))
        node._start()
        prefix = bus.keys.prefix + "/"
        t0 = time.perf_counter()
        for t, key, payload in items:
            if speed:
                delay = t * 1e-9 / speed - (time.perf_counter() - t0)
                if delay > 0:
                    time.sleep(delay)
            node._on_sample(prefix + key, payload)
        node._stop_session()
        wall = time.perf_counter() - t0
        drops = sum(node.drops.values())
        node.close()
    return wall, drops


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    core = SimCore(scenarios.load("scene5_gravel"), load_config(env={}), seed=0)
    items = stream(args.seconds, core.render_now())
    total = sum(len(p) for _, _, p in items) / 1e6
    tmp = Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    try:
        base = bare(items, tmp / "bare.mcap")
        print(f"bench/recorder: {args.seconds:g} s of vehicle data, {len(items)} messages, "
              f"{total:.0f} MB")
        print(f"  bare mcap writer:     {total / base:7.1f} MB/s")
        for label, speed in [("1x real time", 1.0), ("10x real time", 10.0),
                             ("as fast as it goes", None)]:
            # as fast as it goes: a queue that holds everything, to measure the writer alone
            queue_mb = 256 if speed else 2 * total
            wall, drops = recorded(items, tmp / label.replace(" ", "_"), speed, queue_mb)
            rate = total / wall
            extra = f", {rate / (total / base):.2f} of the bare writer" if speed is None else ""
            offered = f"{total * speed / args.seconds:6.1f} MB/s" if speed else "all at once"
            print(f"  recorder {label:<19} {rate:7.1f} MB/s (offered {offered}), "
                  f"drops {drops}{extra}")
        print("  targets: no drops at 10x; at least 0.8 of the bare writer's throughput")
    finally:
        shutil.rmtree(tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
