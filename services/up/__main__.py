"""``rca up``: the whole stack on one machine, each service its own process, supervised.

    rca up                                     # sim on scene5_gravel, RCA backend
    rca up --scenario scene2_tactile --backend semantic --record sessions/
    rca up --vehicle --no-sim --secure certs/  # a real chair: its ROS 2 drivers and base
    rca up --vehicle                           # the same, the simulator as a ROS 2 robot

Starts a Zenoh router (or uses the one already listening on ``--router``):
plain TCP on loopback for development, or with ``--secure DIR`` TLS with
mutual authentication on ``tls/127.0.0.1:7448`` and the access rules the services
declare, every service connecting with its own certificate (``rca certs init``).
Then it starts the services this run asks for in their manifests' ``order`` (the
recorder first with ``--record``, then estimator, terrain, planner, and the sim or the
vehicle's drivers last), each once the one before it is up; sends
the scenario's goals one after the other as a user would; restarts a service
that crashes (``--restarts`` times at most); prints one live status line.
Ctrl-C, the last goal, ``--duration`` or ``--timeout`` stops everything in
order (the recorder last, so the recording is complete) and prints a summary.
Exit status: 0 when the scenario's last goal was reached without touching a
curb (or, without goals, the run ended cleanly); 1 otherwise; 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import socket
import sys
import time
from pathlib import Path

from shared.config import DEFAULT_ROUTER
from shared.security import SECURE_ROUTER

#: what the run watches: each service's stats on its own key, so they count under the key
WATCH = ("sim/ground_truth", "comfort", "planner/status", "terrain/costmap")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="scene5_gravel", help="scenario name or file")
    parser.add_argument("--backend", default="rca", help="terrain backend: rca, semantic, "
                        "geometric")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="stop after this much sensor time, s (0: at the last goal)")
    parser.add_argument("--timeout", type=float, default=0.0,
                        help="stop after this much wall time, s (0: none)")
    parser.add_argument("--no-sim", action="store_true",
                        help="no simulator: the vehicle's drivers publish the sensor keys")
    parser.add_argument("--vehicle", action="store_true",
                        help="the vehicle's composition: rca drivers (the robot's ROS 2 sensors "
                        "in) and rca base (its base controller commanded); the simulator, unless "
                        "--no-sim, plays that robot on ROS 2 (rca sim --ros2)")
    parser.add_argument("--speed", type=float, default=1.0, help="sim real-time factor, above 0")
    parser.add_argument("--seed", type=int, default=0, help="sim seed")
    parser.add_argument("--router", help=f"a router endpoint to use (a router listening there "
                        f"is used, else one is started there); without it one is started on "
                        f"{DEFAULT_ROUTER} ({SECURE_ROUTER} with --secure), and a router that "
                        f"already listens there is refused")
    parser.add_argument("--secure", metavar="DIR", help="the secure bus, for a vehicle: every "
                        "link TLS with the certificates of DIR (rca certs init DIR), the router's "
                        "access rules on")
    parser.add_argument("--restarts", type=int, default=3, help="restarts per service")
    parser.add_argument("--snapshot", metavar="DIR", help="write a top-down PNG of the run")
    parser.add_argument("--config", help="vehicle config TOML, passed to every service")
    parser.add_argument("--model", help="model file for the terrain backend (default: the "
                        "config's [terrain.models])")
    parser.add_argument("--summary", metavar="FILE",
                        help="write the run's summary here as JSON (what rca eval reads)")
    from shared.manifest import services

    for spec in services():          # the services a run may add declare their options
        if spec.up_option is not None:
            flag, options = spec.up_option
            parser.add_argument(flag, **options)
    parser.add_argument("--log-level", default="WARNING",
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def listening(endpoint: str) -> bool:
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.5):
            return True
    except (OSError, ValueError):
        return False


class _Stop(Exception):
    pass


def _raise_stop(signum, frame):
    raise _Stop(signal.Signals(signum).name)


def specs(args, endpoint: str, own_router: bool, vehicle: str = "wheelchair"):
    """The processes of this run, in start order: a router when none listens, then every
    service whose manifest ``launch`` starts it with these arguments.  On the secure bus
    each is handed its own certificate folder only (``DIR/<vehicle>/<identity>/``, the
    router ``DIR/router/``): no process can read another's key or the CA's."""
    from services.up.supervisor import Spec
    from shared.manifest import services
    from shared.security import identity_files

    def certs(identity: str) -> list[str]:
        if not args.secure:
            return []
        return ["--certs", str(identity_files(args.secure, identity, vehicle)[1].parent)]

    rca = [sys.executable, "-m", "services.cli"]
    common = ["--connect", endpoint, "--log-level", args.log_level] + \
        (["--config", args.config] if args.config else [])
    out = []
    if own_router:
        out.append(Spec("router", rca + ["router", "--listen", endpoint, "--log-level",
                                         args.log_level] + certs("router")))
    for spec in services():
        extra = spec.launch(args) if spec.launch else None
        if extra is not None:
            own = certs(spec.certificate) if spec.certificate else []
            out.append(Spec(spec.name, rca + [spec.cli] + extra + common + own))
    return out


class StackRun:
    """One supervised run of the stack: ``start()`` the services, ``watch()`` them while the
    user's goals go out one after the other, ``stop()`` them in order; ``summary()`` says
    what happened (also as JSON, for ``rca eval --transport zenoh``)."""

    def __init__(self, args: argparse.Namespace, cfg, scene, say):
        from services.up.monitor import StackMonitor
        from services.up.supervisor import Supervisor

        self.args, self.cfg, self.scene, self.say = args, cfg, scene, say
        self.endpoint = args.router or (SECURE_ROUTER if args.secure else DEFAULT_ROUTER)
        self.own_router = not listening(self.endpoint)
        cfg.zenoh.mode, cfg.zenoh.connect, cfg.zenoh.listen = "client", [self.endpoint], []
        cfg.zenoh.certs = args.secure
        self.sup = Supervisor(specs(args, self.endpoint, self.own_router, cfg.vehicle_id),
                              args.restarts, say,
                              start_new_session=True)  # Ctrl-C reaches rca up only
        self.services = [n for n in self.sup.children if n != "router"]
        self.monitor = StackMonitor(services=tuple(self.services))
        from services.stack.user import GoalSequence

        self.user = GoalSequence(scene.goals if scene else [])   # the user, as rca eval's
        self.recording = None
        self.recording_error: str | None = None
        self.codes: dict[str, int | None] = {}
        self.inbox: queue.Queue = queue.Queue()

    def start(self, bus) -> bool:
        """The router, then every service but the sources (the sim, the vehicle's drivers:
        ``source`` in their manifests); the sources once the others are all alive, so none
        misses the first sensor message.  The stack is up once the sources are alive too."""
        from shared.manifest import service

        for name in WATCH + tuple(f"stats/{n}" for n in self.services):
            bus.subscribe(name, lambda msg, name=name: self.inbox.put((name, msg)))
        sources = [n for n in self.services if service(n).source]
        for phase in ([n for n in self.services if n not in sources], sources):
            if phase:
                self.sup.start(*phase)
                if self.scene is not None and self.monitor.run.world is None:
                    # the summary's wheel share, counted as the run goes; made (1 s for
                    # scene 5) while the services start, and before the sources do
                    from services.sim.world import World
                    self.monitor.run.world = World(self.scene)
                if not self._wait_alive(bus, phase):
                    return False
        self.say("the stack is up" + (f"; recording into {self.args.record}"
                                      if self.args.record else ""))
        return True

    def _wait_alive(self, bus, names: list[str], timeout_s: float = 60.0) -> bool:
        """Until every one of ``names`` has its liveliness token up.  A liveliness query is
        answered at once, so the loop pauses 50 ms between them: without the pause it took
        a core, and the router's time, while the services started."""
        deadline = time.monotonic() + timeout_s
        while not set(names) <= set(bus.alive(0.5)):
            time.sleep(0.05)
            self.sup.poll()
            if failed := [n for n in names if self.sup.children[n].gave_up]:
                self.say(f"{', '.join(failed)} exited before coming up (its log says why)")
                return False
            if time.monotonic() > deadline:
                self.say(f"services not up after {timeout_s:.0f} s: "
                         f"{sorted(set(names) - set(bus.alive(0.5)))}")
                return False
        return True

    def _on(self, name: str | None, msg, goal_pub) -> None:
        """One watched message: the monitor sees it, and the user (the next goal, when due)."""
        if name is None:
            return
        self.monitor.on(msg, name)
        goal = None
        if name == "sim/ground_truth":
            self.user.on_truth(msg)
            goal = self.user.start(msg.header.stamp)
        elif name == "planner/status":
            goal = self.user.on_status(msg)
        if goal is not None:
            goal_pub.put(goal)
        while self.user.said:
            self.say(self.user.said.pop(0))

    @property
    def reached(self) -> bool:
        return self.user.done

    @property
    def t_goal(self) -> float | None:
        return None if self.user.reached_at is None else self.user.reached_at * 1e-9

    def _done(self, now: float, t_start: float) -> bool:
        args = self.args
        if self.reached and not args.duration:
            return True
        if args.duration and self.monitor.now * 1e-9 >= args.duration:
            return True
        if args.timeout and now - t_start > args.timeout:
            self.say(f"--timeout {args.timeout:.0f} s passed")
            return True
        return False

    def watch(self, bus, tty: bool) -> None:
        """Until the last goal, ``--duration`` or ``--timeout``: the live line, restarts."""
        goal_pub = bus.publisher("goal")
        last_print = last_alive = 0.0
        t_start = time.monotonic()
        alive: set[str] = set()
        while True:
            try:
                name, msg = self.inbox.get(timeout=0.2)
            except queue.Empty:
                name, msg = None, None
            self._on(name, msg, goal_pub)
            now = time.monotonic()
            if self.inbox.empty() or now - last_print > 0.5:
                planner = self.sup.children.get("planner")
                before = planner.restarts if planner else 0
                self.sup.poll()
                if planner and planner.restarts > before:
                    self.user.planner_restarted()
                if now - last_alive > 2.0:
                    alive, last_alive = set(bus.alive(0.3)), now
                if now - last_print > (0.5 if tty else 5.0):
                    last_print = now
                    line = self.monitor.line(alive, goal=self.user.target)
                    print(("\r\033[K" + line) if tty else line, end="" if tty else "\n",
                          flush=True)
            if self._done(now, t_start):
                break
        if self.args.record:
            self.recording = self._recording()

    def _recording(self):
        """What the recorder wrote (asked as the operator: only it may)."""
        from shared import messages as m
        from shared.bus import Bus
        try:
            with Bus(self.cfg, "up-operator", stats=False, wait_s=5, identity="operator") as bus:
                return bus.request("recorder/control", m.RecorderRequest(header=m.Header(stamp=0)))
        except Exception as exc:        # the recorder's error reply says why it is not recording
            self.recording_error = str(exc)
            return None

    def stop(self) -> None:
        """Every process, in order: the recorder last, so the recording is complete."""
        self.codes = {**self.sup.stop()}  # the reverse of the manifest's start order

    @property
    def success(self) -> bool:
        return self.reached and not self.monitor.curb

    def summary(self) -> dict:
        mon = self.monitor
        comfort = mon.comfort.session.model_dump() if mon.comfort else None
        return {"scenario": self.scene.name if self.scene else None,
                "backend": mon.backend, "reached": self.reached, "goal_time_s": self.t_goal,
                "curb_contact": mon.curb, "costmaps": mon.costmaps, "session_pmi": comfort,
                **{name: [{"reason": r, "at_s": round(t, 2), "seconds": round(d, 2)}
                          for r, t, d in episodes]
                   for name, episodes in (("starting", mon.starting), ("stops", mon.stops))},
                "recording": self.recording.path if self.recording else None,
                "recording_stopped": (self.recording.stopped if self.recording else None)
                or self.recording_error,
                "restarts": {n: c.restarts for n, c in self.sup.children.items()},
                "exit_codes": self.codes}

    def print_summary(self, snapshot: str | None) -> None:
        speed = None if self.scene is None else self.args.speed
        for line in self.monitor.summary(self.reached, self.t_goal, speed):
            print(f"  {line}")
        rec = self.recording
        if self.recording_error:
            print(f"  the recording: {self.recording_error}")
        if rec is not None and rec.stopped:
            print(f"  {rec.stopped}: the rest of the run is not recorded")
        if rec is not None and rec.path:
            print(f"  recorded {rec.messages} messages: {rec.path}")
            print(f"    replay it:         rca replay {rec.path}")
            print(f"    open in Foxglove:  rca export foxglove {rec.path} "
                  f"{Path(rec.path).with_suffix('')}_foxglove.mcap")
        share = self.monitor.run.wheel_share()
        if share:
            print("  a wheel on, of the time: "
                  + ", ".join(f"{k} {v:.1%}" for k, v in share.items()))
        if snapshot and self.scene is not None:
            import cv2

            from services.sim.core import SimCore
            from services.sim.snapshot import top_down
            out = Path(snapshot)
            out.mkdir(parents=True, exist_ok=True)
            picture = out / f"{self.scene.name}_{self.args.backend}.png"
            cv2.imwrite(str(picture), top_down(SimCore(self.scene, self.cfg, render=False),
                                               {self.args.backend: self.monitor.run.trajectory}))
            print(f"  picture of the run: {picture}")
        restarts = {n: c.restarts for n, c in self.sup.children.items() if c.restarts}
        if restarts:
            print(f"  restarts: {restarts}")
        unclean = {n: c for n, c in self.codes.items() if c not in (0, -signal.SIGTERM)}
        if unclean:
            print(f"  exit codes: {unclean}")


def run(args: argparse.Namespace) -> int:
    from services.sim import scenario as scenarios
    from shared.bus import Bus
    from shared.config import ConfigError, load_config

    try:
        if not args.no_sim and not args.speed > 0:
            raise ValueError(f"--speed {args.speed:g}: the stack runs in real time, so the sim "
                             "needs a real-time factor above 0 (unpaced, it outruns the "
                             "stack); rca eval runs scenes as fast as they go, in lock-step")
        cfg = load_config(args.config)
        scene = None if args.no_sim else scenarios.load(args.scenario)
        if args.secure:     # every identity this run uses, before anything starts
            from shared.manifest import services
            from shared.security import identity_files
            started = [s.certificate for s in services() if s.certificate and s.launch
                       and s.launch(args) is not None]
            for who in dict.fromkeys(["router", "user", "operator", *started]):
                identity_files(args.secure, who, cfg.vehicle_id)
        if args.secure and args.router and not args.router.startswith(("tls/", "quic/")):
            raise ValueError(f"--secure links are TLS: the router needs a tls/ endpoint "
                             f"(--router tls/{args.router.split('/', 1)[-1]}), not "
                             f"{args.router}")
        endpoint = SECURE_ROUTER if args.secure else DEFAULT_ROUTER
        if args.router is None and listening(endpoint):
            raise ValueError(f"a router this run did not start listens on {endpoint}; "
                             f"to use it, say so: --router {endpoint}")
    except (ConfigError, ValueError, OSError) as exc:
        print(f"rca up: {exc}", file=sys.stderr)
        return 2
    if args.record:
        Path(args.record).mkdir(parents=True, exist_ok=True)
    tty = sys.stdout.isatty()

    def say(text: str) -> None:
        print(("\r\033[K" if tty else "") + f"rca up: {text}", flush=True)

    stack = StackRun(args, cfg, scene, say)
    interrupted = None
    signal.signal(signal.SIGTERM, _raise_stop)
    signal.signal(signal.SIGINT, _raise_stop)
    say(f"{'starting a router on' if stack.own_router else 'using the router on'} "
        f"{stack.endpoint}; {scene.name if scene else 'no sim'}, backend {args.backend}")
    if not args.secure:
        say("development bus: plain TCP, no access control; on a vehicle use --secure DIR")
    up = False
    try:
        if stack.own_router:
            stack.sup.start("router")
        with Bus(cfg, "up", stats=False, wait_s=15, identity="user") as bus:
            up = stack.start(bus)
            if up:
                stack.watch(bus, tty)
    except _Stop as why:
        interrupted = str(why)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)    # a second Ctrl-C must not cut this
        stack.stop()
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if tty:
        print()
    if interrupted:
        say(f"{interrupted}: every process stopped")
    if args.summary:
        Path(args.summary).write_text(json.dumps(stack.summary(), indent=1))
    if not up:
        return 1
    stack.print_summary(args.snapshot)
    if interrupted:
        return 130
    if scene is not None and scene.goals:
        return 0 if stack.success else 1
    return 0
