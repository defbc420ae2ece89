"""``rca up``: the whole stack on one machine, each service its own process, supervised.

    rca up                                     # sim on scene5_gravel, RCA backend
    rca up --scenario scene2_tactile --backend semantic --record sessions/
    rca up --no-sim                            # a real vehicle: its drivers publish instead

Starts a Zenoh router (or uses the one already listening on ``--router``),
then estimator, terrain, planner, recorder (with ``--record``) and sim; sends
the scenario's goals one after the other as a user would; restarts a service
that crashes (``--restarts`` times at most); prints one live status line.
Ctrl-C, the last goal, ``--duration`` or ``--timeout`` stops everything in
order (the recorder last, so the recording is complete) and prints a summary.
Exit status: 0 when the scenario's last goal was reached without touching a
curb (or, without goals, the run ended cleanly); 1 otherwise; 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import socket
import sys
import time
from pathlib import Path

from shared.config import DEFAULT_ROUTER

WATCH = ("sim/ground_truth", "comfort", "planner/status", "terrain/costmap", "stats/*")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="scene5_gravel", help="scenario name or file")
    parser.add_argument("--backend", default="rca", help="terrain backend: rca, semantic, "
                        "geometric")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="stop after this much sensor time, s (0: at the last goal)")
    parser.add_argument("--timeout", type=float, default=0.0,
                        help="stop after this much wall time, s (0: none)")
    parser.add_argument("--record", metavar="DIR", help="record the session into DIR")
    parser.add_argument("--no-sim", action="store_true",
                        help="no simulator: the vehicle's drivers publish the sensor keys")
    parser.add_argument("--speed", type=float, default=1.0, help="sim real-time factor")
    parser.add_argument("--seed", type=int, default=0, help="sim seed")
    parser.add_argument("--router", default=DEFAULT_ROUTER,
                        help="router endpoint: used if one listens there, else started")
    parser.add_argument("--restarts", type=int, default=3, help="restarts per service")
    parser.add_argument("--snapshot", metavar="DIR", help="write a top-down PNG of the run")
    parser.add_argument("--config", help="vehicle config TOML, passed to every service")
    parser.add_argument("--log-level", default="WARNING",
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def listening(endpoint: str) -> bool:
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.5):
            return True
    except (OSError, ValueError):
        return False


class _Stop(Exception):
    pass


def _raise_stop(signum, frame):
    raise _Stop(signal.Signals(signum).name)


def specs(args, endpoint: str, own_router: bool):
    from services.up.supervisor import Spec

    rca = [sys.executable, "-m", "services.cli"]
    common = ["--connect", endpoint, "--log-level", args.log_level] + \
        (["--config", args.config] if args.config else [])
    out = []
    if own_router:
        out.append(Spec("router", rca + ["router", "--listen", endpoint, "--log-level",
                                         args.log_level]))
    out += [Spec("estimator", rca + ["estimator"] + common),
            Spec("terrain", rca + ["terrain", "--backend", args.backend] + common),
            Spec("planner", rca + ["planner"] + common)]
    if args.record:
        out.append(Spec("recorder", rca + ["recorder", "--out", args.record, "--autostart"]
                        + common))
    if not args.no_sim:
        out.append(Spec("sim", rca + ["sim", "--scenario", args.scenario, "--speed",
                                      str(args.speed), "--seed", str(args.seed)] + common))
    return out


def run(args: argparse.Namespace) -> int:
    from services.sim import scenario as scenarios
    from services.up.monitor import StackMonitor
    from services.up.supervisor import Supervisor
    from shared import messages as m
    from shared.bus import Bus
    from shared.config import ConfigError, load_config

    try:
        cfg = load_config(args.config)
        scene = None if args.no_sim else scenarios.load(args.scenario)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"rca up: {exc}", file=sys.stderr)
        return 2
    if args.record:
        Path(args.record).mkdir(parents=True, exist_ok=True)
    own_router = not listening(args.router)
    endpoint = args.router
    cfg.zenoh.mode, cfg.zenoh.connect, cfg.zenoh.listen = "client", [endpoint], []
    tty = sys.stdout.isatty()

    def say(text: str) -> None:
        print(("\r\033[K" if tty else "") + f"rca up: {text}", flush=True)

    sup = Supervisor(specs(args, endpoint, own_router), args.restarts, say,
                     start_new_session=True)      # Ctrl-C reaches rca up only; it stops them
    services = [n for n in sup.children if n != "router"]
    monitor = StackMonitor(services=tuple(services))
    goals = list(scene.goals) if scene else []
    target, reached, t_goal = None, False, None
    interrupted = None
    recording = None
    signal.signal(signal.SIGTERM, _raise_stop)
    signal.signal(signal.SIGINT, _raise_stop)
    say(f"{'starting a router on' if own_router else 'using the router on'} {endpoint}; "
        f"{scene.name if scene else 'no sim'}, backend {args.backend}")
    inbox: queue.Queue = queue.Queue()
    t_start = time.monotonic()
    try:
        if own_router:
            sup.start("router")
        with Bus(cfg, "up", stats=False, wait_s=15) as bus:
            for name in WATCH:
                bus.subscribe(name, lambda msg, name=name: inbox.put((name, msg)))
            sup.start(*[n for n in services if n != "sim"])
            waiting = {n for n in services if n != "sim"}
            deadline = time.monotonic() + 60
            while not waiting <= set(bus.alive(0.5)):
                sup.poll()
                if time.monotonic() > deadline:
                    say(f"services not up after 60 s: {sorted(waiting - set(bus.alive(0.5)))}")
                    return 1
            if "sim" in services:
                sup.start("sim")
            say("the stack is up" + (f"; recording into {args.record}" if args.record else ""))
            goal_pub = bus.publisher("goal")
            last_print = last_alive = 0.0
            alive: set[str] = set()
            while True:
                try:
                    name, msg = inbox.get(timeout=0.2)
                    monitor.on(name, msg)
                except queue.Empty:
                    name, msg = None, None
                if name == "sim/ground_truth" and target is None and goals:
                    target = goals.pop(0)
                    goal_pub.put(m.Goal(header=m.Header(stamp=msg.header.stamp,
                                                        frame_id="odom"),
                                        point=m.Point2D(x=target[0], y=target[1])))
                elif name == "planner/status" and target and monitor.truth \
                        and msg.state == "goal_reached":
                    p = monitor.truth.pose.position
                    if math.hypot(p.x - target[0], p.y - target[1]) < 0.5:
                        target = None
                        if not goals:
                            reached, t_goal = True, msg.header.stamp * 1e-9
                now = time.monotonic()
                if inbox.empty() or now - last_print > 0.5:
                    sup.poll()
                    if now - last_alive > 2.0:
                        alive, last_alive = set(bus.alive(0.3)), now
                    if now - last_print > (0.5 if tty else 5.0):
                        last_print = now
                        line = monitor.line(alive, goal=target)
                        print(("\r\033[K" + line) if tty else line, end="" if tty else "\n",
                              flush=True)
                if reached and not args.duration:
                    break
                if args.duration and monitor.now * 1e-9 >= args.duration:
                    break
                if args.timeout and now - t_start > args.timeout:
                    say(f"--timeout {args.timeout:.0f} s passed")
                    break
            if args.record:
                try:
                    recording = bus.request("recorder/control",
                                            m.RecorderRequest(header=m.Header(stamp=0)))
                except Exception:
                    recording = None
    except _Stop as why:
        interrupted = str(why)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)    # a second Ctrl-C must not cut this
        order = [n for n in ("sim", "planner", "terrain", "estimator", "recorder", "router")
                 if n in sup.children]
        codes = sup.stop(order)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if tty:
        print()
    if interrupted:
        say(f"{interrupted}: every process stopped")
    for line in monitor.summary(reached, t_goal):
        print(f"  {line}")
    if recording is not None and recording.path:
        print(f"  recorded {recording.messages} messages: {recording.path}")
        print(f"    replay it:         rca replay {recording.path}")
        print(f"    open in Foxglove:  rca export foxglove {recording.path} "
              f"{Path(recording.path).with_suffix('')}_foxglove.mcap")
    if args.snapshot and scene is not None:
        import cv2

        from services.sim.core import SimCore
        from services.sim.snapshot import top_down
        out = Path(args.snapshot)
        out.mkdir(parents=True, exist_ok=True)
        picture = out / f"{scene.name}_{args.backend}.png"
        cv2.imwrite(str(picture), top_down(SimCore(scene, cfg, render=False),
                                           {args.backend: monitor.trajectory}))
        print(f"  picture of the run: {picture}")
    restarts = {n: c.restarts for n, c in sup.children.items() if c.restarts}
    if restarts:
        print(f"  restarts: {restarts}")
    unclean = {n: c for n, c in codes.items() if c not in (0, -signal.SIGTERM)}
    if unclean:
        print(f"  exit codes: {unclean}")
    if interrupted:
        return 130
    if scene is not None and scene.goals:
        return 0 if reached and not monitor.curb else 1
    return 0
