"""``rca up --adapt``: the learner as its own process; what it learns is served and
recorded, so the session says which file served each costmap."""

from __future__ import annotations

import shutil

import pytest

from shared import messages as m
from shared.codec import decode
from shared.mcapio import read
from tests.services.adapt.conftest import MODELS
from tests.stack import Up

pytestmark = pytest.mark.integration   # the stack as real processes


def test_up_adapt_serves_and_records_the_models_it_learns(tmp_path, endpoint):
    models = tmp_path / "models"
    models.mkdir()
    for name in ("rca.onnx", "rca-labels.onnx"):
        shutil.copyfile(MODELS / name, models / name)
    config = tmp_path / "vehicle.toml"
    config.write_text(f'[terrain]\nmodels_dir = "{models}"\nmodels = {{ rca = "{models}/rca.onnx" }}\n'
                      f'[adapt]\nmin_pairs = 5\nexport_every_s = 5.0\n')
    with Up(tmp_path, endpoint, "--adapt", "--config", str(config), "--duration", "35",
            "--record", str(tmp_path / "rec")) as up:
        assert up.proc.wait(timeout=150) == 0, up.log()
    [path] = list((tmp_path / "rec").glob("*.mcap"))
    announced, served = [], []
    for rec in read([path]):
        if rec.topic.endswith("/adapt/model"):
            announced.append(decode(m.AdaptedModel, rec.data))
        elif rec.topic.endswith("/terrain/costmap"):
            served.append(decode(m.Costmap, rec.data))
    assert announced, up.log()
    files = {a.model_id: models / a.name for a in announced}
    assert all(f.is_file() for f in files.values())
    ids = [c.model_id for c in served]
    assert ids[0].startswith("rca.onnx@") and set(ids[-10:]) <= set(files), ids[-10:]
