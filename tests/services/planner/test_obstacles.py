"""Ground the chair can cross, and what it cannot: the obstacle layer in closed loop, with the
simulator's lidar (grass returns from its canopy or its soil).

A curb and a flowerbed's canopy across the way are never entered, whatever the costs say.
A lawn with no way round should be crossed, whatever its cost: it is not yet (xfail)."""

from __future__ import annotations

import pytest

from services.planner.closed_loop import drive
from services.sim import scenario as scenarios

START, GOAL = (1.5, 3.0, 0.0), (15.0, 3.0)


def across(region: dict, backend: str, limit_s: float):
    """A drive from START to GOAL with ``region`` across the whole 6 m width at x 5-11."""
    scene = scenarios.parse({"name": "across", "size": [17.0, 6.0], "start": list(START),
                             "goals": [list(GOAL)], "background": "asphalt",
                             "regions": [{"id": "across", "rect": [5.0, 0.0, 11.0, 6.0], **region}]})
    return drive(scene, backend, limit_s=limit_s)


@pytest.mark.xfail(strict=True, reason=(
    "the obstacle layer compares neighbouring cells' mean heights, one lidar return each: a "
    "lawn's canopy and soil returns differ by more than max_step from cell to cell, so every "
    "lawn is a wall (issue 26, cause 2).  A 3 x 3 minimum filter fixed the lawns but erased "
    "rigid steps narrower than 0.3 m and moved curb edges by a cell, so it was not kept: the "
    "ground wants the low quantile of returns gathered per cell over time, as CMU's terrain "
    "analysis does.  `geometric` also costs a lawn 1 (its roughness map, cause 1)."))
@pytest.mark.parametrize("backend, height", [("rca", 0.10), ("semantic", 0.06),
                                             ("geometric", 0.06)])
def test_a_lawn_with_no_way_round_is_crossed(backend, height):
    run = across({"terrain": "grass", "grass_height": height}, backend, 90.0)
    assert run.reached and run.curb_contacts == 0, (run.status, run.seconds)
    assert max(x for x, _ in run.trajectory) > 11.0


@pytest.mark.parametrize("what", [{"terrain": "curb", "elevation": 0.12},
                                  {"terrain": "grass", "grass_height": 0.20}],
                         ids=["12 cm curb", "20 cm flowerbed"])
def test_a_curb_and_a_flowerbed_are_never_entered(what):
    run = across(what, "geometric", 40.0)
    assert not run.reached and run.curb_contacts == 0
    assert max(x for x, _ in run.trajectory) < 5.0          # the chair's centre stays off it
