"""A minimal service for the runner tests: answers each IMU sample with a status message.
``--hold FIFO``: its node is built only once the test writes to the FIFO (a slow start)."""

from __future__ import annotations

import argparse
import sys

from shared import messages as m
from shared.service import add_bus_arguments, run_service


class CountingNode:
    def __init__(self, bus, cfg, hold: str | None = None):
        if hold:
            print("building the node", file=sys.stderr, flush=True)
            with open(hold) as fifo:       # blocks until the test opens it to write
                fifo.read()
        self.count = 0
        self.status = bus.publisher("planner/status")
        bus.subscribe("sensors/imu", self.on_imu)

    def on_imu(self, msg: m.Imu) -> None:
        self.count += 1
        self.status.put(m.PlannerStatus(header=m.Header(stamp=msg.header.stamp), state="idle",
                                        reason=f"{self.count} imu samples"))

    def close(self) -> None:
        pass


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    parser.add_argument("--hold")
    args = parser.parse_args()
    sys.exit(run_service("counting", lambda bus, cfg: CountingNode(bus, cfg, args.hold), args))
