"""The recorded session that training's tests share."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import run_folder, run_lock

MINI = Path(__file__).parents[1] / "data" / "mini_collect.toml"


@pytest.fixture(scope="session")
def mini_session(tmp_path_factory) -> Path:
    """The mini collect drive (45 s of sim time, seed 3, JPEG 90), recorded once a run: the
    first test to ask records it, pytest-xdist's other workers read the same file.  Tests
    only read it."""
    from services.sim import scenario as scenarios
    from services.sim.core import SimCore
    from services.stack.offline import record
    from shared.config import load_config

    path = run_folder(tmp_path_factory) / "mini_collect_s3.mcap"
    with run_lock(tmp_path_factory, path.name):
        if not path.exists():
            part = path.with_suffix(".part")
            part.unlink(missing_ok=True)
            record(SimCore(scenarios.load(str(MINI)), load_config(env={}), seed=3,
                           jpeg_quality=90), part)
            part.rename(path)
    return path
