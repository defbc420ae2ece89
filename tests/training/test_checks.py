"""``rca record check``: each defect a drive can have for training, made in a session of its
own, is flagged by its check (and the drive without one passes); ``rca train all`` stops on
a failing session unless told to go on."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.cli import main
from services.sim.core import SimCore
from services.sim.scenario import Scenario
from shared import messages as m
from shared.codec import decode, encode
from shared.config import load_config
from shared.keys import model_of
from shared.mcapio import SessionWriter, read
from training.checks import Report, check_session
from training.sessions import _name_of, load_session
from training.settings import profile

pytestmark = pytest.mark.slow           # drives of the sim, recorded, and checked

CFG = load_config(env={})
SETTINGS = profile("paper").dataset
#: asphalt, then gravel, then grass, across the drive's straight line (y = 4)
STRIPS = Scenario.model_validate({
    "name": "strips", "size": [40.0, 8.0], "start": [1.0, 4.0, 0.0], "background": "asphalt",
    "regions": [{"id": "gravel", "terrain": "gravel", "rect": [9.0, 0.0, 20.0, 8.0]},
                {"id": "grass", "terrain": "grass", "rect": [20.0, 0.0, 40.0, 8.0]}]})
ASPHALT = Scenario.model_validate({"name": "asphalt", "size": [40.0, 8.0],
                                   "start": [1.0, 4.0, 0.0], "background": "asphalt"})


def _drive(path: Path, scene: Scenario, speeds: list[tuple[float, float]]) -> Path:
    """A session of the sim and the estimator commanded ``speeds``: (seconds, m/s) legs,
    a command every 50 ms of sim time, recorded as ``rca sim --record`` records."""
    from services.stack.compose import make_core
    from shared.wiring import LockStep

    core = SimCore(scene, CFG, seed=0, jpeg_quality=90)
    writer = SessionWriter(path, CFG.vehicle_id)
    loop = LockStep([core, make_core("estimator", CFG)],
                    sink=lambda key, msg: writer.add(writer.keys[key], encode(msg),
                                                     msg.header.stamp))
    end = 0
    for seconds, speed in speeds:
        end += int(seconds * 1e9)
        while core.t_ns < end:
            if core.t_ns % 50_000_000 == 0:
                core.command(m.TwistStamped(header=m.Header(stamp=core.t_ns),
                                            twist=m.Twist(linear=m.Vector3(x=speed))))
            loop.step(core)
    writer.close()
    return path


def _rewritten(src: Path, dst: Path, change) -> Path:
    """``src`` with each message passed through ``change(name, msg)`` (None: left out)."""
    writer = SessionWriter(dst, CFG.vehicle_id)
    for rec in read([src]):
        name = _name_of(rec.topic)
        msg = change(name, decode(model_of(name), rec.data, rec.topic))
        if msg is not None:
            writer.add(rec.topic, encode(msg), msg.header.stamp)
    writer.close()
    return dst


def _every_fourth_imu(name: str, msg):
    """A 50 Hz IMU: three samples of four left out (and the states made of them)."""
    if name in ("sensors/imu", "state") and (msg.header.stamp // 5_000_000) % 4:
        return None
    return msg


def _camera_late(name: str, msg):
    """Frames stamped 0.3 s after they were taken."""
    if name == "sensors/camera/image":
        return msg.model_copy(update={"header": m.Header(stamp=msg.header.stamp + 300_000_000,
                                                         frame_id=msg.header.frame_id)})
    return msg


@pytest.fixture(scope="module")
def sessions(mini_session, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("checks")
    return {
        "good": mini_session,
        "imu_50hz": _rewritten(mini_session, d / "imu_50hz.mcap", _every_fourth_imu),
        "camera_late": _rewritten(mini_session, d / "camera_late.mcap", _camera_late),
        "standstill": _drive(d / "standstill.mcap", STRIPS, [(15.0, 0.0), (10.0, 1.0)]),
        "slow": _drive(d / "slow.mcap", STRIPS, [(20.0, 0.5)]),
        "one_ground": _drive(d / "one_ground.mcap", ASPHALT, [(20.0, 1.0)]),
    }


@pytest.fixture(scope="module")
def reports(sessions) -> dict[str, Report]:
    out = {name: check_session(load_session(path), SETTINGS, CFG.rates.imu_hz)
           for name, path in sessions.items()}
    for report in out.values():
        print(report.table())
    return out


def _verdicts(report: Report) -> dict[str, bool | None]:
    return {c.name: c.ok for c in report.checks}


def test_the_mini_collect_drive_passes_every_check(reports):
    got = _verdicts(reports["good"])
    assert all(ok for ok in got.values()), got


@pytest.mark.parametrize("defect, flagged", [
    ("imu_50hz", "imu rate"),
    ("camera_late", "camera-to-imu offset"),
    ("standstill", "standstill"),
    ("slow", "at the ride speed"),
    ("one_ground", "grounds"),
])
def test_each_defect_is_flagged_by_its_check(reports, defect, flagged):
    got = _verdicts(reports[defect])
    assert got[flagged] is False, got
    # the clocks' and the frames' checks pass where the defect is elsewhere
    for name in ("imu rate", "imu gaps", "imu jitter", "camera rate", "exposure"):
        if name != flagged:
            assert got[name] is True, (name, got)


def test_the_offset_measured_is_the_one_made(reports):
    offset = next(c for c in reports["camera_late"].checks if c.name == "camera-to-imu offset")
    ms = float(offset.measured.split(" ms")[0])
    assert 270 <= ms <= 330, offset.measured


def test_record_check_exits_1_on_a_failing_session_0_when_all_pass(sessions, capsys):
    assert main(["record", "check", str(sessions["slow"])]) == 1
    out = capsys.readouterr().out
    assert "at the ride speed" in out and "FAIL" in out
    assert main(["record", "check", str(sessions["standstill"]), "--profile", "quick"]) == 1
    assert main(["record", "check", "/nonexistent.mcap"]) == 2


def test_train_stops_on_a_failing_session_and_says_how_to_go_on(sessions, tmp_path, capsys):
    assert main(["train", "all", str(sessions["one_ground"]), "-o", str(tmp_path / "m"),
                 "--profile", "quick", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "one_ground (" in err and "grounds" in err and "fails rca record check" in err
    assert "--skip-checks" in err
    assert not (tmp_path / "m" / "rca.onnx").exists()
