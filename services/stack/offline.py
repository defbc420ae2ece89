"""``rca sim --record FILE``: a scripted drive recorded straight to an MCAP session, no bus.

The simulator and the estimator cores run in lock-step (``shared.wiring.LockStep``)
as fast as the CPU allows and every message goes to a :class:`SessionWriter`, so
the file is the same as what ``rca recorder`` writes from the live keys (log
time = sim time here, since there is no receive time).  This is how the
training sessions of the ``collect`` scenario are made in minutes instead of in
real time.
"""

from __future__ import annotations

from pathlib import Path

from services.recorder.core import session_metadata
from services.sim.core import SimCore
from services.stack.compose import make_core
from shared import messages as m
from shared.codec import encode
from shared.mcapio import SessionWriter
from shared.wiring import LockStep


def record(core: SimCore, path: str | Path, duration_s: float = 0.0, progress=None) -> int:
    """Drive ``core`` (its scenario's route) until the route ends or ``duration_s`` of sim time;
    returns the number of messages written.  The estimator is built from the sim's config.
    ``progress(sim_s)`` is called once per sim second."""
    if not core.scenario.route and not duration_s:
        raise ValueError(f"scenario {core.scenario.name!r} has no route: give --duration "
                         f"(goals need a planner; record those with rca up --record)")
    cfg = core.cfg
    writer = SessionWriter(Path(path), cfg.vehicle_id)
    writer.metadata("rca.session", {**session_metadata(cfg.vehicle_id, cfg.model_dump(mode="json")),
                                    "scenario": core.scenario.name, "seed": str(core.seed),
                                    "source": "rca sim --record"})
    def sink(key: str, msg: m.Message) -> None:
        assert isinstance(msg, m.Stamped)        # every key the sim and estimator put is
        writer.add(writer.keys[key], encode(msg), msg.header.stamp)

    loop = LockStep([core, make_core("estimator", cfg)], sink=sink)     # RECORDING
    next_tick = 1e9
    try:
        while not core.route_done and not (duration_s and core.t_ns >= duration_s * 1e9):
            loop.step(core)
            if progress and core.t_ns >= next_tick:
                progress(core.t_ns * 1e-9)
                next_tick += 1e9
    finally:
        writer.close()
    return writer.messages
