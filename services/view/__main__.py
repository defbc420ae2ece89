"""``rca view [--port 8765] [--host 127.0.0.1]``: the stack live in Foxglove.

A Foxglove WebSocket server (foxglove-sdk, protocol ``foxglove.sdk.v1``) fed from the
bus, with the mapping ``rca export foxglove`` uses (``services/view/mapping.py``): the
front camera as ``CompressedImage`` (JPEG) with the per-patch costs as
``ImageAnnotations``, costmaps as ``Grid``, the planner's path and the goal as
``SceneUpdate``, the transforms odom -> base_link -> camera_optical on ``/tf``,
poses, and every other key (PMI, spectra, stats, planner status) as JSON.  Open
Foxglove -> Open connection -> ``ws://<chair>:8765``; ``docs/foxglove-layout.json``
opens the useful panels.

With ``--allow-publish`` the app may publish a goal or an estop (``ClientPublish``) on
the channels ``/rca/goal`` and ``/rca/estop`` (JSON: ``{"x": .., "y": ..}`` in odom, or
``{"heading": rad}``; ``{"engaged": true}``), stamped in the stack's sensor time.  After an
estop, the view asks the base's latched state (``base/estop``) until it matches and says
so on ``/rca/estop/confirmation`` (JSON: ``confirmed``, ``engaged``, ``reason``, the base's
``stamp``, or ``error``), so the app shows what the base did, not what was asked.  On the
secure bus they are put as this process's identity: ``viewer`` (the default) may put
neither; ``--identity user`` lets the app drive.  It listens on 127.0.0.1 unless
``--host`` says otherwise: reach it from another machine through an SSH tunnel
(``ssh -L 8765:127.0.0.1:8765 chair``).  The camera goes out at most ``--camera-hz`` (2 Hz), the state at
``--state-hz`` (20 Hz); everything else as it comes.
"""

from __future__ import annotations

import argparse
import sys

from shared.service import add_bus_arguments


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8765)
    parser.add_argument("--host", default="127.0.0.1",
                        help="listen address (0.0.0.0: every interface of the chair)")
    parser.add_argument("--allow-publish", action="store_true", help=(
        "let the app publish goals and estops on /rca/goal and /rca/estop (on the secure "
        "bus the identity must also be one that may put them: --identity user)"))
    parser.add_argument("--camera-hz", type=float, default=2.0)
    parser.add_argument("--state-hz", type=float, default=20.0)
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.view.node import View
    from shared.bus import Bus
    from shared.service import run_service

    def make(bus: Bus, cfg):
        view = View(bus, args)
        print(f"rca view: ws://{args.host}:{view.port} (Foxglove: Open connection)",
              flush=True)
        return view

    return run_service("viewer", make, args)


if __name__ == "__main__":
    from services.cli import main
    sys.exit(main(["view", *sys.argv[1:]]))
