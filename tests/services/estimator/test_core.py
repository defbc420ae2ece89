"""The estimator core on synthetic rides: state, bias, gravity, spectra, comfort, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from fixtures.ride import Ride
from services.estimator.config import EstimatorSettings
from services.estimator.core import EstimatorCore
from shared import geometry
from shared import messages as m
from shared.codec import encode
from shared.config import ConfigError, load_config
from shared.spectra import frequencies, windows_from_states


def run(core: EstimatorCore, messages) -> list[m.Message]:
    out = []
    for msg in messages:
        out += core.on_imu(msg) if isinstance(msg, m.Imu) else core.on_odom(msg)
    return out


def of(out, model):
    return [x for x in out if isinstance(x, model)]


def test_state_at_imu_rate_with_interpolated_pose():
    ride = Ride(seconds=4.0, speed=1.2)
    out = run(EstimatorCore(), ride.messages())
    states = of(out, m.VehicleState)
    imu = ride.imu()
    assert len(states) == len(imu)            # every sample, none lost to waiting
    assert [s.header.stamp for s in states] == [i.header.stamp for i in imu]
    for s in states[::37]:
        t = (s.header.stamp - ride.start_ns) * 1e-9
        assert s.position.x == pytest.approx(1.2 * t, abs=1e-9)   # lerp between 50 Hz poses
        assert s.orientation_source == "odometry"


def test_gravity_removed_on_a_tilted_standing_vehicle():
    ride = Ride(seconds=3.0, speed=0.0, roll=0.15, pitch=-0.25, vib_amp=0.0, roll_amp=0.0)
    states = of(run(EstimatorCore(), ride.messages()), m.VehicleState)
    acc = np.array([s.linear_acceleration.as_array() for s in states])
    assert np.abs(acc).max() < 1e-9
    # the same without odometry: the filter finds the tilt from gravity alone
    imu_only = of(run(EstimatorCore(), ride.imu()), m.VehicleState)
    assert all(s.orientation_source == "imu_filter" for s in imu_only)
    acc = np.array([s.linear_acceleration.as_array() for s in imu_only[50:]])
    assert np.abs(acc).max() < 1e-6


def test_gyro_bias_is_learned_while_standing_still():
    bias = (0.004, -0.003, 0.002)
    ride = Ride(seconds=3.0, speed=0.0, vib_amp=0.0, roll_amp=0.0, gyro_bias=bias,
                gyro_noise=0.001, accel_noise=0.005)
    core = EstimatorCore()
    states = of(run(core, ride.messages()), m.VehicleState)
    assert core.gyro_bias == pytest.approx(bias, abs=5e-4)
    late = np.array([s.angular_velocity.as_array() for s in states[-100:]])
    assert np.abs(late.mean(axis=0)).max() < 5e-4


def test_bias_is_not_learned_while_driving():
    ride = Ride(seconds=3.0, speed=1.0, vib_amp=0.0, roll_amp=0.0, gyro_bias=(0.01, 0, 0))
    core = EstimatorCore()
    run(core, ride.messages())
    assert core.counters["bias_updates"] == 0


def test_spectra_peak_at_the_vibration_and_carry_where_the_vehicle_was():
    ride = Ride(seconds=6.0, speed=1.0, vib_amp=0.8, vib_hz=frequencies(200.0)[16],
                roll_amp=0.05, roll_hz=frequencies(200.0)[4])
    spectra = of(run(EstimatorCore(), ride.messages()), m.Spectrum)
    assert len(spectra) == (1200 - 256) // 128 + 1
    s = spectra[2]
    amp = s.amplitudes.reshape(3, 129)
    assert s.axes == ["roll_rate", "pitch_rate", "accel_z"] and s.window == 256
    assert np.argmax(amp[2]) == 16 and amp[2, 16] == pytest.approx(0.8, rel=1e-3)
    assert np.argmax(amp[0]) == 4 and amp[0, 4] == pytest.approx(0.05, rel=1e-3)
    assert s.end_stamp - s.start_stamp == 255 * 5_000_000
    assert s.path_length == pytest.approx(255 / 200, rel=1e-6)
    t_mid = ((s.start_stamp + s.end_stamp) / 2 - ride.start_ns) * 1e-9
    assert s.mean_position.x == pytest.approx(t_mid, abs=1e-6)


def test_offline_spectra_from_states_equal_the_live_ones():
    out = run(EstimatorCore(), Ride(seconds=5.0, accel_noise=0.05, gyro_noise=0.01).messages())
    live = of(out, m.Spectrum)
    offline = windows_from_states(of(out, m.VehicleState))
    assert len(offline) == len(live) > 0
    for a, b in zip(live, offline):
        assert a.start_stamp == b.start_stamp
        assert np.abs(a.amplitudes - b.amplitudes).max() <= 1e-6


def test_comfort_every_half_second_and_rougher_is_worse():
    smooth = of(run(EstimatorCore(), Ride(seconds=4.0, vib_amp=0.1).messages()), m.Comfort)
    rough = of(run(EstimatorCore(), Ride(seconds=4.0, vib_amp=1.0).messages()), m.Comfort)
    assert len(smooth) == 7   # 0.5 s apart, after the first sample
    assert rough[-1].window.z > 5 * smooth[-1].window.z > 0
    assert rough[-1].session.z >= rough[-1].window.z
    assert rough[-1].window.roll > 0 and rough[-1].window.pitch == pytest.approx(0, abs=1e-9)


def test_odometry_that_stops_falls_back_to_the_filter_and_recovers():
    ride = Ride(seconds=6.0)
    msgs = [x for x in ride.messages() if not (isinstance(x, m.Odometry) and
                                                2.0e9 < x.header.stamp - ride.start_ns < 4.0e9)]
    core = EstimatorCore()
    states = of(run(core, msgs), m.VehicleState)
    assert len(states) == 1200
    source = {s.header.stamp: s.orientation_source for s in states}
    t = lambda sec: ride.start_ns + int(sec * 1e9)  # noqa: E731
    assert source[t(1.0)] == "odometry" and source[t(3.0)] == "imu_filter"
    assert source[t(5.0)] == "odometry"
    assert core.counters["states_from_filter"] > 250
    held = [s for s in states if s.orientation_source == "imu_filter"]
    assert all(abs(s.position.x - held[0].position.x) < 1e-12 for s in held)


def test_bad_imu_input_is_dropped_and_counted():
    imu = Ride(seconds=2.0).imu()
    core = EstimatorCore()
    nan = m.Imu.model_construct(header=imu[10].header.model_copy(update={"stamp": 1}),
                                angular_velocity=m.Vector3.model_construct(x=float("nan"), y=0, z=0),
                                linear_acceleration=m.Vector3())
    stream = imu[:20] + [imu[5], imu[19], nan] + imu[20:]
    states = of(run(core, stream), m.VehicleState)
    assert len(states) == len(imu)
    assert core.counters["imu_out_of_order"] == 2 and core.counters["imu_dropped_nonfinite"] == 1


def test_a_gap_restarts_the_window_and_no_spectrum_spans_it():
    imu = Ride(seconds=6.0).imu()
    gapped = imu[:500] + imu[503:]           # 4 periods without data
    core = EstimatorCore()
    spectra = of(run(core, gapped), m.Spectrum)
    gap_from, gap_to = imu[499].header.stamp, imu[503].header.stamp
    assert core.counters["spectrum_gaps"] == 1
    assert spectra and all(s.end_stamp <= gap_from or s.start_stamp >= gap_to for s in spectra)


def test_a_changed_imu_rate_is_refused():
    ride = Ride(seconds=6.0, imu_hz=100.0)
    core = EstimatorCore(imu_rate_hz=200.0)
    out = run(core, ride.imu())
    assert of(out, m.Spectrum) == [] and core.counters["rate_mismatches"] == 599
    assert len(of(out, m.VehicleState)) == 600   # the state still flows


def test_config_section_is_validated(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text("[estimator]\nstride = 300\n")
    with pytest.raises(ConfigError, match="stride must not exceed window"):
        load_config(p, env={}).section("estimator", EstimatorSettings, env={})
    p.write_text("[estimator.weights.heave]\nw_a = 1\n")
    with pytest.raises(ConfigError, match="unknown axes"):
        load_config(p, env={}).section("estimator", EstimatorSettings, env={})


def test_yaw_follows_odometry_slerp():
    ride = Ride(seconds=1.0)
    odom = ride.odom()
    for i, o in enumerate(odom):  # turn at 0.5 rad/s
        o.pose.orientation = m.Quaternion.from_array(geometry.rpy_to_quat(0, 0, 0.5 * i / 50))
    msgs = sorted(odom + ride.imu(), key=lambda x: (x.header.stamp, isinstance(x, m.Imu)))
    states = of(run(EstimatorCore(), msgs), m.VehicleState)
    for s in states[::13]:
        t = (s.header.stamp - ride.start_ns) * 1e-9
        assert geometry.yaw_of(s.orientation.as_array()) == pytest.approx(0.5 * t, abs=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_order_of_imu_against_odometry_does_not_change_the_result(seed):
    """The bus keeps the order within a key, not across keys: any skew within the odometry
    timeout, either way, gives the same states and spectra as stamp order."""
    msgs = Ride(seconds=4.0, accel_noise=0.05, gyro_noise=0.005).messages()
    rng = np.random.default_rng(seed)
    keyed, last_odom = [], -1e9
    for i, msg in enumerate(msgs):   # odometry up to 0.3 s late or 0.1 s early, in its own order
        at = float(i)
        if isinstance(msg, m.Odometry):
            at = last_odom = max(last_odom + 1e-3, i + rng.uniform(-20, 60))
        keyed.append((at, i, msg))
    skewed = [msg for _, _, msg in sorted(keyed, key=lambda x: (x[0], x[1]))]
    in_order = run(EstimatorCore(), msgs)
    shuffled = run(EstimatorCore(), skewed)
    dump = lambda out, t: [encode(x) for x in of(out, t)]  # noqa: E731
    assert dump(shuffled, m.VehicleState) == dump(in_order, m.VehicleState)
    assert dump(shuffled, m.Spectrum) == dump(in_order, m.Spectrum)


def test_one_imu_stamped_an_hour_ahead_does_not_end_the_state():
    """Without the bus's clock gate (offline), one IMU sample 1 h ahead makes every real one
    look old; the estimator starts over instead of waiting an hour."""
    ride = list(Ride(seconds=4.0, speed=1.0).messages())
    half = len(ride) // 2
    core = EstimatorCore()
    run(core, ride[:half])
    bad = next(x for x in ride[:half] if isinstance(x, m.Imu)).model_copy(deep=True)
    bad.header.stamp += 3600 * 10**9
    run(core, [bad])
    later = of(run(core, ride[half:]), m.VehicleState)
    imu_after = [x for x in ride[half:] if isinstance(x, m.Imu)]
    assert core.counters["time_jumps"] == 1
    # state again from the first sample the next odometry covers (50 Hz: 4 samples wait)
    assert core.counters["imu_before_odometry"] <= 4
    assert len(later) >= len(imu_after) - 2 - core.counters["imu_before_odometry"]


def test_a_restart_mid_drive_drops_the_imu_older_than_the_first_odometry():
    """A restarted estimator joins a drive under way: the IMU samples that come before the
    first odometry have no pose, and a state held at the origin for them would jump the
    vehicle 20 m (the planner then found every path blocked)."""
    ride = Ride(seconds=3.0, speed=1.0)
    joined = ride.start_ns + 2_003_000_000        # 2.003 s in: odometry next at 2.02 s
    msgs = [x for x in ride.messages() if x.header.stamp >= joined]
    first_odom = next(x.header.stamp for x in msgs if isinstance(x, m.Odometry))
    early = sum(isinstance(x, m.Imu) and x.header.stamp < first_odom for x in msgs)
    assert early >= 3
    core = EstimatorCore()
    states = of(run(core, msgs), m.VehicleState)
    assert core.counters["imu_before_odometry"] == early
    assert states[0].header.stamp >= first_odom
    for s in states:
        t = (s.header.stamp - ride.start_ns) * 1e-9
        assert s.position.x == pytest.approx(t, abs=1e-9)
        assert s.orientation_source == "odometry"
