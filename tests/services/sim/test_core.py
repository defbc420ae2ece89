"""The simulator core: feel follows the terrain, curbs stop, seeds repeat, commands are checked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim import scenario as scenarios
from services.sim.core import WALL_HEIGHT, SimCore
from shared import messages as m
from shared.codec import encode
from shared.config import ConfigError, load_config
from shared.spectra import amplitude_spectrum, frequencies

CFG = load_config(env={})


def lanes(*regions, length=40.0, start_y=3.03, route=True, **kw):
    raw = {"name": "test", "size": [length, 6.0], "start": [1.0, start_y, 0.0],
           "regions": [dict(r) for r in regions], **kw}
    if route:
        raw["route"] = [[length - 1.0, start_y]]
    return scenarios.parse(raw)


def drive(core: SimCore, seconds: float, cmd=None) -> list[m.Message]:
    out = []
    for _ in range(int(seconds * 200)):
        if cmd is not None:
            core.command(m.TwistStamped(header=m.Header(stamp=core.t_ns),
                                        twist=m.Twist(linear=m.Vector3(x=cmd[0]),
                                                      angular=m.Vector3(z=cmd[1]))))
        out += core.step()
    return out


def vertical_rms_by_class(out) -> dict[str, float]:
    """RMS of the IMU's vertical specific force minus g, per terrain class under the chair."""
    klass, values = None, {}
    for msg in out:
        if isinstance(msg, m.GroundTruth):
            klass = msg.terrain_class
        elif isinstance(msg, m.Imu) and klass is not None:
            values.setdefault(klass, []).append(msg.linear_acceleration.z - 9.80665)
    return {k: float(np.sqrt(np.mean(np.square(np.asarray(v) - np.mean(v)))))
            for k, v in values.items()}


@pytest.mark.slow
def test_vibration_orders_asphalt_pavers_gravel():
    scene = lanes({"id": "p", "terrain": "pavers", "rect": [13, 0, 25, 6]},
                  {"id": "g", "terrain": "gravel", "rect": [25, 0, 40, 6]})
    out = drive(SimCore(scene, CFG, seed=3, render=False), 38.0)
    rms = vertical_rms_by_class(out)
    assert rms["asphalt"] < rms["pavers"] < rms["gravel"], rms


@pytest.mark.slow
def test_bigger_stones_shake_more():
    scene = lanes({"id": "fine", "terrain": "gravel", "rect": [0, 0, 20, 6], "stone_size": 0.012},
                  {"id": "coarse", "terrain": "gravel", "rect": [20, 0, 40, 6],
                   "stone_size": 0.045})
    out = drive(SimCore(scene, CFG, seed=1, render=False), 38.0)
    region, values = None, {}
    for msg in out:
        if isinstance(msg, m.GroundTruth):
            region = msg.region
        elif isinstance(msg, m.Imu) and region:
            values.setdefault(region, []).append(msg.linear_acceleration.z)
    assert np.std(values["coarse"]) > 1.5 * np.std(values["fine"])


def test_tactile_paving_peaks_at_speed_over_dome_spacing():
    spacing = 0.06
    scene = lanes({"id": "t", "terrain": "tactile", "rect": [0, 0, 40, 6],
                   "dome_spacing": spacing})
    core = SimCore(scene, CFG, seed=2, render=False)
    drive(core, 5.0)                       # reach 1 m/s
    out = drive(core, 1.3)
    az = np.array([x.linear_acceleration.z for x in out if isinstance(x, m.Imu)][:256])
    speed = np.mean([x.twist.linear.x for x in out if isinstance(x, m.Odometry)])
    amp = amplitude_spectrum(np.column_stack([az, az, az])).reshape(3, 129)[2]
    freqs = frequencies(200.0)
    f0 = speed / spacing
    assert speed == pytest.approx(1.0, abs=0.02)
    # a clear peak at speed / spacing ...
    at_f0 = amp[np.abs(freqs - f0) <= freqs[1]].max()
    assert at_f0 > 4 * np.median(amp)
    # ... and the strongest lines are its harmonics (the domes are short bumps, and the front
    # and rear wheels, 8 spacings apart, add their fundamentals in heave)
    for i in np.argsort(amp)[-3:]:
        ratio = freqs[i] / f0
        assert abs(ratio - round(ratio)) * f0 <= 1.5 * freqs[1] and round(ratio) >= 1


@pytest.mark.slow
def test_grass_slows_the_chair():
    fast = CFG.model_copy(update={"sections": {**CFG.sections, "base": {"max_speed": 2.0}}})

    def top_speed(params):
        scene = lanes({"id": "x", "rect": [0, 0, 40, 6], **params}, route=False)
        out = drive(SimCore(scene, fast, seed=0, render=False), 12.0, cmd=(1.5, 0.0))
        return np.mean([x.twist.linear.x for x in out if isinstance(x, m.Odometry)][-100:])

    asphalt = top_speed({"terrain": "asphalt"})
    grass = top_speed({"terrain": "grass", "grass_height": 0.12})
    tall = top_speed({"terrain": "grass", "grass_height": 0.25})
    assert asphalt == pytest.approx(1.5, abs=0.01)
    assert tall < grass < 0.8 * asphalt


@pytest.mark.slow
def test_a_curb_stops_the_chair_and_a_ramp_lets_it_pass():
    curb = {"id": "kerb", "terrain": "curb", "rect": [10, 0, 40, 6], "elevation": 0.12}
    core = SimCore(lanes(curb), CFG, seed=0, render=False)
    out = drive(core, 20.0)
    assert core.x < 10.0 and core.blocked and core.counters["curb_contacts"] >= 1
    truths = [g for g in out if isinstance(g, m.GroundTruth)]
    assert any(g.blocked for g in truths) and truths[-1].curb_contacts >= 1
    ramp = {"id": "ramp", "terrain": "ramp", "rect": [8, 0, 10, 6], "elevation": 0.0,
            "elevation_to": 0.12}
    core = SimCore(lanes(ramp, curb), CFG, seed=0)       # with the camera: it renders on the ramp
    out = drive(core, 20.0)
    assert core.x > 15.0 and core.counters["curb_contacts"] == 0
    assert core.z == pytest.approx(0.12, abs=0.03)


def test_same_seed_same_run():
    scene = scenarios.load("scene2_tactile")

    def run(seed):
        core = SimCore(scene, CFG, seed=seed)
        return [encode(x) for x in drive(core, 1.0, cmd=(0.8, 0.1))]

    a, b = run(5), run(5)
    assert len(a) == len(b) and a == b
    assert run(6) != a


def twist(core: SimCore, v: float, w: float, age: float = 0.0) -> m.TwistStamped:
    return m.TwistStamped.model_construct(
        header=m.Header(stamp=core.t_ns), state_stamp=max(1, core.t_ns - int(age * 1e9)),
        twist=m.Twist.model_construct(linear=m.Vector3.model_construct(x=v, y=0.0, z=0.0),
                                      angular=m.Vector3.model_construct(x=0.0, y=0.0, z=w)))


def test_bad_commands_are_refused_and_counted():
    core = SimCore(lanes(route=False), CFG, seed=0, render=False)
    drive(core, 3.0, cmd=(1.0, 0.0))
    assert core.v == pytest.approx(1.0, abs=0.01)
    for v, w in [(math.nan, 0.0), (math.inf, 0.0), (0.5, math.nan)]:
        core.command(twist(core, v, w))
    assert core.counters["cmd_refused"] == 3
    drive(core, 2.0)
    assert core.v == pytest.approx(0.0, abs=1e-9)       # it slowed to a stop


def test_the_base_clips_commands_to_its_own_limits():
    core = SimCore(lanes(route=False), CFG, seed=0, render=False)
    base = core.base
    for _ in range(600):                                 # 3 s of "drive at 2 m/s"
        core.command(twist(core, 2.0, 0.0))
        core.step()
    assert core.v == pytest.approx(base.max_speed, abs=1e-6)
    assert core.counters["cmd_clipped"] == 600


def test_a_command_from_a_stale_state_brakes_the_base():
    core = SimCore(lanes(route=False), CFG, seed=0, render=False)
    drive(core, 3.0, cmd=(1.0, 0.0))
    v0 = core.v
    core.command(twist(core, 1.0, 0.0, age=core.base.max_command_age + 0.1))
    assert core.counters["cmd_stale"] == 1
    core.step()
    decel = (v0 - core.v) / 0.005
    assert decel >= core.base.brake_decel - 1e-6         # braking at once, at least this hard
    steps = 0
    while core.v > 0 and steps < 1000:
        core.command(twist(core, 1.0, 0.0, age=5.0))     # built from 5 s old state: refused
        core.step()
        steps += 1
    assert core.v == 0.0 and steps * 0.005 <= v0 / core.base.brake_decel + 0.01


def test_the_estop_is_latched_at_the_base_until_released():
    core = SimCore(lanes(route=False), CFG, seed=0, render=False)
    drive(core, 3.0, cmd=(1.0, 0.0))
    core.on_estop(m.EStop(header=m.Header(stamp=core.t_ns), engaged=True))
    drive(core, 2.0, cmd=(1.0, 0.0))                     # commands keep coming: ignored
    assert core.v == 0.0 and core.counters["cmd_in_estop"] == 400
    assert core.estop_state(m.EStopQuery(header=m.Header(stamp=0))).engaged
    engaged_at = core.t_ns - 2_000_000_000
    for stale in (engaged_at - 1, core.t_ns - 1_500_000_000, core.t_ns + 1_500_000_000):
        core.on_estop(m.EStop(header=m.Header(stamp=stale), engaged=False))  # replayed, old,
    drive(core, 1.0, cmd=(1.0, 0.0))                                         # from the future
    assert core.v == 0.0 and core.counters["estop_releases_refused"] == 3
    core.on_estop(m.EStop(header=m.Header(stamp=core.t_ns), engaged=False))
    drive(core, 2.0, cmd=(1.0, 0.0))
    assert core.v > 0.5 and not core.estop_state(m.EStopQuery(header=m.Header(stamp=0))).engaged


def test_no_command_for_half_a_second_stops_it():
    core = SimCore(lanes(route=False), CFG, seed=0, render=False)
    drive(core, 2.0, cmd=(1.0, 0.0))
    v0 = core.v
    drive(core, 0.45)
    assert core.v == pytest.approx(v0)                   # still within the timeout
    drive(core, 2.0)
    assert core.v == 0.0 and core.counters["cmd_timeouts"] == 1


def test_sensor_rates_and_image_size():
    core = SimCore(lanes(), CFG, seed=0)
    out = drive(core, 2.0)
    count = lambda t: sum(isinstance(x, t) for x in out)  # noqa: E731
    assert (count(m.Imu), count(m.Odometry), count(m.PointCloud), count(m.Image)) == \
        (400, 100, 20, 10)
    img = next(x for x in out if isinstance(x, m.Image))
    assert (img.width, img.height, img.encoding) == (1280, 1024, "rgb8")
    pixels = img.to_rgb()
    assert pixels[5].mean(axis=(0,)).argmax() == 2        # sky at the top is blue
    assert pixels[-1].std() > 3                            # textured ground at the bottom
    pts = next(x for x in out if isinstance(x, m.PointCloud)).points
    assert pts.shape[1] == 3 and len(pts) > 1000
    # flat ground, and beyond the world's edges (3 m to either side of the chair) the wall
    ground = np.abs(pts[:, 2]) < 0.1
    wall = np.abs(pts[:, 2] - WALL_HEIGHT) < 0.05
    assert np.all(ground | wall) and ground.sum() > 1000 and wall.any()
    assert np.all(np.abs(pts[wall, 1]) > 2.9)


def test_points_see_the_curb():
    curb = {"id": "kerb", "terrain": "curb", "rect": [4, 0, 40, 6], "elevation": 0.12}
    core = SimCore(lanes(curb, route=False), CFG, seed=0, render=False)
    pts = next(x for x in core.step() + drive(core, 0.2) if isinstance(x, m.PointCloud)).points
    ahead = pts[(pts[:, 0] > 3.5) & (np.abs(pts[:, 1]) < 1)]
    near = pts[(pts[:, 0] < 2.5) & (np.abs(pts[:, 1]) < 1)]
    assert ahead[:, 2].mean() - near[:, 2].mean() == pytest.approx(0.12, abs=0.02)


def test_jpeg_images():
    core = SimCore(lanes(), CFG, seed=0, jpeg_quality=85)
    img = next(x for x in drive(core, 0.3) if isinstance(x, m.Image))
    assert img.encoding == "jpeg" and img.to_rgb().shape == (1024, 1280, 3)
    assert len(img.data) < 1280 * 1024


@pytest.mark.parametrize("change,field", [
    ({"size": [-1, 5]}, "<scenario>"),
    ({"start": [100, 1, 0]}, "outside the world"),
    ({"regions": [{"id": "a", "terrain": "lava", "rect": [0, 0, 1, 1]}]}, "regions.0.terrain"),
    ({"regions": [{"id": "a", "terrain": "grass", "rect": [2, 0, 1, 1]}]}, "regions.0"),
    ({"regions": [{"id": "a", "terrain": "gravel", "rect": [0, 0, 1, 1], "stone_size": 2}]},
     "regions.0.stone_size"),
    ({"regions": [{"id": "a", "terrain": "grass", "rect": [0, 0, 1, 1], "hieght": 2}]},
     "regions.0.hieght"),
])
def test_bad_scenarios_are_refused_with_the_field(change, field):
    raw = {"name": "bad", "size": [10, 5], "start": [1, 1, 0], **change}
    with pytest.raises(ConfigError) as err:
        scenarios.parse(raw, "bad.toml")
    assert field in str(err.value) and "bad.toml" in str(err.value)


@pytest.mark.parametrize("name", ["scene1_curb_ramp", "scene2_tactile", "scene3_grass_shortcut",
                                  "scene4_grass_shortcut_b", "scene5_gravel", "collect"])
def test_shipped_scenarios_load(name):
    scene = scenarios.load(name)
    assert scene.goals or scene.route
    SimCore(scene, CFG, render=False).step()
