"""Cobbles and mulch are the grounds the stack has never seen: no training drive has them and
the shipped models were not trained on them."""

from __future__ import annotations

import json
from pathlib import Path

import onnxruntime as ort
import pytest

from services.sim import scenario as scenarios
from services.sim.terrain import CLASSES, UNSEEN

MODELS = Path(__file__).resolve().parents[3] / "models"


def test_the_unseen_grounds_are_grounds_of_the_world():
    assert set(UNSEEN) == {"cobbles", "mulch"} and set(UNSEEN) <= set(CLASSES)


def test_no_training_drive_has_them():
    collect = scenarios.load("collect")
    grounds = {collect.background} | {r.terrain for r in collect.regions}
    assert not grounds & set(UNSEEN), grounds
    assert "concrete" in grounds and "asphalt" in grounds


@pytest.mark.parametrize("name", ["rca", "semantic", "semantic-comfort"])
def test_the_shipped_models_were_not_trained_on_them(name):
    meta = ort.InferenceSession(str(MODELS / f"{name}.onnx"),
                                providers=["CPUExecutionProvider"]).get_modelmeta()
    grounds = json.loads(meta.custom_metadata_map["rca.grounds"])
    assert "asphalt" in grounds and not set(grounds) & set(UNSEEN), grounds
    assert not any(g in json.dumps(meta.custom_metadata_map) for g in UNSEEN)
