"""Ground the chair can cross, and what it cannot: the obstacle layer in closed loop, with the
simulator's lidar (grass returns from its canopy or its soil).

A curb and a flowerbed's canopy across the way are never entered, whatever the costs say;
a lawn with no way round is crossed by every backend, whatever its cost."""

from __future__ import annotations

import pytest

from services.sim import scenario as scenarios
from services.stack.closed_loop import drive
from services.terrain.backends import backend_names

pytestmark = pytest.mark.integration   # closed-loop drives and real processes: `make test` only

START, GOAL = (1.5, 3.0, 0.0), (15.0, 3.0)


def across(region: dict, backend: str, limit_s: float):
    """A drive from START to GOAL with ``region`` across the whole 6 m width at x 5-11."""
    scene = scenarios.parse({"name": "across", "size": [17.0, 6.0], "start": list(START),
                             "goals": [list(GOAL)], "background": "asphalt",
                             "regions": [{"id": "across", "rect": [5.0, 0.0, 11.0, 6.0], **region}]})
    return drive(scene, backend, limit_s=limit_s)


@pytest.mark.parametrize("height", [0.06, 0.10], ids=["6 cm lawn", "10 cm lawn"])
@pytest.mark.parametrize("backend", backend_names())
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
