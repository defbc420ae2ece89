"""A process builds a scenario's world once (``world_of``), and a shared world drives alike."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim import scenario as scenarios
from services.sim import world as worlds
from services.sim.core import SimCore
from services.sim.snapshot import drive_towards_goal
from shared.config import load_config


def test_a_world_is_built_once_per_scenario_and_seed_and_is_read_only():
    scene = scenarios.load("scene2_tactile")
    first = worlds.world_of(scene, 0)
    assert worlds.world_of(scenarios.load("scene2_tactile"), 0) is first    # an equal scenario
    assert worlds.world_of(scene, 1) is not first
    moved = scene.model_copy(update={"start": (1.0, 1.0, 0.0)})
    assert worlds.world_of(moved, 0) is not first         # another scenario, another world
    with pytest.raises(ValueError):
        first.albedo[0, 0] = 0
    assert len(worlds._built) <= worlds.KEEP_WORLDS


def test_a_sim_on_a_shared_world_drives_as_on_a_world_of_its_own():
    scene, cfg = scenarios.load("scene2_tactile"), load_config(env={})
    shared = SimCore(scene, cfg, seed=0, render=False)
    assert shared.world is worlds.world_of(scene, 0)
    own = SimCore(scene, cfg, seed=0, render=False)
    own.world = worlds.World(scene, 0)                  # built anew, not from the process's
    a, b = drive_towards_goal(shared, 3.0), drive_towards_goal(own, 3.0)
    assert np.array_equal(a, b)
    assert (shared.x, shared.y, shared.z, shared.roll) == (own.x, own.y, own.z, own.roll)
