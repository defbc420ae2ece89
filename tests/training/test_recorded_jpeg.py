"""A session the recorder wrote with ``[recorder] jpeg_quality`` trains as the sim's JPEG
sessions do: its frames are the JPEG a camera driver's compressed topic would carry, byte
for byte the sim's own JPEG of the same frames, and the dataset built from it is the one
built from the sim's JPEG session, pair for pair."""

from __future__ import annotations

import numpy as np
import pytest

from learning.patches import DatasetSettings
from services.recorder.config import RecorderSettings
from services.recorder.core import RecorderCore
from services.sim import scenario as scenarios
from services.sim.core import SimCore
from services.stack.compose import make_core
from shared.codec import encode
from shared.config import load_config
from shared.wiring import LockStep
from tests.training.conftest import MINI
from training.dataset import build_session
from training.sessions import load_session

pytestmark = pytest.mark.slow           # two 20 s drives, recorded and built (13 s): make test

SECONDS = 20.0


def test_raw_frames_recorded_as_jpeg_build_the_dataset_of_the_sims_jpeg_session(
        mini_session, tmp_path):
    cfg = load_config(env={})
    recorder = RecorderCore(RecorderSettings(jpeg_quality=90), cfg.vehicle_id, str(tmp_path))
    [path] = [recorder.start({}, now_ns=0)]
    sim = SimCore(scenarios.load(str(MINI)), cfg, seed=3)          # raw rgb8 frames
    loop = LockStep([sim, make_core("estimator", cfg)], sink=lambda key, msg: recorder.record(
        f"rca/{cfg.vehicle_id}/{key}", encode(msg), msg.header.stamp))
    while sim.t_ns < SECONDS * 1e9:
        loop.step(sim)
    recorder.stop()
    assert path is not None and recorder.error is None

    ours, sims = load_session(path), load_session(mini_session)
    assert len(ours.frames) >= 90
    sim_frames = dict(sims.frames)
    for stamp, image in ours.frames:
        assert image.encoding == "jpeg" and image.data == sim_frames[stamp].data

    s = DatasetSettings(bev=False)
    built, full = build_session(ours, s), build_session(sims, s)
    rows = [(r["frame_stamp"], r["window_start"]) for r in full.rows]
    index = {pair: i for i, pair in enumerate(rows)}
    mine = [(r["frame_stamp"], r["window_start"]) for r in built.rows]
    assert len(mine) > 10 and set(mine) <= set(index)      # the first 20 s of its pairs
    np.testing.assert_array_equal(built.patches, full.patches[[index[p] for p in mine]])
    np.testing.assert_array_equal(built.spectra, full.spectra[[index[p] for p in mine]])
