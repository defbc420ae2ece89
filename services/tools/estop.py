"""``rca estop``: engage the emergency stop; ``rca estop --release``: release it.

The estop is latched at the base (the sim, or the vehicle's base driver): once
engaged the chair stays stopped, whatever the planner or anyone else commands
and across a planner or router restart, until a ``user`` releases it.  The
command waits until the base confirms the new state (``base/estop``).  A release is
stamped with the base's clock, from its ``base/estop`` reply: the base refuses one that
is stale or older than the engage (``shared/estop.py``).
"""

from __future__ import annotations

import argparse
import time

from shared import messages as m
from shared.service import add_bus_arguments, tool_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--release", action="store_true", help="release the estop")
    parser.add_argument("--reason", default="", help="why (recorded)")
    parser.add_argument("--wait", type=float, default=3.0, help="seconds to wait for the base")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from shared.bus import Bus, RequestError

    cfg = tool_config(args, "rca estop")
    engaged = not args.release
    try:
        with Bus(cfg, "estop-cli", stats=False, wait_s=3.0, identity="user") as bus:
            pub = bus.publisher("estop", block=True)
            deadline = time.monotonic() + args.wait
            state = None
            while time.monotonic() < deadline:
                # stamped with the base's clock, from its last reply (an engage needs none:
                # it is honoured whatever its stamp, so it goes out before the base answers)
                stamp = state.header.stamp if state is not None else 0
                if state is not None or engaged:
                    pub.put(m.EStop(header=m.Header(stamp=stamp), engaged=engaged,
                                    reason=args.reason))
                try:
                    state = bus.request("base/estop", m.EStopQuery(header=m.Header(stamp=0)),
                                        timeout=0.5)
                except RequestError:
                    continue
                if state.engaged == engaged:
                    break
    except ConnectionError as exc:
        print(f"rca estop: {exc}")
        return 1
    if state is None or state.engaged != engaged:
        print(f"rca estop: the base did not confirm the estop {'engaged' if engaged else 'released'}"
              f" within {args.wait:g} s")
        return 1
    print(f"rca estop: {'engaged' if engaged else 'released'} (the base confirms)")
    return 0
