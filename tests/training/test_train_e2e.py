"""``rca train all --profile quick`` on a short recorded session, and what it refuses."""

import math
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.recorder.mcapio import SessionWriter
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.sim.offline import record
from shared import messages as m
from shared.codec import encode
from shared.config import load_config

MINI = Path(__file__).parents[1] / "data" / "mini_collect.toml"


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sessions") / "mini.mcap"
    record(SimCore(scenarios.load(str(MINI)), load_config(env={}), seed=3, jpeg_quality=90), path)
    return path


@pytest.fixture(scope="module")
def trained(session, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("models")
    assert main(["train", "all", str(session), "-o", str(out), "--profile", "quick",
                 "--no-progress"]) == 0
    return out


def test_quick_training_makes_models_the_terrain_service_serves(trained, session):
    from services.terrain.backends import make_backend
    from services.terrain.config import TerrainSettings
    from services.terrain.core import TerrainCore
    from shared.camera import PinholeCamera
    from training.sessions import load_session

    ts = TerrainSettings()
    frames = load_session(session)
    cam = PinholeCamera.from_settings(load_config(env={}).camera)
    for kind in ("rca", "semantic"):
        backend = make_backend(kind, ts, str(trained / f"{kind}.onnx"))
        core = TerrainCore(ts, cam, backend)
        image_cost, costmap = core.on_image(frames.frames[-1][1])
        assert np.all((image_cost.cost >= 0) & (image_cost.cost <= 1))
        assert np.isfinite(costmap.cost).sum() > 1000
        meta = backend.model.metadata
        assert meta["rca.kind"] == kind and len(meta["rca.data_digest"]) == 64
    report = (trained / "report.md").read_text()
    for part in ("clustering NMI", "spectrum MSE", "semantic baseline accuracy", "rca.onnx",
                 "report/features.png"):
        assert part in report
    assert (trained / "report" / "features.png").stat().st_size > 1000


def test_training_is_deterministic_and_resumes(trained, session, tmp_path):
    """A fresh run gives the same models bit for bit; a run in the same work folder reuses
    every step."""
    import onnxruntime as ort

    fresh, again = tmp_path / "fresh", tmp_path / "again"
    assert main(["train", "all", str(session), "-o", str(fresh), "--profile", "quick",
                 "--no-progress"]) == 0
    assert main(["train", "all", str(session), "-o", str(again), "--profile", "quick",
                 "--no-progress", "--work", str(trained / "work")]) == 0
    x = np.random.default_rng(0).normal(size=(4, 3, 32, 32)).astype(np.float32)
    want = ort.InferenceSession(str(trained / "rca.onnx")).run(None, {"patches": x})
    for out in (fresh, again):
        got = ort.InferenceSession(str(out / "rca.onnx")).run(None, {"patches": x})
        for a, b in zip(want, got):
            np.testing.assert_array_equal(a, b)


def _write(path: Path, messages) -> Path:
    w = SessionWriter(path, "wheelchair")
    for key, msg in messages:
        w.add(f"rca/wheelchair/{key}", encode(msg), msg.header.stamp)
    w.close()
    return path


def _sim_messages(seconds: float, render: bool = True):
    """(key, message) of a short drive of the sim and the estimator, in lock-step."""
    from services.estimator.core import EstimatorCore
    from shared.wiring import LockStep

    core = SimCore(scenarios.load(str(MINI)), load_config(env={}), seed=0, render=render)
    out: list = []
    loop = LockStep([core, EstimatorCore()], sink=lambda key, msg: out.append((key, msg)))
    while core.t_ns < seconds * 1e9:
        loop.step(core)
    return out


@pytest.mark.parametrize("case, error", [
    ("empty", "no readable messages"),
    ("corrupt", "no readable messages"),
    ("no_images", "no camera images"),
    ("no_imu", "no vehicle state"),
    ("camera_mismatch", "camera_info says"),
])
def test_bad_sessions_are_refused_clearly_and_leave_no_model(case, error, tmp_path, capsys):
    path = tmp_path / f"{case}.mcap"
    if case == "empty":
        path.write_bytes(b"")
    elif case == "corrupt":
        path.write_bytes(np.random.default_rng(0).bytes(50_000))
    else:
        msgs = _sim_messages(3.0, render=case != "no_images")
        if case == "no_imu":
            msgs = [(k, x) for k, x in msgs if k not in ("sensors/imu", "state", "odom")]
        if case == "camera_mismatch":
            msgs = [(k, x.model_copy(update={"width": 640}) if isinstance(x, m.CameraInfo)
                     else x) for k, x in msgs]
        _write(path, msgs)
    out = tmp_path / "models"
    assert main(["train", "all", str(path), "-o", str(out), "--profile", "quick",
                 "--no-progress"]) == 2
    assert error in capsys.readouterr().err
    assert not list(out.glob("*.onnx"))


def test_states_are_estimated_when_only_imu_and_odom_were_recorded(tmp_path):
    from training.sessions import load_session

    msgs = _sim_messages(4.0, render=True)
    with_state = load_session(_write(tmp_path / "a.mcap", msgs))
    without = load_session(_write(tmp_path / "b.mcap", [(k, x) for k, x in msgs
                                                        if k != "state"]))
    assert len(without.state_messages) == pytest.approx(len(with_state.state_messages), abs=5)
    assert math.isclose(without.states.position[-1, 0], with_state.states.position[-1, 0],
                        abs_tol=1e-6)
