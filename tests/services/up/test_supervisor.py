"""The supervisor and the status monitor, without the stack."""

import subprocess
import sys

import numpy as np

from services.up.monitor import StackMonitor
from services.up.supervisor import Spec, Supervisor
from shared import messages as m
from tests.conftest import read_until, wait_until


def test_a_crashing_child_is_restarted_up_to_the_limit():
    events = []
    sup = Supervisor([Spec("crasher", [sys.executable, "-c", "raise SystemExit(3)"]),
                      Spec("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])],
                     max_restarts=2, log=events.append)
    sup.start()
    try:
        assert wait_until(lambda: bool(sup.poll() or True) and sup.children["crasher"].gave_up,
                          10)
        assert sup.children["crasher"].restarts == 2
        assert sup.children["crasher"].exits == [3, 3, 3]
        assert any("giving up" in e for e in events)
        assert sup.running("sleeper")
    finally:
        codes = sup.stop(timeout=5)
    assert codes["sleeper"] == -15 and not sup.running("sleeper")    # SIGTERM, not a kill
    assert sup.poll() == []                                          # no restarts once stopping


def test_a_child_that_ignores_sigterm_is_killed():
    sup = Supervisor([Spec("stubborn", [sys.executable, "-c",
                                        "import signal, time\n"
                                        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                                        "print('ready', flush=True)\n"
                                        "time.sleep(60)"])], log=lambda e: None,
                     stdout=subprocess.PIPE, text=True)
    sup.start()
    read_until(sup.children["stubborn"].proc.stdout, "ready")   # SIGTERM is ignored from now
    codes = sup.stop(timeout=0.5)
    assert codes["stubborn"] == -9


def _stats(service, stamp, rate):
    return m.Stats(header=m.Header(stamp=stamp), service=service, interval_s=1.0,
                   keys={"terrain/costmap": m.KeyStats(rate_hz=rate)}, latency_p99_ms=12.0)


def test_the_status_line_and_summary_say_what_runs():
    mon = StackMonitor(services=("terrain", "planner"))
    mon.on(_stats("terrain", 5_000_000_000, 5.0))
    mon.on(m.Costmap(header=m.Header(stamp=5_000_000_000), resolution=0.1,
                                        origin_x=0, origin_y=0, cost=np.full((1, 1), 0.5, np.float32), backend="rca",
                                        model_id="rca.onnx@x"))
    mon.on(m.GroundTruth(header=m.Header(stamp=5_100_000_000),
                                             pose=m.Pose(position=m.Vector3(x=1, y=1),
                                                         orientation=m.Quaternion(w=1)),
                                             terrain_class="asphalt", region="r"))
    line = mon.line(goal=(4.0, 5.0))
    assert "terrain up 5 Hz" in line and "planner DOWN" in line
    assert "terrain rca p99 12 ms" in line and "goal 5.0 m" in line
    assert mon.line(alive={"planner"}).count("DOWN") == 1           # liveliness wins
    assert mon.summary(True, 12.5)[0] == "goal reached after 12.5 s of sim time"


def test_the_status_line_says_what_the_recorders_disk_holds_and_why_it_stopped():
    mon = StackMonitor(services=("recorder",))

    def recorder(**counters) -> m.Stats:
        return m.Stats(header=m.Header(stamp=10**9), service="recorder", interval_s=1.0,
                       keys={}, counters={"disk_floor_mb": 1000, **counters})
    mon.on(recorder(recording=1, disk_free_mb=40_200, minutes_left=170))
    assert "recorder up (40.2 GB free, 2.8 h left)" in mon.line(alive={"recorder"})
    mon.on(recorder(recording=0, disk_free_mb=990, stopped_at_floor=1))
    assert "recorder up (recording stopped: disk below 1 GB)" in mon.line(alive={"recorder"})


def _service_stats(service: str, stamp_s: float, key: str, rate: float) -> m.Stats:
    return m.Stats(header=m.Header(stamp=int(stamp_s * 1e9)), service=service, interval_s=1.0,
                   keys={key: m.KeyStats(rate_hz=rate)})


def test_health_is_degraded_when_the_main_output_slows_or_inputs_stop_advancing():
    mon = StackMonitor()
    alive = {"sim", "estimator", "planner"}       # their liveliness tokens are up
    mon.on(_service_stats("estimator", 10.0, "state", 200.0))
    mon.on(_service_stats("planner", 10.0, "cmd_vel", 20.0))
    assert mon.health("estimator", alive) == "up" and mon.health("planner", alive) == "up"
    # the estimator stalls: the planner still answers, its cmd_vel at 0 Hz, its inputs old
    mon.on(_service_stats("sim", 14.0, "sensors/imu", 200.0))
    mon.on(_service_stats("planner", 14.0, "cmd_vel", 0.0))
    mon.on(_service_stats("estimator", 12.0, "state", 200.0))
    assert mon.health("planner", alive) == "DEGRADED (cmd_vel 0 Hz of 20)"
    assert mon.health("estimator", alive) == "up"           # 2 s behind: within LAG_S
    mon.on(_service_stats("sim", 16.0, "sensors/imu", 200.0))
    mon.on(_service_stats("estimator", 12.5, "state", 200.0))
    assert mon.health("estimator", alive) == "DEGRADED (inputs 4 s behind)"
    assert mon.health("terrain", alive) == "DOWN"
    assert "planner DEGRADED (cmd_vel 0 Hz of 20)" in mon.line(alive)


def test_a_service_that_has_seen_no_sensor_time_is_waiting_not_slow():
    """At start the terrain service is alive before the first image: 0 Hz of costmaps is
    no fault yet.  Once it has inputs, a main output below half its rate is.  No backend is
    shown before the first costmap."""
    mon = StackMonitor(services=("terrain",))
    alive = {"terrain"}
    mon.on(m.Stats(header=m.Header(stamp=0), service="terrain", interval_s=1.0,
                   keys={"terrain/costmap": m.KeyStats(rate_hz=0.0)}))
    assert mon.health("terrain", alive) == "up"
    assert mon.line(alive) == "t    0.0 s | terrain up"
    mon.on(_stats("terrain", 5_000_000_000, 0.0))
    assert mon.health("terrain", alive) == "DEGRADED (terrain/costmap 0 Hz of 5)"


def _status(stamp_s: float, state: str, reason: str = "") -> m.PlannerStatus:
    return m.PlannerStatus(header=m.Header(stamp=int(stamp_s * 1e9)), state=state, reason=reason)


def test_a_stop_lasts_as_its_stamps_say_and_never_across_a_clock_that_started_over():
    """The planner stops for a stale state at 10.0 s and is still stopped at 10.5 s when its
    clock starts over (a restart): the stop ends at 0.5 s, the new clock's stop is its own,
    and no duration is negative (a 10-minute tour once summed to -0.99 s)."""
    mon = StackMonitor()
    for status in (_status(9.0, "driving"), _status(10.0, "stopped", "state stale"),
                   _status(10.5, "stopped", "state stale"),
                   _status(0.2, "stopped", "state stale"),      # the clock started over
                   _status(1.0, "driving"), _status(2.0, "stopped", "costmap stale"),
                   _status(2.25, "driving")):
        mon.on(status)
    assert [(r, round(d, 2)) for r, _, d in mon.stops] == [
        ("state stale", 0.5), ("state stale", 0.8), ("costmap stale", 0.25)]
    assert "stops: state stale 2x 1.30 s; costmap stale 1x 0.25 s" in mon.summary(True, 3.0)
    hint = "3 stops for stale data at --speed 2: the stack most likely fell behind the sim"
    assert any(line.startswith(hint) for line in mon.summary(True, 3.0, sim_speed=2.0))
    for speed in (1.0, None):                      # real time, or no sim: no guess at why
        assert not any("fell behind" in line for line in mon.summary(True, 3.0, speed))


def test_waits_before_the_first_drive_are_the_stack_starting_not_stops():
    """``make demo``: the planner waits for the base's estop state and the first costmap
    before it drives; that is the start, listed on its own.  After the first drive every
    stop is one, a restarted planner's waits too."""
    mon = StackMonitor()
    for status in (_status(0.0, "stopped", "estop state unknown"),
                   _status(0.1, "stopped", "costmap stale"), _status(0.3, "driving"),
                   _status(5.0, "stopped", "costmap stale"), _status(5.2, "driving"),
                   _status(0.0, "stopped", "estop state unknown"),   # the planner restarted
                   _status(0.4, "driving")):
        mon.on(status)
    assert [(r, round(d, 2)) for r, _, d in mon.starting] == [
        ("estop state unknown", 0.1), ("costmap stale", 0.2)]
    assert [(r, round(d, 2)) for r, _, d in mon.stops] == [
        ("costmap stale", 0.2), ("estop state unknown", 0.4)]
    lines = mon.summary(True, 6.0)
    assert "before the first drive: estop state unknown 1x 0.10 s; costmap stale 1x 0.20 s" \
        in lines
    assert "stops: costmap stale 1x 0.20 s; estop state unknown 1x 0.40 s" in lines


def test_a_status_a_little_out_of_order_is_skipped_not_taken_for_a_new_clock():
    """A stop for a stale state is stamped with the costmap that showed it (12.6 s), ahead
    of the states the next cycles are stamped with (12.405 s, ...): a make demo run once
    listed it as "state stale 1x 0.00 s".  The stop lasts until the first status past it."""
    mon = StackMonitor()
    for status in (_status(12.305, "driving"), _status(12.355, "driving"),
                   _status(12.6, "stopped", "state stale"), _status(12.405, "driving"),
                   _status(12.455, "driving"), _status(12.605, "driving"),
                   _status(12.655, "driving")):
        mon.on(status)
    assert [(r, round(d, 3)) for r, _, d in mon.stops] == [("state stale", 0.005)]


def test_rca_up_refuses_a_router_it_did_not_start_unless_told_to_use_it(monkeypatch, capsys):
    import services.up.__main__ as up
    from services.cli import main
    monkeypatch.setattr(up, "listening", lambda endpoint: True)   # someone else's router
    assert main(["up", "--duration", "1"]) == 2
    assert "a router this run did not start listens on tcp/127.0.0.1:7447; to use it, say " \
        "so: --router tcp/127.0.0.1:7447" in capsys.readouterr().err


def test_stats_count_under_their_key_and_a_bad_stamp_cannot_move_the_clock():
    mon = StackMonitor()
    alive = {"planner", "terrain"}
    mon.on(_service_stats("planner", 10.0, "cmd_vel", 20.0), "stats/planner")
    mon.on(m.Costmap(header=m.Header(stamp=10_000_000_000), resolution=0.1, origin_x=0,
                     origin_y=0, cost=np.zeros((1, 1), np.float32), backend="rca"),
           "terrain/costmap")
    # a terrain key that says it is the planner, stamped 1000 s ahead
    mon.on(_service_stats("planner", 1000.0, "cmd_vel", 0.0), "stats/terrain")
    assert mon.stats["planner"].keys["cmd_vel"].rate_hz == 20.0
    assert mon.now == 10_000_000_000
    assert mon.health("planner", alive) == "up"


def test_rca_up_refuses_an_unpaced_sim_before_starting(capsys):
    """``--speed 0`` paces the sim not at all: it outran the real-time stack (costmaps and
    states stale, a wheel on the gravel half the time), so it is refused, saying why."""
    from services.cli import main
    assert main(["up", "--speed", "0", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "rca up: --speed 0: the stack runs in real time" in err and "rca eval" in err


def test_rca_up_secure_checks_every_identity_it_will_start_before_starting(tmp_path, capsys):
    from services.cli import main
    from shared import security
    security.init_certs(tmp_path / "vehicle")                   # no sim certificate
    assert main(["up", "--secure", str(tmp_path / "vehicle"), "--duration", "1"]) == 2
    assert "no certificate and key of 'sim'" in capsys.readouterr().err


def test_rca_up_secure_refuses_a_router_that_is_not_tls(tmp_path, capsys):
    """A ``tcp/`` router on the secure bus: every service connected and none came up, and
    all it said was "services not up after 60 s"; now it is refused before starting."""
    from services.cli import main
    from shared import security
    security.init_certs(tmp_path / "vehicle", sim=True)
    assert main(["up", "--secure", str(tmp_path / "vehicle"), "--router",
                 "tcp/127.0.0.1:17999", "--duration", "1"]) == 2
    assert "--secure links are TLS: the router needs a tls/ endpoint (--router " \
        "tls/127.0.0.1:17999), not tcp/127.0.0.1:17999" in capsys.readouterr().err


def test_the_summary_says_what_the_learner_learnt():
    """``rca up --adapt``: a short drive may pair too few patches for a model; the summary
    says how many it learnt and why no model came (nothing said so before)."""
    mon = StackMonitor()
    mon.on(m.Stats(header=m.Header(stamp=12_000_000_000), service="adapt", interval_s=1.0, keys={},
                   counters={"pairs": 4, "steps": 80, "exports": 0}))
    [line] = [s for s in mon.summary(True, 11.0) if s.startswith("learnt on the vehicle")]
    assert line.startswith("learnt on the vehicle: 4 patches, 0 models (the first comes once")
    mon.on(m.Stats(header=m.Header(stamp=20_000_000_000), service="adapt", interval_s=1.0, keys={},
                   counters={"pairs": 9, "steps": 200, "exports": 2}))
    assert "learnt on the vehicle: 9 patches, 2 models" in mon.summary(True, 11.0)
    assert not any(s.startswith("learnt") for s in StackMonitor().summary(True, 11.0))
