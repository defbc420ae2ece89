"""The head learner on the shipped model: it learns a ground no training drive had and keeps
the ones it knew; its confidence on the new ground rises, though not far (below)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.sim.core import SimCore
from services.terrain.backends import make_backend
from services.terrain.config import TerrainSettings
from services.terrain.contract import load
from services.terrain.core import TerrainCore
from shared import messages as m
from shared.camera import PinholeCamera
from shared.config import load_config
from training.adapt import HeadAdapter
from training.confidence import field

pytestmark = pytest.mark.slow           # camera frames of two simulated grounds

MODEL = Path(__file__).resolve().parents[2] / "models" / "rca.onnx"


def served_patches(terrain: str, frames: int) -> list[np.ndarray]:
    """What the terrain service feeds the model for each of ``frames`` frames of a ground."""
    cfg = load_config(env={})
    s = TerrainSettings(models={"rca": str(MODEL)})
    backend = make_backend("rca", s)
    core = TerrainCore(s, PinholeCamera.from_settings(cfg.camera), backend)
    fed: list[np.ndarray] = []
    infer = backend.model.infer
    backend.model.infer = lambda p: (fed.append(p.copy()), infer(p))[1]  # type: ignore
    sim, next_ns = SimCore(field({"terrain": terrain}), cfg, seed=0), int(2e9)
    while len(fed) < frames:
        sim.step()
        if sim.t_ns >= next_ns:
            next_ns += int(1.5e9)
            core.on_image(m.Image.from_array(m.Header(stamp=sim.t_ns), sim.render_now()))
    return fed


def test_it_learns_new_ground_keeps_the_old_and_knows_the_new_one(tmp_path):
    target = 0.3                                  # a label, as rca-labels.onnx would give
    cobbles, asphalt = served_patches("cobbles", 4), served_patches("asphalt", 2)
    learn, held_out = np.concatenate(cobbles[:3]), cobbles[3]
    before = load(str(MODEL))
    adapter = HeadAdapter(MODEL)
    adapter.add(adapter.features(learn), np.full(len(learn), target))
    for _ in range(6):
        adapter.step(50)
    after = load(str(adapter.export(tmp_path / "adapted.onnx")))   # the contract's checks

    def raw(model, patches):
        cost, confidence = model.session.run(["cost", "confidence"], {"patches": patches})
        return cost[:, 0], confidence[:, 0]

    cost0, conf0 = raw(before, held_out)
    cost1, conf1 = raw(after, held_out)
    old0, _ = raw(before, np.concatenate(asphalt))
    old1, _ = raw(after, np.concatenate(asphalt))
    print(f"cobbles: cost {cost0.mean():.3f} -> {cost1.mean():.3f} (label {target}), "
          f"confidence {conf0.mean():.3f} -> {conf1.mean():.3f}; asphalt: cost "
          f"{old0.mean():.3f} -> {old1.mean():.3f}")
    assert abs(cost1.mean() - target) <= 0.1 < abs(cost0.mean() - target)
    assert abs(old1.mean() - old0.mean()) <= 0.05
    # the new patches join the familiarity bank, so the confidence rises; not to 0.7:
    # cobble patches lie about 2 x d95 apart from each other in the trunk's features, so a
    # few dozen examples leave a new frame's patches far from all of them (docs/adaptation.md)
    assert conf1.mean() > 5 * conf0.mean()
