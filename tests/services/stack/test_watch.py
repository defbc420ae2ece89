"""The run watcher: one run, watched in lock-step and on the bus, fills the same fields."""

import pytest

from services.sim import scenario as scenarios
from services.stack.closed_loop import drive
from services.stack.watch import RunWatch, watch_on
from tests.conftest import wait_until

FIELDS = ("trajectory", "terrain", "imu", "commands", "status", "curb_contacts",
          "touched", "seconds")


@pytest.mark.integration
def test_a_run_watched_on_the_bus_is_the_run_watched_in_lock_step(bus_pair):
    server, client = bus_pair
    sent: list = []

    def sink(key, msg):
        if key in RunWatch.INPUTS:
            sent.append((key, msg.model_copy(deep=True)))

    lockstep = drive(scenarios.load("scene2_tactile"), "geometric", limit_s=4.0, sink=sink)
    on_bus = RunWatch(lockstep.world, keep=("state",))
    watch_on(client, on_bus)
    pubs = {key: server.publisher(key, block=True) for key in RunWatch.INPUTS}
    assert wait_until(lambda: all(p.matched for p in pubs.values()), 10)
    for key, msg in sent:
        pubs[key].put(msg)
    states = sum(key == "state" for key, _ in sent)
    assert states > 500 and len(lockstep.commands) > 10 and len(lockstep.trajectory) > 10
    assert lockstep.status.startswith("driving")
    assert wait_until(lambda: len(on_bus.kept["state"]) == states, 20)
    assert wait_until(lambda: len(on_bus.commands) == len(lockstep.commands) and
                      len(on_bus.terrain) == len(lockstep.terrain), 10)
    # the lock-step driver sets the run's length from the sim's clock, a step past the truth
    lockstep.seconds = lockstep.terrain[-1][0] * 1e-9
    for name in FIELDS:
        assert getattr(on_bus, name) == getattr(lockstep, name), name
    assert on_bus.wheel_share() == lockstep.wheel_share() != {}
