"""The compositions: written once, built by one factory, launched by ``rca up`` the same."""

import ast
from pathlib import Path

import pytest

from services.sim import scenario as scenarios
from services.stack.compose import CLOSED_LOOP, LEARNING, RECORDING, build, make_core
from services.up.__main__ import specs
from shared.config import load_config
from shared.manifest import load, service
from tests.shared.test_manifest import _up_args

ROOT = Path(__file__).parents[3]


def test_rca_up_launches_the_closed_loop_and_the_learner_beside_it():
    def launched(*argv: str) -> set[str]:
        return {p.name for p in specs(_up_args(*argv), "tcp/127.0.0.1:7447", own_router=False)}

    assert launched() == set(CLOSED_LOOP)
    assert launched("--adapt") == set(CLOSED_LOOP) | set(LEARNING)
    assert set(RECORDING) <= launched()


def test_a_compositions_cores_are_the_manifests_built_from_the_config():
    base = load_config(env={})
    cfg = base.updated(planner={"max_speed": 0.8})
    cores = build(CLOSED_LOOP, cfg, sim={"scenario": scenarios.load("scene2_tactile"),
                                         "render": False},
                  terrain={"backend": "geometric"})
    assert list(cores) == list(CLOSED_LOOP)
    for name, core in cores.items():
        assert type(core) is load(service(name).core)
    assert cores["terrain"].serving.name == "geometric"
    assert cores["planner"].s.max_speed == 0.8
    assert base.sections.get("planner", {}).get("max_speed") is None     # updated is a copy


def test_a_composition_refuses_options_for_a_service_it_lacks_and_a_service_without_a_core():
    with pytest.raises(ValueError, match="not in the composition"):
        build(RECORDING, load_config(env={}), terrain={"backend": "rca"})
    with pytest.raises(ValueError, match="has no core"):
        make_core("recorder", load_config(env={}))
    with pytest.raises(ValueError, match="has no from_config"):
        make_core("viewer", load_config(env={}))


def test_no_terrain_core_is_built_by_hand_outside_its_package_and_its_benchmark():
    """A composition sets its terrain through the config and ``make_core``; the terrain
    service's own package (a camera from a request) and bench/terrain.py (the core's parts
    timed one by one: lenses, backends swapped) build one directly."""
    allowed = {"services/terrain/core.py", "bench/terrain.py"}
    found = []
    for package in ("shared", "learning", "services", "training", "evaluation", "bench",
                    "scripts", "fixtures"):
        for path in (ROOT / package).rglob("*.py"):
            rel = str(path.relative_to(ROOT))
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "TerrainCore" \
                        and rel not in allowed:
                    found.append(f"{rel}:{node.lineno}")
    assert not found
