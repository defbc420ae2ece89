"""``rca train all --profile quick`` on a short recorded session, and what it refuses."""

import importlib.util
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from shared import messages as m
from shared.codec import encode
from shared.config import load_config
from shared.mcapio import SessionWriter
from tests.training.conftest import MINI

pytestmark = pytest.mark.integration   # closed-loop drives and real processes: `make test` only


@pytest.fixture(scope="module")
def trained(mini_session, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("models")
    assert main(["train", "all", str(mini_session), "-o", str(out), "--profile", "quick",
                 "--no-progress"]) == 0
    return out


def test_quick_training_makes_models_the_terrain_service_serves(trained, mini_session):
    from services.terrain.backends import make_backend
    from services.terrain.config import TerrainSettings
    from services.terrain.core import TerrainCore
    from shared.camera import PinholeCamera
    from training.sessions import load_session

    ts = TerrainSettings()
    frames = load_session(mini_session)
    cam = PinholeCamera.from_settings(load_config(env={}).camera)
    for name, kind in (("rca", "rca"), ("semantic", "semantic"), ("semantic-comfort", "semantic")):
        backend = make_backend(name, ts, str(trained / f"{name}.onnx"))
        core = TerrainCore(ts, cam, backend)
        image_cost, costmap = core.on_image(frames.frames[-1][1])
        assert np.all((image_cost.cost >= 0) & (image_cost.cost <= 1))
        assert np.isfinite(costmap.cost).sum() > 1000
        meta = backend.model.metadata
        assert meta["rca.kind"] == kind and len(meta["rca.data_digest"]) == 64
        if kind == "rca":     # confidence per patch, calibrated on the held-out patches
            fam = json.loads(meta["rca.confidence"])
            assert image_cost.confidence is not None and costmap.confidence is not None
            assert np.all((image_cost.confidence >= 0) & (image_cost.confidence <= 1))
            assert fam["d95"] > 0 and abs(fam["test_below_half"] - 0.05) < 0.01
    report = (trained / "report.md").read_text()
    for part in ("clustering NMI", "spectrum MSE", "| semantic accuracy", "rca.onnx",
                 "semantic-comfort accuracy", "class costs (human assessment)",
                 "RCA's confidence (familiarity",
                 "report/features.png"):
        assert part in report
    drops = json.loads((trained / "work" / "dataset" / "dataset.json").read_text())["dropped"]
    assert f"{drops['outside_speed_band']} off the ride speed (1 m/s ± 25%)" in report
    assert (trained / "report" / "features.png").stat().st_size > 1000
    # the training labels as a model: the same class for the windows, the same cost
    agreement = re.search(r"rca-labels\.onnx .*the same class for ([0-9.]+) %", report)
    assert agreement and float(agreement.group(1)) >= 99.9, report


def test_training_is_deterministic_and_resumes(trained, mini_session, tmp_path):
    """A fresh run gives the same models bit for bit; a run in the same work folder reuses
    every step."""
    import onnxruntime as ort

    fresh, again = tmp_path / "fresh", tmp_path / "again"
    assert main(["train", "all", str(mini_session), "-o", str(fresh), "--profile", "quick",
                 "--no-progress"]) == 0
    assert main(["train", "all", str(mini_session), "-o", str(again), "--profile", "quick",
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
    ("corrupt", "corrupt.mcap: not an MCAP file"),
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


def test_a_parallel_dataset_build_has_the_serial_bytes(mini_session, tmp_path):
    """``rca dataset build --jobs 2``: one process per session, the same dataset."""
    import shutil

    other = tmp_path / "mini_b.mcap"
    shutil.copy(mini_session, other)
    paths = [str(mini_session), str(other)]
    assert main(["dataset", "build", *paths, "-o", str(tmp_path / "serial"),
                 "--profile", "quick"]) == 0
    assert main(["dataset", "build", *paths, "-o", str(tmp_path / "parallel"),
                 "--profile", "quick", "--jobs", "2"]) == 0
    built = ["parallel"]
    if importlib.util.find_spec("distributed"):     # the cluster extra: one session a worker
        assert main(["dataset", "build", *paths, "-o", str(tmp_path / "cluster"),
                     "--profile", "quick", "--jobs", "2", "--cluster", "local"]) == 0
        built.append("cluster")
    for name in ("patches.npy", "spectra.npy", "samples.csv", "dataset.json"):
        for other in built:
            assert (tmp_path / "serial" / name).read_bytes() == \
                (tmp_path / other / name).read_bytes(), (other, name)


def test_two_processes_with_ddp_train_what_one_process_does(trained, tmp_path):
    """``torchrun --nproc-per-node 2`` (gloo on the CPU) trains the cost model on the quick
    profile to what one process trains: every step of both sees the same batches and flips,
    each process half of each batch, and DDP averages the gradients.  Not to float rounding:
    the nets' batch norms take each half's statistics (SyncBatchNorm needs CUDA), so the two
    drift apart a little over the epochs: held-out MAE 0.003 apart on the mini drive's
    dataset before windows off the ride speed were dropped, 0.025 after."""
    import os
    import shutil
    import subprocess
    import sys

    import torch

    from learning.nets import CostNet

    work = tmp_path / "work"
    shutil.copytree(trained / "work", work)          # the dataset, clusters and costs
    for name in ("cost_model.pt", "cost_model.ckpt"):
        (work / name).unlink(missing_ok=True)
    out = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
         "-m", "services.cli", "train", "model", "--data", str(work / "dataset"), "--work",
         str(work), "--profile", "quick", "--no-progress"],
        capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert "process 1 of 2 (gloo)" in out.stderr
    one = torch.load(trained / "work" / "cost_model.pt", weights_only=False)
    two = torch.load(work / "cost_model.pt", weights_only=False)
    nets = []
    for state in (one, two):
        net = CostNet(len(state["net"]["spectrum.2.bias"]))
        net.load_state_dict(state["net"])
        nets.append(net.eval())
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(64, 3, 32, 32)).astype(np.float32))
    with torch.no_grad():
        a, b = nets[0](x)[1], nets[1](x)[1]
    print("ddp vs one process: max |cost| difference", float((a - b).abs().max()),
          "cost MAE", one["metrics"]["cost_mae"], two["metrics"]["cost_mae"])
    assert float((a - b).abs().max()) < 0.02
    assert abs(one["metrics"]["cost_mae"] - two["metrics"]["cost_mae"]) < 0.04
    assert [h["epoch"] for h in two["history"]] == [h["epoch"] for h in one["history"]]
