"""The shipped RCA model's confidence on the simulator's grounds: ground no training drive
has (cobbles, mulch) is less familiar than the grounds it was trained on."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared.config import load_config

pytestmark = pytest.mark.slow
MODEL = Path(__file__).resolve().parents[2] / "models" / "rca.onnx"


def test_the_shipped_model_knows_the_setts_are_new_to_it():
    pytest.importorskip("sklearn")
    from training.confidence import measure

    out = measure(load_config(env={}), str(MODEL), frames=3)
    grounds = out["grounds"]
    assert out["auroc"] >= 0.85, out["auroc"]          # 1 - confidence: unseen vs trained
    assert out["mean_confidence_unseen"] < out["mean_confidence_trained"] - 0.3
    assert grounds["cobbles (10 cm setts)"]["below_half"] >= 0.9
    assert grounds["asphalt"]["confidence"] >= 0.8 and grounds["asphalt"]["below_half"] == 0
