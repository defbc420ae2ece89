from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from shared.camera import PinholeCamera
from shared.config import load_config

MODELS = Path(__file__).resolve().parents[3] / "models"
CFG = load_config(env={})
CAM = PinholeCamera.from_settings(CFG.camera)


@pytest.fixture
def models(tmp_path) -> Path:
    """A models folder of the shipped model and labels, for the learner to write into."""
    for name in ("rca.onnx", "rca-labels.onnx"):
        shutil.copyfile(MODELS / name, tmp_path / name)
    return tmp_path
