"""The shipped ``rca-labels.onnx``: the training labels as a model, for learning on the vehicle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from training.costs import CostTable

MODELS = Path(__file__).resolve().parents[2] / "models"


def _meta(path: Path) -> dict[str, str]:
    import onnxruntime as ort
    return dict(ort.InferenceSession(str(path)).get_modelmeta().custom_metadata_map)


def test_the_shipped_labeller_costs_its_class_by_the_training_formula():
    """Its cost of a spectrum is training's cost table (the one ``rca.onnx`` carries) applied
    to the class it gives; it comes from the same training data as ``rca.onnx``; the terrain
    service would refuse it (not a terrain model)."""
    import onnxruntime as ort

    from services.terrain.contract import ContractError, load

    labels, rca = _meta(MODELS / "rca-labels.onnx"), _meta(MODELS / "rca.onnx")
    assert labels["rca.kind"] == "labels" and labels["rca.data_digest"] == rca["rca.data_digest"]
    table = CostTable(**json.loads(rca["rca.cost_table"]))
    rng = np.random.default_rng(0)
    means = np.asarray(table.means)
    # spectra like the classes' own means, scaled and perturbed: every class is hit
    spectra = (means[rng.integers(0, len(means), 400)] * rng.uniform(0.3, 3.0, (400, 1))
               * rng.uniform(0.7, 1.3, (400, means.shape[1]))).astype(np.float32)
    label, cost = ort.InferenceSession(str(MODELS / "rca-labels.onnx")).run(
        ["label", "cost"], {"spectrum": spectra})
    assert set(np.unique(label)) <= set(range(len(means))) and len(np.unique(label)) > 1
    np.testing.assert_allclose(cost[:, 0], table.cost(spectra, label), atol=1e-5)
    with pytest.raises(ContractError):
        load(str(MODELS / "rca-labels.onnx"))
